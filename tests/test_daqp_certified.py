"""daqp-hierarchical's certified path against the rewriting, the reference cascade, LAPACK."""

import numpy as np
import pytest
from hqp_reference import reference_cascade
from hypothesis import HealthCheck, given, settings
from test_hqp_solvers import data_scale, integer_stacks, residuals_at

import hqp
from benchmarks.hqp_speed import daqp_direct
from benchmarks.paper_shaped_stacks import paper_shaped_stacks
from hqp.solution import _level_result_and_scale, make_solution
from hqp.solvers import daqp_kernels
from hqp.solvers.daqp_certified import NORM_RANGE
from hqp.solvers.daqp_hierarchy import CONDITION_LIMIT, DaqpHierarchicalSolver

HYPOTHESIS = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)


def both(stack: hqp.Stack) -> tuple[hqp.Solution, hqp.Solution]:
    """The stack by the default solver and by the rewriting path alone."""
    return DaqpHierarchicalSolver().solve(stack), DaqpHierarchicalSolver(certify=False).solve(stack)


def projected_spreads(stack: hqp.Stack) -> list[float]:
    """Each level's equality rows' singular-value spread out of the span above (numpy SVD)."""
    spreads, above = [], np.zeros((0, stack.n))
    for level in stack.levels:
        A = level.A
        if A.shape[0]:
            if above.shape[0]:
                basis = np.linalg.svd(above, full_matrices=False)[2]
                A = A - (A @ basis.T) @ basis
            s = np.linalg.svd(A, compute_uv=False)
            spreads.append(float(s[0] / s[-1]) if s[-1] > 0 else np.inf)
            above = np.concatenate([above, level.A])
    return spreads


def test_paper_shaped_stacks_take_the_certified_path_and_match_the_rewriting():
    for stack in list(paper_shaped_stacks(27, 200, seed=3))[::10]:
        fast, reference = both(stack)
        assert fast.extras.get("certified")
        assert "certified" not in reference.extras
        np.testing.assert_allclose(fast.x, reference.x, atol=1e-8 * (1 + np.abs(reference.x).max()))
        np.testing.assert_allclose(fast.residuals, reference.residuals, atol=1e-9)
        assert fast.status == reference.status
        exact = residuals_at(stack, fast.x)  # make_solution's own computation
        np.testing.assert_allclose(fast.residuals, exact, rtol=1e-12, atol=1e-14)


@HYPOTHESIS
@given(stack=integer_stacks())
def test_random_stacks_match_the_reference_whichever_path_they_take(stack):
    x_ref = reference_cascade(stack)
    fast, rewritten = both(stack)
    tol = 1e-5 * (1 + data_scale(stack))
    np.testing.assert_allclose(fast.residuals, residuals_at(stack, x_ref), rtol=tol, atol=tol)
    np.testing.assert_allclose(fast.residuals, rewritten.residuals, rtol=tol, atol=tol)
    assert fast.status == make_solution(
        stack, fast.x, solve_time=0.0, solver="check", tolerance=1e-6).status


def test_an_unmet_level_of_unequal_rows_is_not_certified():
    """Two conflicting rows of norms 1 and 3: DAQP's weights move the point; rewrite instead."""
    level = hqp.Level([hqp.Equality(np.array([[1.0, 0.0], [3.0, 0.0]]), np.array([1.0, 0.0]))])
    stack = hqp.Stack([level])
    fast, reference = both(stack)
    assert "certified" not in fast.extras
    np.testing.assert_allclose(fast.x, [0.1, 0.0], atol=1e-8)  # (1 + 0) / (1 + 9)
    np.testing.assert_allclose(fast.x, reference.x, atol=1e-12)


