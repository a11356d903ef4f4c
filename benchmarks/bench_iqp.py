"""Time the correspondence IQP at the paper's sizes and print the figures.

Run ``python benchmarks/bench_iqp.py``. Sizes: the global problem (n = 250 exemplar points,
m = 15 candidates, 8 nearest neighbours) and seeding (n = |P0| = 100), after section 3.3 of
Chen et al. Each problem is synthetic: points spread like a person's edge points, their images
under a similarity plus noise hidden among decoys, so the printed accuracy shows what each solver
recovers, and the time is split into building the pairwise blocks and solving.
"""

from __future__ import annotations

import math
import time

import numpy as np

from gbdb.matching import iqp
from gbdb.params import IQPParams


def person_like_points(n: int, rng: np.random.Generator) -> np.ndarray:
    """Points on a few elongated blobs (torso, limbs), about 200 px tall, (n, 2)."""
    centres = np.array([[0, -40], [0, 30], [-12, 70], [12, 70], [-25, -20], [25, -20]], float)
    spreads = np.array([[15, 30], [12, 25], [6, 30], [6, 30], [5, 25], [5, 25]], float)
    which = rng.integers(0, len(centres), size=n)
    return centres[which] + spreads[which] * rng.normal(size=(n, 2)) * 0.6


def make_problem(n: int, m: int, k: int, rng: np.random.Generator):
    pts = person_like_points(n, rng)
    rot = 0.2
    c, s = math.cos(rot), math.sin(rot)
    images = 1.05 * pts @ np.array([[c, s], [-s, c]]) + [30.0, 5.0] + rng.normal(0, 1.0, (n, 2))
    truth = rng.integers(0, m, size=n)
    angle = rng.uniform(0, 2 * np.pi, size=(n, m))
    dist = rng.uniform(4.0, 25.0, size=(n, m))
    cand = images[:, None, :] + dist[..., None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    cand[np.arange(n), truth] = images
    unary = rng.normal(0.6, 0.15, size=(n, m))
    unary[np.arange(n), truth] -= 0.1
    edges = iqp.neighbour_graph(pts, k, radius=60.0)
    # Units: a person of scale about 75 px (sqrt of silhouette area) at distortion_unit 0.01.
    unit = 0.75
    return (unary, cand, pts, edges, unit), truth


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times) * 1e3


def bench(n: int, m: int, k: int, repeats: int = 7, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    args, truth = make_problem(n, m, k, rng)
    params = IQPParams()
    problem = iqp.IQPProblem(*args[:4], unit=args[4], params=params)
    print(f"n={n} m={m} k={k}: {problem.n_edges} pairs, {problem.n_edges * m * m} block entries")

    def build():
        _ = iqp.IQPProblem(*args[:4], unit=args[4], params=params).pair_costs

    print(f"  build blocks          {best_of(build, repeats):7.2f} ms")
    _ = problem.pair_costs  # cached from here on
    for method in ("greedy", "icm", "ipfp"):
        result = iqp.solve_iqp(problem, method)
        ms = best_of(lambda method=method: iqp.solve_iqp(problem, method), repeats)
        acc = np.mean(result.labels == truth)
        print(
            f"  solve {method:6s}          {ms:7.2f} ms   cost {result.cost:.4f}"
            f"   planted labels recovered {acc:5.1%}   iterations {result.iterations}"
        )

    def end_to_end():
        iqp.solve_iqp(iqp.IQPProblem(*args[:4], unit=args[4], params=params), "icm")

    print(f"  build + icm, fresh    {best_of(end_to_end, repeats):7.2f} ms")


def bench_refinement(parts: int = 9, angles: int = 9, n: int = 25, m: int = 15, k: int = 8) -> None:
    """The refinement's shape: one small IQP per part and trial rotation."""
    rng = np.random.default_rng(1)
    made = [make_problem(n, m, k, rng) for _ in range(parts * angles)]
    params = IQPParams()

    def problems():
        return [iqp.IQPProblem(*a[:4], unit=a[4], params=params) for a, _ in made]

    print(f"refinement: {parts * angles} problems of n={n} m={m} k={k}")
    for method in ("icm", "ipfp"):
        one = best_of(lambda method=method: [iqp.solve_iqp(p, method) for p in problems()], 3)
        many = best_of(lambda method=method: iqp.solve_many(problems(), method), 3)
        print(
            f"  {method:4s} one by one {one:7.2f} ms   solve_many {many:7.2f} ms   (incl. blocks)"
        )


if __name__ == "__main__":
    bench(250, 15, 8)
    bench(100, 15, 8)
    bench(25, 15, 8)
    bench_refinement()
