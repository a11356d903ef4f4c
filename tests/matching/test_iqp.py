"""The correspondence IQP: objective, solvers against greedy and brute force, bad input."""

import itertools
import math

import numpy as np
import pytest

from gbdb.errors import InputError
from gbdb.matching import costs, iqp
from gbdb.params import IQPParams


def planted(n=60, m=8, *, rng=0, rot=0.3, noise=1.0, gap=0.1, spread=100.0, alpha=0.5, k=8):
    """Exemplar points, their images under a similarity plus noise, hidden among decoys.

    Decoys are either near the true point (a local confusion) or the true image of another
    point (a part confused with another part); their descriptor costs overlap the true one's,
    so the unary term alone is a poor guide and the pairwise term must do the work.

    Returns
    -------
    problem : IQPProblem
    truth : (n,) int
        The planted labels.
    """
    rng = np.random.default_rng(rng)
    pts = rng.uniform(0, spread, size=(n, 2))
    c, s = math.cos(rot), math.sin(rot)
    images = 1.1 * pts @ np.array([[c, s], [-s, c]]) + [40.0, -10.0]
    images += rng.normal(0, noise, size=(n, 2))
    truth = rng.integers(0, m, size=n)
    near = rng.uniform(size=(n, m)) < 0.5
    angle = rng.uniform(0, 2 * np.pi, size=(n, m))
    dist = rng.uniform(0.05, 0.2, size=(n, m)) * spread
    local = images[:, None, :] + dist[..., None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    other = images[rng.integers(0, n, size=(n, m))]
    cand = np.where(near[..., None], local, other)
    cand[np.arange(n), truth] = images
    unary = rng.normal(0.6, 0.15, size=(n, m))
    unary[np.arange(n), truth] = rng.normal(0.6 - gap, 0.15, size=n)
    edges = iqp.neighbour_graph(pts, k)
    problem = iqp.IQPProblem(unary, cand, pts, edges, params=IQPParams(alpha=alpha))
    return problem, truth


def brute_force_cost(problem: iqp.IQPProblem, labels) -> float:
    """The objective written out from the paper's formula, one pair at a time."""
    a = problem.params.alpha
    n = problem.n
    match = sum(problem.unary[i, labels[i]] for i in range(n)) / n
    dist = 0.0
    for i, j in problem.edges:
        r = problem.points[j] - problem.points[i]
        s = problem.candidates[j, labels[j]] - problem.candidates[i, labels[i]]
        c, sn = math.cos(problem.theta), math.sin(problem.theta)
        s = np.array([c * s[0] + sn * s[1], -sn * s[0] + c * s[1]])
        dist += float(costs.distortion_from_params(r, s, problem.params, unit=problem.unit))
    dist /= max(len(problem.edges), 1)
    extra = 0.0 if problem.extra is None else problem.extra[np.arange(n), labels].mean()
    return a * match + (1 - a) * (dist + extra)


def test_evaluate_matches_the_formula():
    problem, truth = planted(n=12, m=4, rng=3)
    rng = np.random.default_rng(0)
    for labels in [truth, rng.integers(0, 4, size=12)]:
        result = iqp.evaluate(problem, labels)
        assert result.cost == pytest.approx(brute_force_cost(problem, labels), rel=1e-12)
        a = problem.params.alpha
        assert result.cost == pytest.approx(a * result.match_cost + (1 - a) * result.dist_cost)


def test_pair_blocks_match_direct_distortion():
    problem, _ = planted(n=20, m=5, rng=1)
    P = problem.pair_costs
    assert P.shape == (problem.n_edges, 5, 5)
    for e, (i, j) in enumerate(problem.edges[:10]):
        for a, b in [(0, 0), (1, 3), (4, 2)]:
            r = problem.points[j] - problem.points[i]
            s = problem.candidates[j, b] - problem.candidates[i, a]
            assert P[e, a, b] == pytest.approx(float(costs.distortion(r, s)), rel=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_solvers_recover_planted_labels_better_than_greedy(seed):
    problem, truth = planted(rng=seed)
    planted_cost = iqp.evaluate(problem, truth).cost
    acc = {}
    for method in ("greedy", "icm", "ipfp"):
        result = iqp.solve_iqp(problem, method)
        acc[method] = np.mean(result.labels == truth)
        if method != "greedy":
            # The optimiser reaches at least the planted labelling's cost; where it differs
            # from the truth, the objective itself prefers a decoy.
            assert result.cost <= planted_cost + 1e-3
    assert acc["greedy"] < 0.45
    assert acc["icm"] > acc["greedy"] + 0.3
    assert acc["ipfp"] > acc["greedy"] + 0.3
    assert acc["ipfp"] >= 0.65


@pytest.mark.parametrize("seed", range(10))
def test_objective_never_worse_than_greedy(seed):
    problem, _ = planted(n=40, m=6, rng=100 + seed, gap=0.0, noise=3.0)
    greedy = iqp.solve_iqp(problem, "greedy")
    for method in ("icm", "ipfp"):
        result = iqp.solve_iqp(problem, method)
        assert result.cost <= greedy.cost + 1e-12
        # The reported cost is the cost of the reported labels.
        assert result.cost == pytest.approx(iqp.evaluate(problem, result.labels).cost)
    start = np.random.default_rng(seed).integers(0, 6, size=40)
    from_start = iqp.solve_iqp(problem, "icm", init=start)
    assert from_start.cost <= iqp.evaluate(problem, start).cost + 1e-12


@pytest.mark.parametrize("seed", range(4))
def test_tiny_case_against_brute_force(seed):
    problem, _ = planted(n=5, m=3, rng=seed, k=3, gap=0.0, noise=5.0)
    assert problem.n_edges > 0
    best = min(
        itertools.product(range(3), repeat=5),
        key=lambda lab: brute_force_cost(problem, np.array(lab)),
    )
    optimum = brute_force_cost(problem, np.array(best))
    exact = iqp.solve_iqp(problem, "exhaustive")
    np.testing.assert_array_equal(exact.labels, best)
    assert exact.cost == pytest.approx(optimum, rel=1e-12)
    for method in ("greedy", "icm", "ipfp"):
        assert iqp.solve_iqp(problem, method).cost >= optimum - 1e-12


def test_theta_undoes_a_rotation():
    problem, truth = planted(n=30, m=5, rng=2, rot=0.8, noise=0.0)
    # The planted map turns +x towards +y by 0.8 rad; undoing it leaves only scaling cost.
    turned = iqp.IQPProblem(
        problem.unary, problem.candidates, problem.points, problem.edges, theta=0.8
    )
    plain = iqp.evaluate(problem, truth).dist_cost
    undone = iqp.evaluate(turned, truth).dist_cost
    scaling_only = 0.9 * (1.1 - 1.0) / (1.1 + 1.0)
    assert undone == pytest.approx(scaling_only, abs=1e-6)
    assert plain > undone + 0.05


def test_missing_candidates_are_never_chosen():
    problem, truth = planted(n=30, m=6, rng=4)
    unary = problem.unary.copy()
    cand = problem.candidates.copy()
    unary[:, 0] = np.nan
    cand[:10, 1] = np.inf
    unary[10:, 1] = np.inf
    holey = iqp.IQPProblem(unary, cand, problem.points, problem.edges)
    for method in ("greedy", "icm", "ipfp"):
        labels = iqp.solve_iqp(holey, method).labels
        assert np.all(labels >= 2)
    with pytest.raises(InputError):
        iqp.evaluate(holey, np.zeros(30, dtype=int))


def test_extra_term_steers_labels():
    problem, truth = planted(n=30, m=6, rng=5)
    extra = np.full((30, 6), 1.0)
    extra[:, 3] = 0.0
    steered = iqp.IQPProblem(
        problem.unary, problem.candidates, problem.points, problem.edges, extra=extra
    )
    result = iqp.solve_iqp(steered, "icm")
    assert np.mean(result.labels == 3) > 0.9
    assert result.extra_cost == pytest.approx(np.mean(result.labels != 3))
    assert result.cost == pytest.approx(brute_force_cost(steered, result.labels), rel=1e-12)


def test_alpha_one_is_greedy_and_means_normalise_size():
    problem, _ = planted(n=30, m=6, rng=6, alpha=1.0)
    greedy = iqp.solve_iqp(problem, "greedy").labels
    for method in ("icm", "ipfp"):
        np.testing.assert_array_equal(iqp.solve_iqp(problem, method).labels, greedy)
    # Two far-apart copies of one problem cost what one copy does: means, not sums.
    one, truth = planted(n=20, m=4, rng=7)
    shifted = one.points + 1e4
    both = iqp.IQPProblem(
        np.vstack([one.unary, one.unary]),
        np.vstack([one.candidates, one.candidates + 1e4]),
        np.vstack([one.points, shifted]),
        np.vstack([one.edges, one.edges + 20]),
    )
    assert iqp.evaluate(both, np.r_[truth, truth]).cost == pytest.approx(
        iqp.evaluate(one, truth).cost
    )


def test_no_edges_and_single_point():
    problem, _ = planted(n=7, m=4, rng=8)
    alone = iqp.IQPProblem(problem.unary, problem.candidates, problem.points, np.zeros((0, 2)))
    for method in iqp.METHODS:
        result = iqp.solve_iqp(alone, method)
        np.testing.assert_array_equal(result.labels, problem.unary.argmin(axis=1))
        assert result.dist_cost == 0.0
    single = iqp.IQPProblem(np.array([[0.3, 0.1]]), np.zeros((1, 2, 2)), np.zeros((1, 2)), [])
    assert iqp.solve_iqp(single).labels.tolist() == [1]


def test_collapsed_matches_are_penalised():
    # Two exemplar points; candidate 0 of both is the same query point.
    unary = np.zeros((2, 2))
    cand = np.array([[[5.0, 5.0], [0.0, 0.0]], [[5.0, 5.0], [10.0, 0.0]]])
    problem = iqp.IQPProblem(unary, cand, np.array([[0.0, 0.0], [10.0, 0.0]]), [[0, 1]])
    assert iqp.solve_iqp(problem, "exhaustive").labels.tolist() == [1, 1]
    collapsed = iqp.evaluate(problem, np.array([0, 0]))
    assert collapsed.dist_cost == pytest.approx(costs.max_distortion())


def test_neighbour_graph():
    rng = np.random.default_rng(9)
    pts = rng.uniform(0, 100, size=(50, 2))
    edges = iqp.neighbour_graph(pts, k=4, radius=20.0)
    assert edges.dtype == np.int64 and edges.shape[1] == 2
    assert np.all(edges[:, 0] < edges[:, 1])
    assert len(np.unique(edges, axis=0)) == len(edges)
    lengths = np.linalg.norm(pts[edges[:, 1]] - pts[edges[:, 0]], axis=1)
    assert lengths.max() <= 20.0
    # Every point is joined to its nearest neighbour when that is within the radius.
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(50) * 1e9
    pairs = {tuple(e) for e in edges.tolist()}
    for i in range(50):
        j = int(d[i].argmin())
        if d[i, j] <= 20.0:
            assert (min(i, j), max(i, j)) in pairs
    assert iqp.neighbour_graph(pts[:1], k=4).shape == (0, 2)


def test_deterministic():
    problem, _ = planted(rng=10)
    a = iqp.solve_iqp(problem, "ipfp")
    problem2, _ = planted(rng=10)
    b = iqp.solve_iqp(problem2, "ipfp")
    np.testing.assert_array_equal(a.labels, b.labels)
    assert a.cost == b.cost


@pytest.mark.parametrize(
    "change",
    [
        dict(unary=np.zeros((3, 2, 1))),
        dict(candidates=np.zeros((3, 3, 2))),
        dict(points=np.zeros((2, 2))),
        dict(edges=np.array([[0, 5]])),
        dict(edges=np.array([[0.0, 1.0]])),
        dict(extra=np.zeros((3, 3))),
        dict(unary=np.full((3, 2), np.inf)),
        dict(unit=0.0),
        dict(theta=float("nan")),
    ],
)
def test_bad_problem_raises(change):
    args = dict(
        unary=np.zeros((3, 2)),
        candidates=np.zeros((3, 2, 2)),
        points=np.zeros((3, 2)),
        edges=np.array([[0, 1]]),
    )
    args.update(change)
    with pytest.raises(InputError):
        iqp.IQPProblem(**args)


def test_bad_solver_calls_raise():
    problem, _ = planted(n=20, m=4, rng=11)
    with pytest.raises(InputError):
        iqp.solve_iqp(problem, "simulated_annealing")
    with pytest.raises(InputError):
        iqp.solve_iqp(problem, "exhaustive")
    with pytest.raises(InputError):
        iqp.evaluate(problem, np.zeros(19, dtype=int))
    with pytest.raises(InputError):
        iqp.evaluate(problem, np.full(20, 4))


def test_solve_many_matches_solving_one_by_one():
    problems = [
        planted(n=n, m=m, rng=20 + k)[0]
        for k, (n, m) in enumerate([(15, 4), (30, 6), (5, 3), (1, 3)])
    ]
    together = iqp.solve_many(problems, "icm")
    for p, r in zip(problems, together, strict=True):
        alone = iqp.solve_iqp(p, "icm")
        np.testing.assert_array_equal(r.labels, alone.labels)
        assert r.cost == pytest.approx(alone.cost)
    for p, r in zip(problems, iqp.solve_many(problems, "ipfp"), strict=True):
        np.testing.assert_array_equal(r.labels, iqp.solve_iqp(p, "ipfp").labels)
        assert r.cost <= iqp.solve_iqp(p, "greedy").cost + 1e-12
    exact = iqp.solve_many(problems[2:], "exhaustive")
    assert [r.cost for r in exact] == [iqp.solve_iqp(p, "exhaustive").cost for p in problems[2:]]
    assert iqp.solve_many([]) == []
    with pytest.raises(InputError):
        iqp.solve_many(problems, "annealing")


def test_settings_out_of_range_are_refused_when_built():
    with pytest.raises(InputError, match="alpha"):
        IQPParams(alpha=1.5)
    with pytest.raises(InputError, match="method"):
        IQPParams(method="ipfb")