def test_an_unmet_level_of_equal_rows_is_certified_at_the_cascades_point():
    """A limit above holds two equal-norm goal rows back: their weights are equal, certified."""
    limit = hqp.Inequality(np.array([[1.0, 1.0, 0.0, 0.0]]), [-np.inf], [-1.0], "limit")
    goal = hqp.Equality(3.0 * np.eye(4)[:2], [1.0, 2.0], "goal")
    stack = hqp.Stack([hqp.Level([limit]), hqp.Level([goal])])
    fast, reference = both(stack)
    assert fast.extras.get("certified")
    assert fast.levels[1].residual > 0.1
    np.testing.assert_allclose(fast.x, reference_cascade(stack), atol=1e-7)
    np.testing.assert_allclose(fast.x, reference.x, atol=1e-8)
    assert fast.extras["reweighed_levels"] == ()
    # The same goal with one row of norm 1: DAQP would weigh it 9 times more,
    # so the level goes to DAQP once more, rewritten to rows of one norm.
    unequal = hqp.Equality(np.diag([3.0, 1.0, 0.0, 0.0])[:2], [1.0, 2.0 / 3.0], "goal")
    stack = hqp.Stack([hqp.Level([limit]), hqp.Level([unequal])])
    fast, reference = both(stack)
    assert fast.extras["reweighed_levels"] == (1,)
    expected = reference_cascade(stack)
    np.testing.assert_allclose(fast.x, expected, atol=1e-7)
    np.testing.assert_allclose(reference.x, expected, atol=1e-7)
    assert np.abs(daqp_direct(stack) - expected).max() > 1e-2  # DAQP's own weights
    solver = DaqpHierarchicalSolver()  # the next solve re-weighs before its first call
    first, second = solver.solve(stack), solver.solve(stack)
    assert first.extras["iterations"] > second.extras["iterations"]
    np.testing.assert_allclose(second.x, first.x, atol=1e-12)
    met = hqp.Stack([hqp.Level([limit]), hqp.Level([hqp.Equality(unequal.A, [-6.0, 0.0])])])
    np.testing.assert_allclose(solver.solve(met).x, reference_cascade(met), atol=1e-7)
    assert solver.solve(met).extras["reweighed_levels"] == ()  # met: the hint is dropped


def test_a_last_level_c_identity_is_certified_and_other_dependent_rows_are_not():
    """Posture rows ``3 I`` below a goal: 6 equality rows in 4 variables, two kept."""
    rng = np.random.default_rng(5)
    top = hqp.Equality(rng.standard_normal((2, 4)), rng.standard_normal(2), "top")
    target = rng.standard_normal(4)
    for rows, certified in ((3.0 * np.eye(4), True), (np.diag([3.0, 3.0, 3.0, 2.0]), False)):
        stack = hqp.Stack([hqp.Level([top]), hqp.Level([hqp.Equality(rows, target, "posture")])])
        fast, reference = both(stack)
        assert bool(fast.extras.get("certified")) is certified
        assert fast.levels[1].residual > 0.1
        np.testing.assert_allclose(fast.x, reference_cascade(stack), atol=1e-7)
        np.testing.assert_allclose(fast.x, reference.x, atol=1e-8)


def test_rows_parallel_across_levels_are_not_certified():
    """A row of level 1 parallel to level 0's (conflicting target): the rewriting drops it."""
    stack = hqp.Stack([
        hqp.Level([hqp.Equality(np.array([[1.0, 1.0, 0.0]]), np.array([1.0]))]),
        hqp.Level([hqp.Equality(np.array([[2.0, 2.0, 0.0], [0.0, 0.0, 1.0]]),
                                np.array([5.0, 1.0]))]),
    ])
    fast, reference = both(stack)
    assert "certified" not in fast.extras
    np.testing.assert_allclose(fast.x, reference_cascade(stack), atol=1e-7)


def test_hard_bounds_and_damping():
    stack = next(iter(paper_shaped_stacks(27, 1, seed=5)))
    for bound, reweighed in ((10.0, ()), (0.05, (3,))):  # 0.05: the goal is left unmet
        bounded = hqp.Stack(stack.levels, lb=-bound * np.ones(27), ub=bound * np.ones(27))
        fast, reference = both(bounded)
        assert fast.extras["reweighed_levels"] == reweighed
        assert np.abs(fast.x).max() <= bound + 1e-9
        np.testing.assert_allclose(fast.residuals, reference.residuals, atol=1e-8)
        np.testing.assert_allclose(fast.x, reference.x, atol=1e-8)
    damped = DaqpHierarchicalSolver(damping=1e-3).solve(stack)
    assert "certified" not in damped.extras  # damping changes the problem: rewrite


