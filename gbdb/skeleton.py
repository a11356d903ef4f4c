"""Skeleton templates: joints, limbs, left/right pairs and the tree of rigid parts.

Templates are data (``gbdb/skeletons/*.toml``). The matcher's chains of deformation (Chen et al.,
section 3.3.2: torso, then upper limb, then lower limb) follow from each part's parent, never from
joint names.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from functools import cache
from importlib import resources

import numpy as np

from gbdb.errors import InputError, NotFoundError

DEFAULT_TEMPLATE = "default14"


@dataclass(frozen=True)
class Part:
    """A rigid body part: the joints it spans and its parent in the part tree (None: the root)."""

    name: str
    joints: tuple[str, ...]
    parent: str | None


@dataclass(frozen=True)
class Skeleton:
    """A skeleton template.

    Attributes
    ----------
    name : str
    description : str
    joints : tuple of str
        Joint names in template order (the order of COCO keypoints and of label clicks).
    edges : tuple of (str, str)
        Limbs drawn between joints.
    joint_pairs, part_pairs : tuple of (str, str)
        Left/right counterparts.
    parts : tuple of Part
        Parts in an order where every parent comes before its children.
    true_sides : bool
        Whether the pairs are the person's real left and right (False for TUD's ``_a``/``_b``,
        which are only consistent within the data set).
    """

    name: str
    description: str
    joints: tuple[str, ...]
    edges: tuple[tuple[str, str], ...]
    joint_pairs: tuple[tuple[str, str], ...]
    part_pairs: tuple[tuple[str, str], ...]
    parts: tuple[Part, ...]
    true_sides: bool = True

    def __post_init__(self) -> None:
        names = set(self.joints)
        if len(names) != len(self.joints):
            raise InputError(f"template {self.name!r}: duplicate joint names")
        for a, b in self.edges + self.joint_pairs:
            for j in (a, b):
                if j not in names:
                    raise InputError(f"template {self.name!r}: unknown joint {j!r} in edges/pairs")
        part_names = [p.name for p in self.parts]
        if len(set(part_names)) != len(part_names):
            raise InputError(f"template {self.name!r}: duplicate part names")
        seen: set[str] = set()
        roots = 0
        for p in self.parts:
            if p.parent is None:
                roots += 1
            elif p.parent not in seen:
                raise InputError(
                    f"template {self.name!r}: part {p.name!r} comes before its parent {p.parent!r}"
                )
            for j in p.joints:
                if j not in names:
                    raise InputError(f"template {self.name!r}: part {p.name!r} has unknown {j!r}")
            seen.add(p.name)
        if self.parts and roots != 1:
            raise InputError(f"template {self.name!r}: needs exactly one root part, has {roots}")
        for a, b in self.part_pairs:
            if a not in seen or b not in seen:
                raise InputError(f"template {self.name!r}: unknown part in pair ({a}, {b})")

    # -- lookups -------------------------------------------------------------------------------
    def joint_index(self, name: str) -> int:
        """Index of a joint in template order; InputError naming the template if unknown."""
        try:
            return self.joints.index(name)
        except ValueError:
            raise InputError(
                f"unknown joint {name!r} for template {self.name!r} (joints: {', '.join(self.joints)})"
            ) from None

    def part(self, name: str) -> Part:
        for p in self.parts:
            if p.name == name:
                return p
        raise NotFoundError(f"template {self.name!r} has no part {name!r}")

    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parts)

    @property
    def root(self) -> Part:
        return next(p for p in self.parts if p.parent is None)

    def children(self, name: str) -> tuple[Part, ...]:
        return tuple(p for p in self.parts if p.parent == name)

    def depth(self, name: str) -> int:
        """Distance of a part from the root (0 for the torso); deeper parts are more distal."""
        d = 0
        p = self.part(name)
        while p.parent is not None:
            d += 1
            p = self.part(p.parent)
        return d

    def chains(self) -> list[list[str]]:
        """Root-to-leaf paths of the part tree, e.g. ``[torso, left_upper_arm, left_lower_arm]``."""
        out: list[list[str]] = []

        def walk(name: str, path: list[str]) -> None:
            kids = self.children(name)
            if not kids:
                out.append(path)
            for k in kids:
                walk(k.name, path + [k.name])

        if self.parts:
            walk(self.root.name, [self.root.name])
        return out

    def joint_parts(self, joint: str) -> tuple[str, ...]:
        """The parts a joint belongs to (a knee belongs to thigh and shin)."""
        return tuple(p.name for p in self.parts if joint in p.joints)

    def mirror_permutation(self) -> np.ndarray:
        """Index array ``perm`` such that ``joints_mirrored = joints[perm]`` swaps every pair.

        Returns
        -------
        perm : (J,) int ndarray
        """
        perm = np.arange(len(self.joints))
        for a, b in self.joint_pairs:
            ia, ib = self.joint_index(a), self.joint_index(b)
            perm[ia], perm[ib] = ib, ia
        return perm

    def mirror_part(self, name: str) -> str:
        for a, b in self.part_pairs:
            if name == a:
                return b
            if name == b:
                return a
        return name

    def to_dict(self) -> dict:
        """A JSON-ready description (used by the label page)."""
        return {
            "name": self.name,
            "description": self.description,
            "joints": list(self.joints),
            "edges": [list(e) for e in self.edges],
            "joint_pairs": [list(e) for e in self.joint_pairs],
            "part_pairs": [list(e) for e in self.part_pairs],
            "parts": [
                {"name": p.name, "joints": list(p.joints), "parent": p.parent} for p in self.parts
            ],
            "true_sides": self.true_sides,
        }


def skeleton_from_dict(data: dict) -> Skeleton:
    """Build a Skeleton from the dictionary form of a template (TOML or :meth:`Skeleton.to_dict`)."""
    try:
        parts = tuple(
            Part(str(p["name"]), tuple(p["joints"]), p.get("parent") or None)
            for p in data.get("parts", [])
        )
        return Skeleton(
            name=str(data["name"]),
            description=str(data.get("description", "")),
            joints=tuple(data["joints"]),
            edges=tuple((a, b) for a, b in data.get("edges", [])),
            joint_pairs=tuple((a, b) for a, b in data.get("joint_pairs", [])),
            part_pairs=tuple((a, b) for a, b in data.get("part_pairs", [])),
            parts=parts,
            true_sides=bool(data.get("true_sides", True)),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"malformed skeleton template: {exc}") from None


def builtin_template_names() -> list[str]:
    """Names of the templates shipped in the package."""
    root = resources.files("gbdb") / "skeletons"
    return sorted(p.name[: -len(".toml")] for p in root.iterdir() if p.name.endswith(".toml"))


@cache
def load_template(name: str = DEFAULT_TEMPLATE) -> Skeleton:
    """Load a built-in template by name.

    Raises
    ------
    NotFoundError
        If no template of that name ships with gbdb.
    """
    path = resources.files("gbdb") / "skeletons" / f"{name}.toml"
    if not path.is_file():
        raise NotFoundError(
            f"no skeleton template {name!r} (built in: {', '.join(builtin_template_names())})"
        )
    return skeleton_from_dict(tomllib.loads(path.read_text()))


# -- templates derived from an unknown COCO skeleton -------------------------------------------
_SIDE_MARKERS = (("left_", "right_"), ("l_", "r_"), ("_l", "_r"), ("_left", "_right"), ("_a", "_b"))


def _counterpart(name: str, names: set[str]) -> tuple[str | None, bool]:
    for a, b in _SIDE_MARKERS:
        for x, y in ((a, b), (b, a)):
            if (name.startswith(x) and x.endswith("_")) or (name.endswith(x) and x.startswith("_")):
                other = y + name[len(x) :] if x.endswith("_") else name[: -len(x)] + y
                if other in names:
                    return other, a != "_a"
    return None, True


def derive_template(
    name: str,
    joints: list[str],
    edges: list[tuple[str, str]],
    limb_lengths: dict[tuple[str, str], float] | None = None,
    min_part_length: float = 0.0,
) -> tuple[Skeleton, list[str]]:
    """Derive a template from a bare skeleton (joint names and edges), as COCO files give.

    The joints on cycles of the edge graph form one rigid torso; every other edge, directed away
    from the torso, becomes a part whose parent is the part ending at its upper joint. A part
    whose limb is shorter than ``min_part_length`` (``limb_lengths`` holds measured lengths) folds
    into its parent, since too few points fall on it to fit a transform.

    Returns
    -------
    skeleton : Skeleton
    notes : list of str
        What was derived, in words, for the user.
    """
    if not joints:
        raise InputError("cannot derive a skeleton without joints")
    names = set(joints)
    adj: dict[str, set[str]] = {j: set() for j in joints}
    for a, b in edges:
        if a not in names or b not in names:
            raise InputError(f"skeleton edge ({a}, {b}) names an unknown joint")
        if a != b:
            adj[a].add(b)
            adj[b].add(a)
    # Strip leaves repeatedly: what remains lies on cycles (the 2-core of the graph).
    deg = {j: len(adj[j]) for j in joints}
    alive = set(joints)
    stack = [j for j in joints if deg[j] <= 1]
    while stack:
        j = stack.pop()
        if j not in alive:
            continue
        alive.discard(j)
        for k in adj[j]:
            if k in alive:
                deg[k] -= 1
                if deg[k] <= 1:
                    stack.append(k)
    notes: list[str] = []
    if alive:
        torso = [j for j in joints if j in alive]
        notes.append(f"torso: the cycle through {', '.join(torso)}")
    else:
        hub = max(joints, key=lambda j: (len(adj[j]), -joints.index(j)))
        torso = [hub]
        notes.append(
            f"torso: no cycle in the skeleton; rooted at {hub!r}, its best-connected joint"
        )
    # Breadth-first from the torso: each edge leaving the visited set becomes a part.
    part_of_joint: dict[str, str] = {j: "torso" for j in torso}
    parts: list[dict] = [{"name": "torso", "joints": list(torso), "parent": None}]
    frontier = list(torso)
    visited = set(torso)
    while frontier:
        nxt = []
        for u in frontier:
            for v in sorted(adj[u], key=joints.index):
                if v in visited:
                    continue
                visited.add(v)
                parent = part_of_joint[u]
                length = (limb_lengths or {}).get((u, v), (limb_lengths or {}).get((v, u)))
                if length is not None and length < min_part_length:
                    next(p for p in parts if p["name"] == parent)["joints"].append(v)
                    part_of_joint[v] = parent
                    notes.append(
                        f"{u}-{v} is too short for a part of its own: folded into {parent}"
                    )
                else:
                    pname = f"{u}-{v}"
                    parts.append({"name": pname, "joints": [u, v], "parent": parent})
                    part_of_joint[v] = pname
                nxt.append(v)
        frontier = nxt
    unattached = [j for j in joints if j not in visited]
    if unattached:
        parts[0]["joints"].extend(unattached)
        notes.append(f"not connected to the body, kept with the torso: {', '.join(unattached)}")
    joint_pairs, true_sides, seen = [], True, set()
    for j in joints:
        other, true = _counterpart(j, names)
        if other and j not in seen:
            joint_pairs.append((j, other))
            seen.update((j, other))
            true_sides &= true
    part_names = {p["name"] for p in parts}
    part_pairs = []
    for p in parts[1:]:
        u, v = p["joints"][:2]
        pu = dict(joint_pairs).get(u) or {b: a for a, b in joint_pairs}.get(u) or u
        pv = dict(joint_pairs).get(v) or {b: a for a, b in joint_pairs}.get(v)
        other = f"{pu}-{pv}"
        if pv and other in part_names and (other, p["name"]) not in part_pairs:
            part_pairs.append((p["name"], other))
    notes.append(f"{len(parts)} parts, {len(joint_pairs)} left/right joint pairs")
    skel = skeleton_from_dict(
        {
            "name": name,
            "description": "derived from a COCO skeleton",
            "joints": joints,
            "edges": edges,
            "joint_pairs": joint_pairs,
            "part_pairs": part_pairs,
            "parts": parts,
            "true_sides": true_sides,
        }
    )
    return skel, notes
