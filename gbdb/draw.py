"""Pictures: joints and limbs over an image (as in the paper's figures), part masks, and
correspondences side by side (as in the paper's Figure 3)."""

from __future__ import annotations

import math

import cv2
import numpy as np

from gbdb.skeleton import Skeleton

RED = (220, 30, 30)
GREEN = (40, 200, 60)
SIDE_A = (255, 140, 0)
SIDE_B = (30, 140, 255)

# One colour per part (RGB), cycled for templates with more parts.
PART_COLOURS = [
    (230, 25, 75),
    (60, 180, 75),
    (255, 225, 25),
    (0, 130, 200),
    (245, 130, 48),
    (145, 30, 180),
    (70, 240, 240),
    (240, 50, 230),
    (210, 245, 60),
    (250, 190, 212),
    (0, 128, 128),
    (170, 110, 40),
]


def _pt(xy) -> tuple[int, int]:
    # Library coordinates have the origin at the top-left pixel's corner; OpenCV draws at
    # integer pixel centres.
    return int(round(xy[0] - 0.5)), int(round(xy[1] - 0.5))


def draw_parts(image: np.ndarray, part_masks: dict[str, np.ndarray], skeleton: Skeleton):
    """Blend each part mask over the image in its own colour. Returns (H, W, 3) uint8."""
    out = image.astype(np.float32).copy()
    for k, name in enumerate(skeleton.part_names):
        m = part_masks.get(name)
        if m is None or not m.any():
            continue
        colour = np.array(PART_COLOURS[k % len(PART_COLOURS)], np.float32)
        out[m] = 0.55 * out[m] + 0.45 * colour
    return np.clip(out, 0, 255).astype(np.uint8)


def draw_skeleton(
    image: np.ndarray,
    joints_xy: np.ndarray,
    skeleton: Skeleton,
    *,
    joint_colour=RED,
    limb_colour=GREEN,
    sides: bool = False,
    scale: int = 2,
    thickness: int | None = None,
) -> np.ndarray:
    """Joints as dots and limbs as lines over the image (NaN joints are skipped).

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB
    joints_xy : (J, 2) float, template order
    sides : colour the two sides of each left/right pair differently instead of one limb colour
    scale : the picture is enlarged by this factor so thin lines stay readable.
    thickness : of the lines (default ``scale``), for drawing on a picture already enlarged

    Returns
    -------
    (H * scale, W * scale, 3) uint8
    """
    big = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    xy = np.asarray(joints_xy, float) * scale
    side_of = {}
    for a, b in skeleton.joint_pairs:
        side_of[a], side_of[b] = SIDE_A, SIDE_B
    thick = max(1, scale if thickness is None else thickness)
    for a, b in skeleton.edges:
        pa, pb = xy[skeleton.joint_index(a)], xy[skeleton.joint_index(b)]
        if np.all(np.isfinite(pa)) and np.all(np.isfinite(pb)):
            colour = limb_colour
            if sides:
                colour = side_of.get(b, side_of.get(a, limb_colour))
            cv2.line(big, _pt(pa + 0.5), _pt(pb + 0.5), colour, thick, cv2.LINE_AA)
    for j, name in enumerate(skeleton.joints):
        if np.all(np.isfinite(xy[j])):
            colour = side_of.get(name, joint_colour) if sides else joint_colour
            cv2.circle(big, _pt(xy[j] + 0.5), 2 * thick, colour, -1, cv2.LINE_AA)
    return big


