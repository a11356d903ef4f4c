"""The markers conftest.py gives by fixture: a test that needs a service is marked without asking."""

from __future__ import annotations

from conftest import MARKERS_BY_FIXTURE, pytest_collection_modifyitems


class FakeItem:
    """The two things the hook reads and the one it writes, of a collected test."""

    def __init__(self, fixturenames, marks=()):
        self.fixturenames = list(fixturenames)
        self.marks = list(marks)

    def get_closest_marker(self, name):
        return name if name in self.marks else None

    def add_marker(self, marker):
        assert isinstance(marker, str)
        self.marks.append(marker)


def test_fixtures_give_their_markers_once():
    plain = FakeItem(["tmp_path", "walkers"])
    data = FakeItem(["shared_data", "tmp_path"])
    pg = FakeItem(["library", "postgres_url", "postgres_server"])  # two fixtures, one marker
    browser = FakeItem(["page_on", "browser"], marks=["browser"])  # already marked by its module
    pytest_collection_modifyitems([plain, data, pg, browser])
    assert plain.marks == []
    assert data.marks == ["shared_data"]
    assert pg.marks == ["postgres"]
    assert browser.marks == ["browser"]


def test_every_collected_test_carries_the_markers_of_its_fixtures(request):
    # In this run, on the real items: under -m "not postgres" a test using postgres_url that the
    # hook missed would still be here, and fail this.
    for item in request.session.items:
        for fixture, marker in MARKERS_BY_FIXTURE.items():
            if fixture in item.fixturenames:
                assert item.get_closest_marker(marker) is not None, (item.nodeid, marker)
