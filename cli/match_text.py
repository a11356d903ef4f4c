"""The text report of a match document, as ``gbdb match`` prints it."""

from __future__ import annotations

FOREGROUND_TEXT = {
    "mask": "the given mask",
    "background": "background subtraction against the given plate",
    "box": "GrabCut from the given box",
    "detect": "found by the person detector, then GrabCut from its box",
    "none": "none (the whole image is searched; give --mask, --background or --bbox for better "
    "results)",
}


def format_match(doc: dict) -> str:
    """The text report of a match document: foreground, best exemplar, joints, runners-up."""
    lines = [
        f"query: {doc['query']} ({doc['image_size'][0]} x {doc['image_size'][1]})",
        f"foreground: {FOREGROUND_TEXT.get(doc['foreground'], doc['foreground'])}",
        f"exemplars: {doc['exemplars_considered']} labelled ({doc['template']}), "
        f"{doc['fully_matched']} fully matched after the prefilter",
    ]
    best = doc["best"]
    if best is None:
        reasons = sorted({f["reason"] for f in doc["failed"]})
        lines.append(
            "no exemplar could be matched" + (f": {'; '.join(reasons)}" if reasons else "")
        )
        return "\n".join(lines)
    side = ", mirrored" if best["mirrored"] else ""
    lines.append(
        f"best: exemplar {best['exemplar']}{side}, score {best['score']:.4f} "
        f"(matching cost {best['cost']:.4f}, mean joint confidence {best['mean_confidence']:.2f})"
    )
    members = best["consensus_of"]
    if len(members) > 1:
        names = ", ".join(
            f"{m['exemplar']}{' (mirrored)' if m['mirrored'] else ''}" for m in members
        )
        lines.append(
            f"joints: the weighted geometric median of the best {len(members)} matches "
            f"(exemplars {names})"
        )
    if best.get("moved_inside"):
        lines.append(f"moved into the silhouette: {', '.join(best['moved_inside'])}")
    width = max(len(n) for n in best["joints"])
    lines.append(f"  {'joint':<{width}} {'x':>8} {'y':>8}  confidence")
    for name, j in best["joints"].items():
        if j["x"] is None:
            lines.append(f"  {name:<{width}} {'-':>8} {'-':>8}  (not labelled in the exemplar)")
        else:
            lines.append(f"  {name:<{width}} {j['x']:>8.1f} {j['y']:>8.1f}  {j['confidence']:.2f}")
    if best["part_rotations_deg"]:
        rot = ", ".join(f"{p} {a:+.0f}" for p, a in best["part_rotations_deg"].items())
        lines.append(f"part rotations (degrees): {rot}")
    if doc["runners_up"]:
        lines.append("runners-up:")
        for r in doc["runners_up"]:
            side = "mirrored" if r["mirrored"] else ""
            lines.append(
                f"  exemplar {r['exemplar']:>5}  score {r['score']:.4f}  cost {r['cost']:.4f}  "
                f"{side}".rstrip()
            )
    t = doc["timings_ms"]
    lines.append(
        f"time: {t['total']:.0f} ms (query {t['query']:.0f} ms, ranking {t['ranking']:.0f} ms)"
    )
    return "\n".join(lines)


def _scores(person: dict) -> str:
    """A detected person's detection score and, where the document has it, person score."""
    text = f"detection score {person['score']:.2f}"
    if person.get("person_score") is not None:
        text += f", person score {person['person_score']:.2f}"
    return text


def format_people(doc: dict) -> str:
    """The text report of a photo whose people the detector found.

    One person reads as a single match with a line for the box found; several get one joints
    table each after the first person's full report.
    """
    people = doc["people"]
    first = people[0]
    proposed = doc.get("boxes_proposed", len(people))
    box = ", ".join(f"{v:.0f}" for v in first["box"])
    head = format_match(doc)
    if len(people) == 1:
        note = f"person found: box {box} (x, y, w, h), {_scores(first)}"
        return head.replace("\nexemplars:", f"\n{note}\nexemplars:", 1)
    box_1 = box
    lines = [
        f"{len(people)} people confirmed of {proposed} boxes proposed, best detection first",
        head,
    ]
    for k, p in enumerate(people[1:], start=2):
        box = ", ".join(f"{v:.0f}" for v in p["box"])
        lines.append(f"person {k}: box {box}, {_scores(p)}")
        if p["joints"] is None:
            lines.append("  no exemplar could be matched")
            continue
        width = max(len(n) for n in p["joints"])
        for name, j in p["joints"].items():
            if j["x"] is None:
                lines.append(f"  {name:<{width}} {'-':>8} {'-':>8}")
            else:
                lines.append(
                    f"  {name:<{width}} {j['x']:>8.1f} {j['y']:>8.1f}  {j['confidence']:.2f}"
                )
    lines[1] = f"person 1: box {box_1}, {_scores(first)}\n" + lines[1]
    return "\n".join(lines)