def draw_correspondences(
    exemplar: np.ndarray,
    query: np.ndarray,
    exemplar_xy: np.ndarray,
    query_xy: np.ndarray,
    *,
    weights: np.ndarray | None = None,
    exemplar_joints: np.ndarray | None = None,
    query_joints: np.ndarray | None = None,
    skeleton: Skeleton | None = None,
    captions: tuple[str, str] = ("exemplar", "query"),
) -> np.ndarray:
    """Exemplar and query side by side with matched points joined by lines.

    Parameters
    ----------
    exemplar, query : (H1, W1, 3), (H2, W2, 3) uint8
    exemplar_xy, query_xy : (N, 2) matched pairs
    weights : (N,) in [0, 1], line brightness (e.g. inlier 1, outlier 0.3)

    Returns
    -------
    (max(H1, H2) + 20, W1 + W2 + 10, 3) uint8
    """
    h = max(exemplar.shape[0], query.shape[0])
    gap = 10
    top = 20
    canvas = np.full((h + top, exemplar.shape[1] + gap + query.shape[1], 3), 255, np.uint8)
    canvas[top : top + exemplar.shape[0], : exemplar.shape[1]] = exemplar
    ox = exemplar.shape[1] + gap
    canvas[top : top + query.shape[0], ox : ox + query.shape[1]] = query
    cv2.putText(canvas, captions[0], (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.putText(canvas, captions[1], (ox + 4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    off_e = np.array([0.0, top])
    off_q = np.array([ox, top], float)
    w = np.ones(len(exemplar_xy)) if weights is None else np.asarray(weights, float)
    for p, q, wt in zip(exemplar_xy, query_xy, w, strict=True):
        colour = tuple(int(c * wt + 255 * (1 - wt)) for c in GREEN)
        cv2.line(canvas, _pt(p + off_e), _pt(q + off_q), colour, 1, cv2.LINE_AA)
    for p in exemplar_xy:
        cv2.circle(canvas, _pt(p + off_e), 2, RED, -1)
    for q in query_xy:
        cv2.circle(canvas, _pt(q + off_q), 2, QUERY_POINT_COLOUR, -1)
    if skeleton is not None:
        for joints, off in ((exemplar_joints, off_e), (query_joints, off_q)):
            if joints is None:
                continue
            for a, b in skeleton.edges:
                pa = joints[skeleton.joint_index(a)] + off
                pb = joints[skeleton.joint_index(b)] + off
                if np.all(np.isfinite(pa)) and np.all(np.isfinite(pb)):
                    cv2.line(canvas, _pt(pa), _pt(pb), SKELETON_COLOUR, 2, cv2.LINE_AA)
    return canvas


#: Line brightness of correspondences in the explain picture: RANSAC inliers and outliers.
INLIER_WEIGHT = 1.0
OUTLIER_WEIGHT = 0.25
#: Correspondences drawn as lines in the explain picture (every matched point is drawn).
EXPLAIN_LINES = 60
#: Colour of the skeletons in the explain picture.
SKELETON_COLOUR = (255, 200, 0)
QUERY_POINT_COLOUR = (30, 60, 230)


def _text(canvas: np.ndarray, text: str, at: tuple[int, int], colour, scale: float = 0.45) -> None:
    """Text kept inside the canvas, white under colour so it reads on any background."""
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    x = int(np.clip(at[0], 2, max(2, canvas.shape[1] - tw - 2)))
    y = int(np.clip(at[1], th + 2, max(th + 2, canvas.shape[0] - base - 2)))
    for c, thick in (((255, 255, 255), 3), (colour, 1)):
        cv2.putText(canvas, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, c, thick, cv2.LINE_AA)


LEGEND_HEIGHT = 22


def _legend(canvas: np.ndarray, person: bool = False) -> np.ndarray:
    """The canvas with a strip below saying what each mark means (with ``person``, also the
    person's box and the silhouette used)."""
    if not person:
        return legend_strip(canvas, _legend_items(False), wrap=False)
    return legend_strip(canvas, _legend_items(True))


def _legend_items(person: bool) -> list:
    items = [
        ("line", GREEN, "inlier match"),
        (
            "line",
            tuple(int(c * OUTLIER_WEIGHT + 255 * (1 - OUTLIER_WEIGHT)) for c in GREEN),
            "outlier",
        ),
        ("dot", RED, "exemplar point"),
        ("dot", QUERY_POINT_COLOUR, "query point"),
        ("line", SKELETON_COLOUR, "skeleton (query: the estimate)"),
        ("text", (200, 0, 200), "part rotation, degrees"),
    ]
    return items + PERSON_LEGEND if person else items


#: Colours of a person's box (with its detection and person scores) and of the silhouette
#: actually used.
BOX_COLOUR = (255, 0, 180)
OUTLINE_COLOUR = (0, 200, 230)
PERSON_LEGEND = [
    ("line", BOX_COLOUR, "person box (detection / person score)"),
    ("line", OUTLINE_COLOUR, "silhouette used (search area)"),
]


def legend_strip(canvas: np.ndarray, items, wrap: bool = True) -> np.ndarray:
    """The canvas with a strip below, one mark and label per item ``(kind, colour, label)``;
    kind is ``line``, ``dot`` or ``text``. With ``wrap`` items that do not fit start a new row
    (without, one row of ``LEGEND_HEIGHT``, cut at the canvas's edge)."""
    rows: list[list] = [[]]
    x = 6
    for item in items if wrap else []:
        width = 48 + cv2.getTextSize(item[2], cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)[0][0]
        if x + width > canvas.shape[1] and rows[-1]:
            rows.append([])
            x = 6
        rows[-1].append(item)
        x += width
    if not wrap:
        rows = [list(items)]
    strips = [_legend_row(canvas.shape[1], row) for row in rows]
    return np.concatenate([canvas, *strips], axis=0)


def _legend_row(width: int, items) -> np.ndarray:
    strip = np.full((LEGEND_HEIGHT, width, 3), 255, np.uint8)
    y, x = LEGEND_HEIGHT // 2, 6
    for kind, colour, label in items:
        if kind == "line":
            cv2.line(strip, (x, y), (x + 16, y), colour, 2, cv2.LINE_AA)
            x += 20
        elif kind == "dot":
            cv2.circle(strip, (x + 4, y), 3, colour, -1)
            x += 12
        else:
            cv2.putText(strip, "+15", (x, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1)
            x += 28
        cv2.putText(strip, label, (x, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
        x += cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)[0][0] + 14
    return strip


def draw_person(
    canvas: np.ndarray,
    *,
    box: tuple[float, float, float, float] | None = None,
    text: str | None = None,
    outline: np.ndarray | None = None,
    scale: int = 1,
    offset: tuple[float, float] = (0.0, 0.0),
) -> None:
    """Draw a person's box (with ``text`` above it) and the outline of a silhouette, in place.

    Parameters
    ----------
    canvas : (H', W', 3) uint8, the picture (the image enlarged ``scale`` times, placed at
        ``offset``)
    box : (x, y, w, h) in the image's pixels, or None
    text : written at the box's top-left corner (the detection and person scores)
    outline : (H, W) bool silhouette in the image's pixels, or None
    """
    ox, oy = offset
    if outline is not None and outline.any():
        big = cv2.resize(
            outline.astype(np.uint8), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST
        )
        contours, _ = cv2.findContours(big, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        shifted = [c + np.array([[int(ox), int(oy)]]) for c in contours]
        cv2.drawContours(canvas, shifted, -1, OUTLINE_COLOUR, max(1, scale // 2 + 1), cv2.LINE_AA)
    if box is not None:
        x, y, w, h = (float(v) * scale for v in box)
        p0 = _pt((x + ox + 0.5, y + oy + 0.5))
        p1 = _pt((x + w + ox - 0.5, y + h + oy - 0.5))
        cv2.rectangle(canvas, p0, p1, BOX_COLOUR, max(1, scale), cv2.LINE_AA)
        if text:
            _text(canvas, text, (p0[0] + 2, p0[1] - 4), BOX_COLOUR)


def draw_people(
    image: np.ndarray,
    people: list[dict],
    skeleton: Skeleton,
    *,
    scale: int = 2,
    legend: bool = True,
) -> np.ndarray:
    """Everyone's skeleton, box and silhouette over one photo (``gbdb match --out``).

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB
    people : dicts with ``joints`` ((J, 2) float, NaN where absent), and optionally ``box``,
        ``text`` and ``outline`` as in :func:`draw_person`
    skeleton : Skeleton
    legend : add the strip saying what the box and the outline are

    Returns
    -------
    (H * scale + legend strips, W * scale, 3) uint8
    """
    big = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    for p in people:
        draw_person(
            big, box=p.get("box"), text=p.get("text"), outline=p.get("outline"), scale=scale
        )
    for p in people:
        big = draw_skeleton(
            big, np.asarray(p["joints"], float) * scale, skeleton, scale=1, thickness=scale
        )
    if not legend:
        return big
    return legend_strip(big, [("line", GREEN, "limbs"), ("dot", RED, "joints"), *PERSON_LEGEND])


def explain_picture(
    exemplar_image: np.ndarray,
    query_image: np.ndarray,
    *,
    src: np.ndarray,
    dst: np.ndarray,
    inliers: np.ndarray,
    skeleton: Skeleton,
    exemplar_joints: np.ndarray,
    query_joints: np.ndarray,
    part_rotations: dict[str, float] | None = None,
    captions: tuple[str, str] = ("exemplar", "query"),
    scale: int = 2,
    max_lines: int = EXPLAIN_LINES,
    query_box: tuple[float, float, float, float] | None = None,
    box_text: str | None = None,
    query_outline: np.ndarray | None = None,
    consensus: dict | None = None,
) -> np.ndarray:
    """Exemplar and query side by side with the correspondences of a match (the paper's Fig. 3).

    Every matched point is drawn; lines join an evenly spread subset of at most ``max_lines``
    pairs (all of them make a solid band that hides what goes where), RANSAC inliers bright and
    outliers faint. The exemplar is drawn with its labelled skeleton, the query with
    ``query_joints`` (the estimate, as ``gbdb match --out`` draws it). Each part's rotation is
    written beside the part in the query, and a legend below says what each mark means.

    Parameters
    ----------
    exemplar_image : (H1, W1, 3) uint8, as matched (flipped when the mirrored side matched)
    query_image : (H2, W2, 3) uint8
    src, dst : (N, 2) matched exemplar and query points, pixels
    inliers : (N,) bool, the matches the part transforms explain
    skeleton : Skeleton
    exemplar_joints, query_joints : (J, 2) float, NaN where absent
    part_rotations : part name -> radians, or None
    captions : the two titles
    scale : enlargement of both images, so points and text stay readable
    max_lines : correspondences drawn as lines
    query_box, box_text : the person's box in the query (and its detection score), drawn
    query_outline : (H2, W2) bool, the query silhouette actually used, drawn as its outline
    consensus : the arguments of :func:`draw_votes` but the image, skeleton and scale, or
        None; when given, a third panel shows where the estimate's joints came from

    Returns
    -------
    (scale * max(H1, H2) + 20 + legend strips, scale * (W1 + W2) + 10 [+ scale * W2 + 10], 3)
    uint8
    """

    def big(img):
        return cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)

    n = len(src)
    keep = np.unique(np.linspace(0, n - 1, min(n, max_lines)).round().astype(int)) if n else []
    inl = np.asarray(inliers, bool)[keep]
    canvas = draw_correspondences(
        big(exemplar_image),
        big(query_image),
        src[keep] * scale,
        dst[keep] * scale,
        weights=np.where(inl, INLIER_WEIGHT, OUTLIER_WEIGHT),
        exemplar_joints=exemplar_joints * scale,
        query_joints=query_joints * scale,
        skeleton=skeleton,
        captions=captions,
    )
    offset_x = scale * exemplar_image.shape[1] + 10
    person = query_box is not None or query_outline is not None
    if person:
        draw_person(
            canvas,
            box=query_box,
            text=box_text,
            outline=query_outline,
            scale=scale,
            offset=(offset_x, 20),
        )
    placed: list[tuple[float, float]] = []
    for part_name, theta in (part_rotations or {}).items():
        if part_name not in skeleton.part_names or abs(math.degrees(theta)) < 0.5:
            continue  # unknown to the template, or unturned: nothing worth a label
        part = skeleton.part(part_name)
        xy = query_joints[[skeleton.joint_index(j) for j in part.joints]]
        xy = xy[np.isfinite(xy).all(axis=1)]
        if not len(xy):
            continue
        cx, cy = xy.mean(axis=0) * scale
        # Paired limbs often overlap in a side view: move a label down past the ones placed.
        while any(abs(cy - py) < 14 and abs(cx - px) < 120 for px, py in placed):
            cy += 14
        placed.append((cx, cy))
        text = f"{part_name} {math.degrees(theta):+.0f} deg"
        _text(canvas, text, (int(cx + offset_x + 6), int(cy + 20)), (200, 0, 200))
    if consensus is None:
        return _legend(canvas, person)
    panel = np.full((canvas.shape[0], 10 + scale * query_image.shape[1], 3), 255, np.uint8)
    votes = draw_votes(big(query_image), skeleton=skeleton, scale=scale, **consensus)
    panel[20 : 20 + votes.shape[0], 10:] = votes
    n = len(consensus["member_joints"])
    _text(panel, f"consensus of {n}: dot size = vote", (14, 14), (0, 0, 0))
    canvas = np.concatenate([canvas, panel], axis=1)
    return legend_strip(canvas, _legend_items(person) + VOTES_LEGEND)


#: Colours of the consensus members' joints: full matches and appearance neighbours.
MATCH_MEMBER_COLOUR = (255, 120, 0)
APPEARANCE_MEMBER_COLOUR = (150, 60, 255)
VOTES_LEGEND = [
    ("dot", MATCH_MEMBER_COLOUR, "a full match's joint"),
    ("dot", APPEARANCE_MEMBER_COLOUR, "an appearance neighbour's joint"),
]


def draw_votes(
    canvas: np.ndarray,
    *,
    member_joints: np.ndarray,
    joint_weights: np.ndarray,
    sources: list[str],
    estimate: np.ndarray,
    skeleton: Skeleton,
    scale: int = 1,
) -> np.ndarray:
    """Where a consensus' joints came from: every member's joints, each drawn as large as its
    vote at that joint (relative to the strongest vote there), under the estimate's skeleton.

    A joint whose dots cluster under the estimate was agreed on; one whose big dots scatter
    was a choice between members, and the picture shows which ones won it.

    Parameters
    ----------
    canvas : (H', W', 3) uint8, the query image enlarged ``scale`` times (drawn on a copy)
    member_joints : (M, J, 2) float, image pixels, NaN where a member placed no joint
    joint_weights : (M, J) float >= 0, each member's vote at each joint
    sources : (M,) "match" or "appearance"
    estimate : (J, 2) float, the consensus' joints
    skeleton : Skeleton
    scale : the canvas's enlargement of the image (joints are in the image's pixels)

    Returns
    -------
    (H', W', 3) uint8
    """
    out = canvas.copy()
    pts = np.asarray(member_joints, float) * scale
    w = np.nan_to_num(np.asarray(joint_weights, float))
    share = w / np.maximum(w.max(axis=0, keepdims=True), 1e-12)
    colours = [MATCH_MEMBER_COLOUR if s == "match" else APPEARANCE_MEMBER_COLOUR for s in sources]
    # Weakest first, so that the votes that count are drawn on top.
    for m, j in sorted(np.ndindex(share.shape), key=lambda mj: share[mj]):
        if not np.isfinite(pts[m, j]).all():
            continue
        radius = max(1, int(round(scale * 2.0 * math.sqrt(share[m, j]))))
        cv2.circle(out, _pt(pts[m, j]), radius, colours[m], -1, cv2.LINE_AA)
    est = np.asarray(estimate, float) * scale
    for a, b in skeleton.edges:
        pa, pb = est[skeleton.joint_index(a)], est[skeleton.joint_index(b)]
        if np.isfinite(pa).all() and np.isfinite(pb).all():
            cv2.line(out, _pt(pa), _pt(pb), SKELETON_COLOUR, 2, cv2.LINE_AA)
    return out


def save_png(path, image: np.ndarray) -> None:
    """Write an (H, W, 3) RGB uint8 picture."""
    from pathlib import Path

    from gbdb.fileio import write_atomic
    from gbdb.imageio import encode_png

    write_atomic(Path(path), encode_png(image))
