"""Libraries of 1,000, 10,000 and 100,000 exemplars: build time, disk, index and query time.

Run from the repository root (or anywhere)::

    python benchmarks/bench_scale.py                                # 1000,10000,100000
    python benchmarks/bench_scale.py --sizes 1000 --keep /work/scratch-bench/scale
    python benchmarks/bench_scale.py --sizes 10000 --real 1000      # 10,000 replicated from 1,000
    python benchmarks/bench_scale.py --time-db DB --gbdb PATH/gbdb  # one-shot timing only

**Real exemplars.** The smallest library is built in full: ``tud/tud-dev.json`` (266 people,
given silhouettes) imported, then variants of them added with ``gbdb.pipeline.add_exemplar``
until it holds ``--real`` (1,000) exemplars. A variant is its source flipped left-right (every
other round; joints mirrored with the template's mirror permutation), scaled by 0.8-1.2 about
the person's box centre (less where the person would leave the image) and shifted by up to 6
px, image and silhouette warped alike and written under ``--keep``/``variants``; it keeps its
source's sequence, so leaving a sequence out leaves its variants out. A size up to ``--real``
is built this way in full.

**Replicated exemplars.** A larger size starts from a copy of the real library (its image and
descriptor files hard-linked, catalog and index copied) and replicates its catalog rows by SQL
(exemplars with distinct uids and box keys, their joints, descriptor set rows pointing at the
existing descriptor files) with each replica's index vector the original's word histogram
perturbed (every share times exp(0.3 z), z standard normal, renormalised), then writes the
index snapshot by the index's own code path (``RetrievalIndex.refresh``). So catalog and index
are full size while only the files a query opens exist: a full 100,000 would be about 45 GB
and hours of build on this machine.

Printed per size: build time per exemplar (replication time per row for the replicated ones),
disk per exemplar (files counted once), index size (snapshot and vocabulary; the catalog's
copies of the vectors apart), the index query in-process (``Matcher.shortlist``: cold in a fresh
library object, then the median of warm ones) and the wall time of a one-shot ``gbdb match
photo.png --mask mask.png --exclude-sequence SEQ`` as a fresh process at the shipped settings
(index K, refinement and mirroring as shipped; ``--runs`` runs, median and min), with the load
average before each run. The query photo is a tud-dev image (``--query``, an annotation index)
with its given silhouette, its sequence left out.

Targets (the retrieval index's issue; machine idle, 2 cores): one-shot at most 3.5 s against
the 266 of tud-dev, 4 s against 10,000, 5 s against 100,000, the index query at most 50 ms
there. ``--time-db DB --gbdb EXE`` times only the one-shot command on an existing database
with another installation (the parent commit's, say).

Data: TUD Pedestrians (Andriluka, Roth, Schiele, CVPR 2008), ``../shared/data/tud/tud-dev.json``
beside the checkout, never copied into the repository. The latest figures are in
``benchmarks/README.md`` ("Libraries of 1,000 to 100,000").
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import shutil  # noqa: E402
import sqlite3  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

cv2.setNumThreads(1)

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
TUD_DEV = DATA / "tud" / "tud-dev.json"
SCRATCH = Path("/work/scratch-bench")
#: The variants' scale range and largest shift (pixels).
SCALES = (0.8, 1.2)
SHIFT = 6


def load() -> str:
    a, b, c = os.getloadavg()
    return f"load {a:.1f} {b:.1f} {c:.1f}"


def disk_bytes(root: Path) -> int:
    """Bytes of the files under ``root``, a hard-linked file counted once."""
    seen, total = set(), 0
    for p in root.rglob("*"):
        if p.is_file():
            st = p.stat()
            if (st.st_dev, st.st_ino) not in seen:
                seen.add((st.st_dev, st.st_ino))
                total += st.st_size
    return total


# -- real exemplars ------------------------------------------------------------------------------
def variant(image, mask, joints, skeleton, rng, flip: bool):
    """One variant of an exemplar: flipped (if ``flip``), scaled and shifted.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB
    mask : (H, W) bool
    joints : list of JointLabel
    skeleton : the template (its mirror permutation relabels a flipped person's sides)
    rng : numpy Generator
    flip : mirror left-right first

    Returns
    -------
    image, mask, joints (list of JointLabel) of the variant
    """
    from gbdb.joints import JointLabel

    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    # Pixel-corner coordinates (the data's convention): pixel i spans [i, i + 1).
    x0, x1, y0, y1 = xs.min(), xs.max() + 1.0, ys.min(), ys.max() + 1.0
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    s = rng.uniform(*SCALES)
    # No larger than the image allows around the centre, so no joint leaves it.
    room = min(cx / (cx - x0), (w - cx) / (x1 - cx), cy / (cy - y0), (h - cy) / (y1 - cy))
    s = min(s, 0.98 * room)
    dx, dy = rng.uniform(-SHIFT, SHIFT, 2)
    flip_m = np.array([[-1.0, 0, w], [0, 1, 0], [0, 0, 1]]) if flip else np.eye(3)
    fcx = w - cx if flip else cx
    scale_m = np.array([[s, 0, fcx * (1 - s) + dx], [0, s, cy * (1 - s) + dy], [0, 0, 1]])
    m = scale_m @ flip_m
    # warpAffine works in pixel-centre coordinates: shift by half a pixel on either side.
    half = np.array([[1.0, 0, 0.5], [0, 1, 0.5], [0, 0, 1]])
    m_px = (np.linalg.inv(half) @ m @ half)[:2]
    img = cv2.warpAffine(image, m_px, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    msk = cv2.warpAffine(mask.astype(np.uint8), m_px, (w, h), flags=cv2.INTER_NEAREST) > 0
    by_name = {j.name: j for j in joints}
    names = list(skeleton.joints)
    perm = skeleton.mirror_permutation() if flip else np.arange(len(names))
    out = []
    for k, name in enumerate(names):
        src = by_name.get(names[perm[k]])
        if src is None:
            continue
        if src.x is None:
            out.append(JointLabel(name, src.visibility))
            continue
        x, y, _ = m @ np.array([src.x, src.y, 1.0])
        out.append(JointLabel(name, src.visibility, float(x), float(y)))
    return img, msk, out


def build_real(root: Path, n: int, seed: int = 0) -> dict:
    """A library of ``n`` real exemplars: tud-dev imported, then its variants added.

    Returns
    -------
    dict: ``seconds`` of the build, ``added`` exemplars, ``skipped`` variants refused
    """
    from gbdb.formats.coco import import_coco
    from gbdb.pipeline import add_exemplar
    from gbdb.store.database import init_database
    from gbdb.store.library import Library

    record = root / "bench_scale-build.json"
    lib = Library(init_database(root))
    if lib.count() >= n and record.is_file():
        # Built by an earlier run: its build time is the one to report.
        lib.db.dispose()
        return json.loads(record.read_text())
    t0 = time.perf_counter()
    if lib.count() == 0:
        report = import_coco(lib, TUD_DEV)
        print(f"  imported {len(report.added)} of tud-dev.json ({load()})", flush=True)
    originals = [i for i in lib.list() if i.labelled and i.source != "bench_scale variant"]
    skeletons = {i.template: lib.skeleton(i.template) for i in originals}
    out_dir = root.parent / f"{root.name}-variants"
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    k = lib.count() - len(originals)  # variants already there (a rerun continues)
    skipped = 0
    while lib.count() < n:
        src = originals[k % len(originals)]
        flip = (k // len(originals)) % 2 == 0
        img, msk, joints = variant(
            lib.load_image(src), lib.load_mask(src), src.joints, skeletons[src.template], rng, flip
        )
        ipath, mpath = out_dir / f"v{k:06d}.png", out_dir / f"v{k:06d}-mask.png"
        cv2.imwrite(str(ipath), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(mpath), msk.astype(np.uint8) * 255)
        try:
            add_exemplar(
                lib,
                ipath,
                mask=mpath,
                joints=joints,
                template=src.template,
                sequence=src.sequence,
                source="bench_scale variant",
            )
        except Exception as exc:  # a variant the library refuses is skipped, and counted
            skipped += 1
            if skipped <= 3:
                print(f"  variant {k} refused: {exc}")
        k += 1
        if k % 200 == 0:
            print(f"  {lib.count()} exemplars ({load()})", flush=True)
    lib.index.refresh(wait=True)
    seconds = time.perf_counter() - t0
    lib.db.dispose()
    info = {"seconds": seconds, "added": n, "skipped": skipped, "load": load()}
    record.write_text(json.dumps(info))
    return info


# -- replicated exemplars ------------------------------------------------------------------------
def _columns(con, table: str) -> list[str]:
    return [r[1] for r in con.execute(f"PRAGMA table_info({table})")]


def replicate(src: Path, dst: Path, n: int, seed: int = 0) -> dict:
    """A library of ``n`` exemplars from the real one at ``src``: files hard-linked, catalog
    rows replicated, index vectors perturbed, the snapshot written by the index's code.

    Returns
    -------
    dict: ``seconds`` of catalog and index work, ``rows`` added
    """
    from gbdb.store.database import open_database
    from gbdb.store.library import Library

    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    t0 = time.perf_counter()
    for sub in ("images", "descriptors"):
        # Content-addressed files are never rewritten: links are as good as copies.
        subprocess.run(["cp", "-al", str(src / sub), str(dst / sub)], check=True)
    shutil.copytree(src / "index", dst / "index")
    shutil.copy2(src / "gbdb.json", dst / "gbdb.json")
    with sqlite3.connect(src / "catalog.sqlite") as a, sqlite3.connect(dst / "catalog.sqlite") as b:
        a.backup(b)
    con = sqlite3.connect(dst / "catalog.sqlite")
    n_ex, max_ex = con.execute("SELECT count(*), max(id) FROM exemplars").fetchone()
    max_j = con.execute("SELECT coalesce(max(id), 0) FROM joints").fetchone()[0]
    max_d = con.execute("SELECT max(id) FROM descriptor_sets").fetchone()[0]
    cols = {t: _columns(con, t) for t in ("exemplars", "joints", "descriptor_sets")}
    codes = con.execute("SELECT id, code FROM descriptor_sets ORDER BY id").fetchall()
    rng = np.random.default_rng(seed)
    replicas = -(-n // n_ex)
    for r in range(1, replicas):
        limit = min(n_ex, n - r * n_ex)
        if limit <= 0:
            break
        ex_ids = f"(SELECT id FROM exemplars WHERE id <= {max_ex} ORDER BY id LIMIT {limit})"

        def copy(table: str, changes: dict[str, str], where: str) -> None:
            names = cols[table]
            exprs = [changes.get(c, c) for c in names]
            con.execute(
                f"INSERT INTO {table} ({', '.join(names)}) "
                f"SELECT {', '.join(exprs)} FROM {table} WHERE {where}"
            )

        copy(
            "exemplars",
            {
                "id": f"id + {r * max_ex}",
                "uid": f"substr(uid, 1, 24) || printf('%08x', {r})",
                "box_key": f"box_key || '#{r}'",
            },
            f"id IN {ex_ids}",
        )
        copy(
            "joints",
            {"id": f"id + {r * max_j}", "exemplar_id": f"exemplar_id + {r * max_ex}"},
            f"exemplar_id IN {ex_ids}",
        )
        copy(
            "descriptor_sets",
            {"id": f"id + {r * max_d}", "exemplar_id": f"exemplar_id + {r * max_ex}"},
            f"exemplar_id IN {ex_ids}",
        )
        updates = []
        for rid, code in codes:
            if code is None:
                continue
            v = np.frombuffer(code, np.float16).astype(np.float32)
            v = v * np.exp(0.3 * rng.standard_normal(len(v)))
            v = (v / max(v.sum(), 1e-12)).astype(np.float16)
            updates.append((v.tobytes(), rid + r * max_d))
        con.executemany("UPDATE descriptor_sets SET code = ? WHERE id = ?", updates)
        con.commit()
    con.close()
    t1 = time.perf_counter()
    lib = Library(open_database(dst))
    lib.index.refresh(wait=True)
    t2 = time.perf_counter()
    rows = lib.count() - n_ex
    lib.db.dispose()
    print(f"  replicated {rows} rows in {t1 - t0:.1f} s, snapshot in {t2 - t1:.1f} s ({load()})")
    return {"seconds": t2 - t0, "rows": rows, "snapshot_s": t2 - t1}


# -- measuring -----------------------------------------------------------------------------------
def query_photo(index: int) -> tuple[Path, Path, str]:
    """Image, silhouette and sequence of tud-dev's annotation ``index``."""
    doc = json.loads(TUD_DEV.read_text())
    ann = doc["annotations"][index]
    img = next(i for i in doc["images"] if i["id"] == ann["image_id"])
    base = TUD_DEV.parent
    return base / img["file_name"], base / ann["mask_file"], img["sequence"]


def index_query(root: Path, photo: Path, mask: Path, sequence: str, warm: int = 5) -> dict:
    """``Matcher.shortlist`` in this process, handed the candidates' descriptor rows from
    their summaries as ``gbdb match`` does: cold (fresh library object), then warm; and the
    catalog read of the candidates apart."""
    from gbdb import imageio
    from gbdb.pipeline import Matcher, prepare_query, settings_for
    from gbdb.store.database import open_database
    from gbdb.store.library import Library, summary_rows

    params = settings_for("match")
    lib = Library(open_database(root), params)
    t = time.perf_counter()
    summaries = lib.summaries()
    t_summ = time.perf_counter() - t
    chosen = [s for s in summaries if s.labelled and s.sequence != sequence]
    ids = [s.id for s in chosen]
    rows = summary_rows(chosen)
    image = imageio.load_image(photo)
    m = imageio.load_mask(mask, image.shape[:2])
    query = prepare_query(image, params=params, mask=m)
    matcher = Matcher(lib, params)
    times = []
    for _ in range(1 + warm):
        t = time.perf_counter()
        short = matcher.shortlist(query, ids, rows)
        times.append(time.perf_counter() - t)
    snap = lib.index.snapshot()
    lib.db.dispose()
    return {
        "cold_ms": 1000 * times[0],
        "warm_ms": 1000 * statistics.median(times[1:]),
        "summaries_ms": 1000 * t_summ,
        "shortlist": len(short),
        "candidates": len(ids),
        "snapshot_rows": 0 if snap is None else len(snap.row_ids),
    }


def one_shot(
    gbdb: str,
    root: Path,
    photo: Path,
    mask: Path,
    sequence: str,
    runs: int,
    lean: int | None = None,
) -> dict:
    """Wall time of ``gbdb match`` as a fresh process, ``runs`` times (``lean``: of
    :func:`lean_match` instead, for tud-dev's annotation ``lean``)."""
    cmd = [gbdb, "match", str(photo), "--mask", str(mask), "--db", str(root)]
    cmd += ["--exclude-sequence", sequence]
    if lean is not None:
        cmd = [sys.executable, __file__, "--lean-match", str(root), "--query", str(lean)]
    walls, loads, cpus = [], [], []
    for _ in range(runs):
        loads.append(os.getloadavg()[0])
        # The CPU time of the command and its pool's workers (reaped by it): on a loaded
        # machine the figure that moves least.
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True, cwd="/tmp")
        walls.append(time.perf_counter() - t)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
        if done.returncode != 0:
            sys.exit(f"bench_scale: {' '.join(cmd)} failed:\n{done.stderr}")
    best = next((ln for ln in done.stdout.splitlines() if "best" in ln.lower()), "")
    return {
        "median_s": statistics.median(walls),
        "min_s": min(walls),
        "walls": walls,
        "loads": loads,
        "cpus": cpus,
        "best": best.strip(),
    }


