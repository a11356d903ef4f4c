"""The exceptions the library raises; only the CLI turns them into messages and exit codes."""


class GbdbError(Exception):
    """Base of every error gbdb raises on purpose. ``str(err)`` is one line for the user."""


class InputError(GbdbError):
    """An input file or value is malformed: broken image, wrong-sized mask, unknown joint..."""


class NoEdgesError(InputError):
    """A query (a box, a silhouette, the whole image) holds no edges to match."""


class NotFoundError(GbdbError):
    """A named thing (exemplar, file, template) does not exist."""


class DuplicateError(GbdbError):
    """The same person (image content, box, template) is already in the database."""


class DatabaseError(GbdbError):
    """The database folder or catalog is missing, foreign or inconsistent."""


class SchemaError(DatabaseError):
    """The catalog's schema is older or newer than this gbdb's."""


class ParameterMismatchError(GbdbError):
    """Stored descriptors were computed with other parameters than the ones in use."""


class NoPersonError(GbdbError):
    """The person detector found nobody in a photo that came with no mask, plate or box.

    ``proposed`` is how many boxes the detector proposed; the best of them were posed and
    none was confirmed as a person by its match.
    """

    def __init__(self, message: str, proposed: int = 0) -> None:
        super().__init__(message)
        self.proposed = int(proposed)