def test_prepare_certifies_only_levels_the_svd_finds_well_conditioned():
    rng = np.random.default_rng(0)
    certified = refused = 0
    for trial in range(300):
        n = int(rng.integers(3, 9))
        sizes = [int(rng.integers(1, 4)) for _ in range(int(rng.integers(1, 4)))]
        levels = []
        for m in sizes:
            A = rng.standard_normal((m, n))
            if trial % 3 == 0:  # near-dependent rows
                A[-1] = A[0] + 10.0 ** -rng.uniform(1, 8) * rng.standard_normal(n)
            A *= 10.0 ** rng.uniform(-3, 3)
            levels.append(hqp.Level([hqp.Equality(A, rng.standard_normal(m))]))
        stack = hqp.Stack(levels)
        M = np.concatenate([lv.A for lv in levels])
        target = np.concatenate([lv.b for lv in levels])
        ends = np.cumsum(sizes)
        level_rows = np.stack([ends - sizes, ends, ends], axis=1).astype(np.int64)
        unit, norms = np.empty_like(M), np.empty(M.shape[0])
        lower, upper = np.empty(M.shape[0]), np.empty(M.shape[0])
        size = min(M.shape)
        targets = np.full_like(target, np.nan)  # an equality row's upper bound: written
        code = daqp_kernels.prepare(M, target, targets, level_rows, -1,
                                    NORM_RANGE, CONDITION_LIMIT, True, unit, lower, upper,
                                    norms, np.empty((2, M.shape[0]), np.int64),
                                    np.full((2, size, size), np.nan))  # never read unwritten
        np.testing.assert_array_equal(targets, target)
        np.testing.assert_allclose(norms, np.linalg.norm(M, axis=1), rtol=1e-14)
        np.testing.assert_allclose(unit, M / norms[:, None], rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(upper, target / norms, rtol=1e-14)
        spreads = projected_spreads(stack)
        if code == daqp_kernels.READY:
            certified += 1
            assert max(spreads) < CONDITION_LIMIT
        else:
            assert code == daqp_kernels.NOT_CERTIFIED
            refused += 1
            # The Frobenius bound is loose by at most sqrt(m) per factor.
            assert sum(sizes) > n or max(spreads) > CONDITION_LIMIT / max(sizes)
    assert certified > 50 and refused > 50


def test_prepare_refuses_rows_out_of_range():
    M = np.array([[1.0, 0.0], [0.0, 0.0]])
    b = np.zeros(2)
    scratch = [np.empty_like(M), np.empty(2), np.empty(2), np.empty(2),
               np.empty((2, 2), np.int64), np.empty((2, 2, 2))]
    code = daqp_kernels.prepare(M, b, b, np.array([[0, 2, 2]]), -1, NORM_RANGE, 1e4, True,
                                *scratch)
    assert code == daqp_kernels.OUT_OF_RANGE


def test_judge_kernel_matches_make_solution():
    rng = np.random.default_rng(1)
    A, C = rng.standard_normal((3, 5)), rng.standard_normal((4, 5))
    lower = rng.standard_normal(4)
    upper = lower + rng.uniform(0, 1, 4)
    upper[2] = np.inf
    stack = hqp.Stack([
        hqp.Level([hqp.Equality(A, rng.standard_normal(3)), hqp.Inequality(C, lower, upper)]),
        hqp.Level([hqp.Equality(np.eye(5)[:2], [0.0, 0.0])]),
    ])
    levels = stack.levels
    M = np.concatenate([a for lv in levels for a in (lv.A, lv.C)])
    low = np.concatenate([a for lv in levels for a in (lv.b, lv.lower)])
    up = np.concatenate([a for lv in levels for a in (lv.b, lv.upper)])
    x = rng.standard_normal(5)
    x[:2] = 0.0  # level 1 met, level 0 not
    y, r, results = np.empty(9), np.empty(9), np.empty((2, 3))
    codes = np.empty(2, dtype=np.int64)
    rows = np.array([[0, 3, 7], [7, 9, 9]], dtype=np.int64)
    worst = daqp_kernels.judge(M, x, low, up, np.linalg.norm(M, axis=1), rows,
                               np.zeros(2, dtype=bool), (1e-9, 1e-9, 1e-12), y, r, results, codes)
    assert worst == daqp_kernels.VIOLATED
    np.testing.assert_allclose(y, M @ x, rtol=1e-13)
    np.testing.assert_allclose(r, M @ x - np.clip(M @ x, low, up), atol=1e-13)
    expected = make_solution(stack, x, solve_time=0.0, solver="check", tolerance=0.0)
    for k, level in enumerate(expected.levels):
        np.testing.assert_allclose(results[k, :2], [level.equality_residual,
                                                    level.inequality_violation], rtol=1e-12)
        scale = _level_result_and_scale(stack.levels[k], x)[1]
        np.testing.assert_allclose(results[k, 2], scale, rtol=1e-12)
    assert codes[1] == daqp_kernels.MET
    assert codes[0] == daqp_kernels.VIOLATED  # unequal random rows, violated inequalities


@pytest.mark.parametrize("name", ["two_panda_dt0.1_stack_2", "panda_conflicting_goals_stack"])
def test_the_shared_hard_stacks_are_left_to_the_rewriting(name):
    from test_hqp_reliability import load_stack

    solution = hqp.solve(load_stack(name), solver="daqp-hierarchical")
    assert "certified" not in solution.extras


def test_mix_kernel_keeps_the_residual_with_rows_of_one_norm():
    rng = np.random.default_rng(2)
    A, b = rng.standard_normal((6, 7)) * [[1], [2], [3], [1], [5], [0.1]], rng.standard_normal(6)
    C, lower, upper = rng.standard_normal((2, 7)), -np.ones(2), np.ones(2)
    M = np.concatenate([A, C])
    low, up = np.concatenate([b, lower]), np.concatenate([b, upper])
    rows = np.array([[0, 6, 8]], dtype=np.int64)
    out_M, out_low, out_up = np.empty((10, 7)), np.empty(10), np.empty(10)
    daqp_kernels.mix(M, low, up, rows, np.array([True]), out_M, out_low, out_up)
    norms = np.linalg.norm(out_M[:8], axis=1)
    np.testing.assert_allclose(norms, norms[0], rtol=1e-12)  # 8 rows (next power of two)
    np.testing.assert_array_equal(out_low[:8], out_up[:8])
    np.testing.assert_array_equal(out_M[8:], C)
    np.testing.assert_array_equal(out_low[8:], lower)
    for x in rng.standard_normal((5, 7)):
        np.testing.assert_allclose(np.linalg.norm(out_M[:8] @ x - out_low[:8]),
                                   np.linalg.norm(A @ x - b), rtol=1e-12)


def test_a_reused_solver_answers_as_a_fresh_one_on_each_stack_of_one_structure():
    # The rows go into per-structure buffers that every solve overwrites: nothing
    # of the previous stack may remain (an equality row's upper bound, l = u rows).
    rng = np.random.default_rng(3)
    reused, compared = DaqpHierarchicalSolver(), 0
    for _ in range(40):
        n = 6
        lower = rng.uniform(-1.0, 0.0, 3)
        upper = lower + rng.uniform(0.0, 1.0, 3)
        upper[1] = lower[1]  # an l = u row: an equality of its level
        stack = hqp.Stack([
            hqp.Level([hqp.Inequality(rng.standard_normal((3, n)), lower, upper)]),
            hqp.Level([hqp.Equality(rng.standard_normal((2, n)), rng.standard_normal(2)),
                       hqp.Inequality(rng.standard_normal((2, n)), -np.ones(2), np.ones(2))]),
            hqp.Level([hqp.Equality(rng.standard_normal((3, n)), rng.standard_normal(3))]),
        ])
        again, fresh = reused.solve(stack), DaqpHierarchicalSolver().solve(stack)
        assert again.extras.get("certified") == fresh.extras.get("certified")
        if again.extras.get("reweighed_levels") == fresh.extras.get("reweighed_levels"):
            compared += again.extras.get("certified", False)
            np.testing.assert_array_equal(again.x, fresh.x)
            assert again.levels == fresh.levels
    assert compared > 20