def lean_match(root: Path, photo: Path, mask: Path, sequence: str) -> None:
    """What ``gbdb match photo --mask mask --exclude-sequence SEQ`` does (default settings,
    two workers), with the candidates chosen from :meth:`Library.summaries` instead of the
    command's full ``Library.list()``: run as a fresh process by ``--lean``, it separates the
    command's catalog read from the pipeline's own cost. Prints the best exemplar and the
    stages' seconds."""
    t0 = time.perf_counter()
    from gbdb.cli.common import DEFAULT_WORKERS, match_settings

    from gbdb import imageio
    from gbdb.pipeline import Matcher, estimate_pose
    from gbdb.store.database import open_database
    from gbdb.store.library import Library

    t1 = time.perf_counter()
    params = match_settings("match")
    lib = Library(open_database(root))
    summ = [s for s in lib.summaries() if s.labelled and s.sequence != sequence]
    tpl = summ[0].template
    ids = [s.id for s in summ if s.template == tpl]
    t2 = time.perf_counter()
    image = imageio.load_image(photo)
    m = imageio.load_mask(mask, image.shape[:2])
    with Matcher(lib, params, workers=DEFAULT_WORKERS) as matcher:
        run = estimate_pose(matcher, image, ids, lib.skeleton(tpl), mask=m)
    t3 = time.perf_counter()
    best = run.best
    print(
        f"best: exemplar {best.exemplar_id}, score {best.score:.4f}; imports {t1 - t0:.2f} s, "
        f"candidates {t2 - t1:.2f} s, query {run.timings['query']:.2f} s, ranking "
        f"{run.timings['ranking']:.2f} s, total in process {t3 - t0:.2f} s"
    )


def index_bytes(root: Path) -> int:
    return disk_bytes(root / "index") if (root / "index").is_dir() else 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="1000,10000,100000", help="comma-separated sizes")
    ap.add_argument(
        "--real", type=int, default=1000, help="exemplars built in full; larger sizes replicate"
    )
    ap.add_argument("--keep", default=str(SCRATCH / "scale"), help="folder of the libraries")
    ap.add_argument("--query", type=int, default=133, help="tud-dev annotation of the query")
    ap.add_argument("--runs", type=int, default=3, help="one-shot runs per size")
    ap.add_argument("--gbdb", default=str(Path(sys.executable).with_name("gbdb")))
    ap.add_argument("--time-db", metavar="DB", help="only time the one-shot command on DB")
    ap.add_argument("--no-one-shot", action="store_true", help="skip the one-shot command")
    ap.add_argument(
        "--lean",
        action="store_true",
        help="with --time-db: time the command's pipeline with the candidates from "
        "Library.summaries() (a fresh process each run) instead of gbdb match",
    )
    ap.add_argument("--lean-match", metavar="DB", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.lean_match:
        lean_match(Path(args.lean_match), *query_photo(args.query))
        return
    photo, mask, sequence = query_photo(args.query)
    print(f"query {photo.name}, sequence {sequence} left out; {load()}")
    if args.time_db:
        r = one_shot(
            args.gbdb,
            Path(args.time_db),
            photo,
            mask,
            sequence,
            args.runs,
            args.query if args.lean else None,
        )
        walls = ", ".join(
            f"{w:.2f} s, CPU {c:.2f} s (load {ld:.1f})"
            for w, c, ld in zip(r["walls"], r["cpus"], r["loads"], strict=True)
        )
        print(f"one-shot {args.gbdb} on {args.time_db}: {walls}")
        print(f"median {r['median_s']:.2f} s, min {r['min_s']:.2f} s; {r['best']}; {load()}")
        return
    keep = Path(args.keep)
    keep.mkdir(parents=True, exist_ok=True)
    sizes = [int(s) for s in args.sizes.split(",")]
    real_root = keep / f"lib-{args.real}"
    rows = []
    real = None
    for n in sizes:
        print(f"size {n}: {load()}", flush=True)
        if n <= args.real:
            root = keep / f"lib-{n}"
            info = build_real(root, n)
            if n == args.real:
                real = info
            build = f"{1000 * info['seconds'] / n:.0f} ms (built)"
        else:
            if not (real_root / "catalog.sqlite").is_file() or real is None:
                real = build_real(real_root, args.real)
            root = keep / f"lib-{n}"
            info = replicate(real_root, root, n)
            build = (
                f"{1000 * real['seconds'] / args.real:.0f} ms real, "
                f"{1e6 * info['seconds'] / max(info['rows'], 1):.0f} us a replica"
            )
        disk = disk_bytes(root)
        iq = index_query(root, photo, mask, sequence)
        shot = None
        if not args.no_one_shot:
            shot = one_shot(args.gbdb, root, photo, mask, sequence, args.runs)
        per = disk / n
        if n > args.real:
            per_real = disk_bytes(real_root) / args.real
            disk_s = f"{per / 1e3:.0f} kB on disk ({per_real / 1e3:.0f} kB a real one)"
        else:
            disk_s = f"{per / 1e3:.0f} kB"
        row = {
            "size": n,
            "build": build,
            "disk": disk_s,
            "index": f"{index_bytes(root) / 1e6:.1f} MB",
            "iq": f"{iq['cold_ms']:.0f} / {iq['warm_ms']:.1f} ms",
            "summ": f"{iq['summaries_ms']:.0f} ms",
            "shot": "-"
            if shot is None
            else f"{shot['median_s']:.2f} / {shot['min_s']:.2f} s, "
            f"CPU {statistics.median(shot['cpus']):.2f} s "
            f"(load {min(shot['loads']):.1f}-{max(shot['loads']):.1f})",
        }
        rows.append(row)
        print(f"  {json.dumps(row)}", flush=True)
        if shot is not None:
            print(f"  {shot['best']}")
    print(
        "\n| exemplars | build per exemplar | disk per exemplar | index files | index query "
        "cold / warm | catalog summaries | one-shot `gbdb match` median / min |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['size']:,} | {r['build']} | {r['disk']} | {r['index']} | {r['iq']} | "
            f"{r['summ']} | {r['shot']} |"
        )
    print(load())


if __name__ == "__main__":
    main()
