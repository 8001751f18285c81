"""Every backend against independent references: what strict priority means.

Level k minimises its residual over the set that keeps every higher level at
its optimum; the remaining freedom goes to min ||x||.
"""

import numpy as np
import pytest
from conftest import ALL_SOLVERS, QP_SOLVERS, solver_tolerance
from hqp_reference import lexicographic_least_squares, reference_cascade
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import hqp
from hqp.solution import make_solution
from hqp.solvers.daqp_rows import equal_norm_rows


def residuals_at(stack: hqp.Stack, x: np.ndarray) -> np.ndarray:
    return make_solution(stack, x, solve_time=0.0, solver="reference", tolerance=0.0).residuals


def solve(stack: hqp.Stack, solver: str) -> hqp.Solution:
    return hqp.solve(stack, solver=solver)


def random_equality_stack(rng: np.random.Generator, n: int, sizes: list[tuple[int, int]]):
    """Levels of (rows, rank): rank < rows gives redundant rows; targets conflict."""
    levels = []
    for k, (m, rank) in enumerate(sizes):
        A = rng.standard_normal((m, rank)) @ rng.standard_normal((rank, n))
        levels.append(hqp.Level([hqp.Equality(A, rng.standard_normal(m), f"e{k}")], f"L{k}"))
    return hqp.Stack(levels)


EQUALITY_CASES = {
    "feasible": (6, [(2, 2), (3, 3)]),
    "conflicting": (5, [(3, 3), (4, 4)]),
    "rank_deficient": (7, [(4, 2), (5, 3), (3, 3)]),
    "no_freedom_left": (4, [(4, 4), (2, 2)]),
    "overdetermined_first": (3, [(5, 3), (2, 2)]),
}


@pytest.mark.parametrize("case", EQUALITY_CASES, ids=EQUALITY_CASES)
def test_equality_stacks_match_the_svd_recursion(exact_solver, case):
    n, sizes = EQUALITY_CASES[case]
    stack = random_equality_stack(np.random.default_rng(len(case)), n, sizes)
    x_ref = lexicographic_least_squares(stack)
    solution = hqp.solve(stack, solver=exact_solver)
    tol = solver_tolerance(exact_solver)
    np.testing.assert_allclose(solution.residuals, residuals_at(stack, x_ref), rtol=tol, atol=tol)
    np.testing.assert_allclose(solution.x, x_ref, atol=tol * (1 + np.abs(x_ref).max()))


def mixed_stack(seed: int, n: int = 6) -> hqp.Stack:
    """Inequalities at several levels, unit inequality rows, hard bounds, conflicts."""
    rng = np.random.default_rng(seed)

    def unit_rows(m):
        C = rng.standard_normal((m, n))
        return C / np.linalg.norm(C, axis=1, keepdims=True)

    return hqp.Stack(
        [
            hqp.Level([hqp.Equality(rng.standard_normal((2, n)), rng.standard_normal(2), "c")]),
            hqp.Level([hqp.Inequality(unit_rows(4), np.full(4, 0.2), np.full(4, 0.5), "limits")]),
            hqp.Level([hqp.Inequality(unit_rows(3), np.full(3, -np.inf), [-0.8, 0.1, 2.0], "d")]),
            hqp.Level([hqp.Equality(rng.standard_normal((3, n)), 3 * rng.standard_normal(3), "g")]),
        ],
        lb=np.full(n, -1.5),
        ub=np.full(n, 1.5),
    )


@pytest.mark.parametrize("seed", range(4))
def test_inequality_stacks_match_the_reference_cascade(qp_solver, seed):
    stack = mixed_stack(seed)
    x_ref = reference_cascade(stack)
    solution = solve(stack, qp_solver)
    tol = solver_tolerance(qp_solver)
    np.testing.assert_allclose(solution.residuals, residuals_at(stack, x_ref), rtol=tol, atol=tol)
    np.testing.assert_allclose(solution.x, x_ref, atol=10 * tol)
    assert solution.bound_violation <= tol


@pytest.mark.parametrize("seed", range(4))
def test_backends_agree_with_each_other(seed):
    stack = mixed_stack(seed)
    results = {name: solve(stack, name) for name in QP_SOLVERS}
    first = results["proxsuite"].residuals
    for name, solution in results.items():
        residuals = solution.residuals
        tol = solver_tolerance(name)
        np.testing.assert_allclose(residuals, first, rtol=tol, atol=tol, err_msg=name)


def test_closed_form_two_levels(qp_solver):
    """L0: x1 + x2 = 1, x1 <= 0.3; L1: x1 = 1, x2 = 1  ->  x = (0.3, 0.7)."""
    stack = hqp.Stack(
        [
            hqp.Level(
                [
                    hqp.Equality([[1.0, 1.0]], [1.0], "sum"),
                    hqp.Inequality([[1.0, 0.0]], [-np.inf], [0.3], "cap"),
                ]
            ),
            hqp.Level([hqp.Equality(np.eye(2), [1.0, 1.0], "ones")]),
        ]
    )
    solution = hqp.solve(stack, solver=qp_solver)
    tol = solver_tolerance(qp_solver)
    np.testing.assert_allclose(solution.x, [0.3, 0.7], atol=tol)
    assert solution.levels[0].residual <= tol
    assert solution.levels[1].residual == pytest.approx(np.hypot(0.7, 0.3), abs=tol)
    assert solution.status is hqp.Status.RESIDUAL


@pytest.mark.parametrize("seed", range(3))
def test_a_conflicting_lower_level_never_changes_higher_levels(qp_solver, seed):
    stack = mixed_stack(seed)
    rng = np.random.default_rng(100 + seed)
    conflict = hqp.Level([hqp.Equality(rng.standard_normal((6, 6)), 10 * rng.standard_normal(6))])
    extended = hqp.Stack([*stack.levels, conflict], lb=stack.lb, ub=stack.ub)
    base, more = solve(stack, qp_solver).residuals, solve(extended, qp_solver).residuals
    tol = solver_tolerance(qp_solver)
    np.testing.assert_allclose(more[: len(base)], base, rtol=tol, atol=tol)


def test_tie_break_is_the_min_norm_solution(exact_solver):
    rng = np.random.default_rng(7)
    A, b = rng.standard_normal((2, 5)), rng.standard_normal(2)
    stack = hqp.Stack([hqp.Level([hqp.Equality(A, b)])])
    solution = hqp.solve(stack, solver=exact_solver)
    tol = solver_tolerance(exact_solver)
    np.testing.assert_allclose(solution.x, np.linalg.pinv(A) @ b, atol=tol)
    assert solution.status is hqp.Status.OPTIMAL


def test_hard_bounds_hold_at_every_level(qp_solver):
    stack = hqp.Stack(
        [hqp.Level([hqp.Equality(np.eye(3), [5.0, -5.0, 0.5])])], lb=-np.ones(3), ub=np.ones(3)
    )
    solution = hqp.solve(stack, solver=qp_solver)
    tol = solver_tolerance(qp_solver)
    np.testing.assert_allclose(solution.x, [1.0, -1.0, 0.5], atol=tol)
    assert solution.bound_violation <= tol


def test_regularisation_does_not_leak_into_lower_levels():
    """OpenSoT issue 159: freezing regularised rows would saturate the null space."""
    stack = hqp.Stack(
        [
            hqp.Level([hqp.Inequality([[1.0, 1.0, 0.0]], [1.0], [1.0], "plane")]),
            hqp.Level([hqp.Equality([[1.0, -1.0, 0.0], [0.0, 0.0, 1.0]], [0.2, 3.0], "inside")]),
        ]
    )
    for name in ("proxsuite", "qpsolvers:quadprog"):
        solution = hqp.solve(stack, solver=name, regularization=1e-8)
        np.testing.assert_allclose(solution.x, [0.6, 0.4, 3.0], atol=1e-6)
        assert solution.status is hqp.Status.OPTIMAL


def test_warm_and_cold_solves_agree_and_reset_handles_new_dimensions():
    from benchmarks.paper_shaped_stacks import paper_shaped_stacks

    warm = hqp.make_solver("proxsuite")
    for stack in list(paper_shaped_stacks(27, 60))[::6]:
        cold = hqp.solve(stack, solver="proxsuite", reuse_active_set=False)
        np.testing.assert_allclose(warm.solve(stack).x, cold.x, atol=1e-6)
    smaller = mixed_stack(0)
    np.testing.assert_allclose(warm.solve(smaller).x, reference_cascade(smaller), atol=1e-6)
    warm.reset()
    np.testing.assert_allclose(warm.solve(smaller).x, reference_cascade(smaller), atol=1e-6)


def test_equality_only_backends_refuse_inequalities_and_bounds(equality_only_solver):
    name = equality_only_solver
    inequality = hqp.Stack([hqp.Level([hqp.Inequality(np.eye(2), [0, 0], [1, 1], "box")])])
    with pytest.raises(hqp.UnsupportedTask, match="'box'"):
        hqp.solve(inequality, solver=name)
    bounded = hqp.Stack([hqp.Level([hqp.Equality(np.eye(2), [0, 0])])], lb=-np.ones(2))
    with pytest.raises(hqp.UnsupportedTask, match="hard bounds"):
        hqp.solve(bounded, solver=name)
    with pytest.raises(hqp.UnsupportedTask, match="hard bounds"):
        hqp.solve(bounded, solver=name, inequalities="active_set")


@pytest.mark.parametrize("name", ALL_SOLVERS)
def test_every_solver_says_whether_it_takes_inequalities(name):
    """supports_inequalities is what solve does: a box level is kept, or refused."""
    stack = hqp.Stack(
        [
            hqp.Level([hqp.Inequality(np.eye(2), [-np.inf, -np.inf], [0.5, 0.5], "box")]),
            hqp.Level([hqp.Equality(np.eye(2), [1.0, -2.0], "target")]),
        ]
    )
    solver = hqp.make_solver(name)
    assert isinstance(solver.supports_inequalities, bool)
    if not solver.supports_inequalities:
        with pytest.raises(hqp.UnsupportedTask):
            solver.solve(stack)
        solver = hqp.make_solver(name, inequalities="active_set")
        assert solver.supports_inequalities
    x = solver.solve(stack).x
    assert x[0] <= 0.5 + solver_tolerance(name)


def test_the_active_set_turns_violated_inequalities_into_equalities():
    """Algorithm 1 + active set: x1 + x2 = 2 (L0) while x1 <= 0.5 (L1), x = 0 wish (L2)."""
    stack = hqp.Stack(
        [
            hqp.Level([hqp.Equality([[1.0, 1.0]], [2.0])]),
            hqp.Level([hqp.Inequality([[1.0, 0.0]], [-np.inf], [0.5])]),
            hqp.Level([hqp.Equality(np.eye(2), [0.0, 0.0])]),
        ]
    )
    plain = hqp.solve(hqp.Stack([stack.levels[0], stack.levels[2]]), solver="pinv").x
    assert plain[0] > 0.5  # the equality-only recursion alone breaks the limit
    solution = hqp.solve(stack, solver="pinv", inequalities="active_set")
    np.testing.assert_allclose(solution.x, [0.5, 1.5], atol=1e-12)
    np.testing.assert_allclose(solution.x, hqp.solve(stack).x, atol=1e-8)
    # The residuals are those of the equality stack solved: the active row met exactly.
    assert solution.levels[1].residual <= 1e-12


def test_dls_is_section_iv_c_damped_and_keeps_priorities():
    rng = np.random.default_rng(3)
    A1, b1 = rng.standard_normal((3, 7)), rng.standard_normal(3)
    A2, b2 = rng.standard_normal((3, 7)), rng.standard_normal(3)
    one = hqp.Stack([hqp.Level([hqp.Equality(A1, b1)])])
    w = np.linalg.norm(b1) + 1e-3  # W = ||e_1|| I + 1e-3 I
    expected = np.linalg.solve(A1.T @ A1 + w * np.eye(7), A1.T @ b1)
    np.testing.assert_allclose(hqp.solve(one, solver="dls").x, expected, atol=1e-12)
    two = hqp.Stack([*one.levels, hqp.Level([hqp.Equality(A2, b2)])])
    x2 = hqp.solve(two, solver="dls").x
    np.testing.assert_allclose(A1 @ x2, A1 @ expected, atol=1e-10)  # level 2 acts in null(A1)


def test_solver_error_carries_the_level_and_the_backend_status():
    stack = mixed_stack(1)
    solver = hqp.make_solver("proxsuite", max_iter=1, reuse_active_set=False, fallback=False)
    with pytest.raises(hqp.SolverError) as caught:
        solver.solve(stack)
    error = caught.value
    assert error.level in range(len(stack.levels)) or error.level == -1
    assert "MAX_ITER" in str(error.status) or "INFEASIBLE" in str(error.status)
    assert error.solver == "proxsuite" and error.partial.shape == (stack.n,)


def test_equal_norm_rows_keeps_the_residual():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((5, 4)) * np.array([[0.01], [1], [10], [3], [0.5]])
    b = rng.standard_normal(5)
    A2, b2 = equal_norm_rows(A, b)
    norms = np.linalg.norm(A2, axis=1)
    np.testing.assert_allclose(norms, norms[0])
    offsets = []
    for _ in range(5):
        x = rng.standard_normal(4)
        offsets.append(np.sum((A @ x - b) ** 2) - np.sum((A2 @ x - b2) ** 2))
    np.testing.assert_allclose(offsets, offsets[0], atol=1e-9)


def test_daqp_hierarchical_undoes_row_normalisation_of_equalities():
    """Conflicting equality rows of very different norms: the raw optimum."""
    A = np.array([[100.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    stack = hqp.Stack([hqp.Level([hqp.Equality(A, [1.0, 1.0, 0.0])])])
    x_raw = np.linalg.lstsq(A, [1.0, 1.0, 0.0], rcond=None)[0]
    np.testing.assert_allclose(hqp.solve(stack, solver="daqp-hierarchical").x, x_raw, atol=1e-6)


def test_daqp_hierarchical_weighs_violated_rows_as_the_cascades():
    """DAQP measures a violated row as viol / ||c_i||; the backend re-weighs such levels.

    10 x >= 10 and x <= 0 conflict. Raw violations, 100 (1 - x)^2 + x^2, give
    x = 100/101 (the cascades'); distances, (1 - x)^2 + x^2, would give 1/2.
    """
    C = np.array([[10.0, 0.0], [1.0, 0.0]])
    stack = hqp.Stack([hqp.Level([hqp.Inequality(C, [10.0, -np.inf], [np.inf, 0.0], "far")])])
    np.testing.assert_allclose(reference_cascade(stack), [100 / 101, 0.0], atol=1e-6)
    weights = [1.0 / np.sum(C**2, axis=1)]
    np.testing.assert_allclose(
        reference_cascade(stack, inequality_weights=weights), [0.5, 0.0], atol=1e-6
    )
    solution = hqp.solve(stack, solver="daqp-hierarchical")
    np.testing.assert_allclose(solution.x, [100 / 101, 0.0], atol=1e-6)
    assert solution.extras["augmented_levels"] == (0,)


def test_daqp_hierarchical_mixed_levels_match_the_cascade():
    """Unmet levels mixing equalities with a unit inequality row (issue 14's 1-level case)."""
    stack = hqp.Stack(
        [
            hqp.Level(
                [
                    hqp.Equality([[1.0, 2.0], [2.0, -1.0]], [1.0, 0.5], "goal"),
                    hqp.Inequality([[0.6, 0.8]], [-np.inf], [0.1], "cap"),
                ]
            )
        ]
    )
    x_ref = reference_cascade(stack)
    solution = hqp.solve(stack, solver="daqp-hierarchical")
    np.testing.assert_allclose(solution.residuals, residuals_at(stack, x_ref), atol=1e-8)
    assert solution.levels[0].inequality_violation > 0.1  # the weighting matters here
    assert solution.extras["augmented_levels"] == (0,)


# -- hypothesis: random stacks of small integers (unambiguous ranks) ---------------


@st.composite
def integer_stacks(draw, pure_levels: bool = False):
    n = draw(st.integers(2, 5))
    small = st.integers(-3, 3)

    def matrix(m, k):
        rows = st.lists(st.lists(small, min_size=k, max_size=k), min_size=m, max_size=m)
        return np.array(draw(rows), float)

    levels = []
    for k in range(draw(st.integers(1, 4))):
        kinds = ["eq", "ineq"] if pure_levels else ["eq", "ineq", "both"]
        kind = draw(st.sampled_from(kinds))
        tasks = []
        if kind in ("eq", "both"):
            m = draw(st.integers(1, n + 1))
            rank = draw(st.integers(1, min(m, n)))
            A = matrix(m, rank) @ matrix(rank, n)  # redundant rows when rank < m
            if not A.any():
                A[0, 0] = 1.0
            tasks.append(hqp.Equality(A, matrix(1, m)[0], f"e{k}"))
        if kind in ("ineq", "both"):
            m = draw(st.integers(1, n + 1))
            C = matrix(m, n)
            C[~C.any(axis=1), 0] = 1.0
            C /= np.linalg.norm(C, axis=1, keepdims=True)  # DAQP measures distances
            a, b = matrix(1, m)[0] * 0.5, matrix(1, m)[0] * 0.5
            lower, upper = np.minimum(a, b), np.maximum(a, b)
            one_sided = np.array(draw(st.lists(st.sampled_from([0, 1, 2]), min_size=m, max_size=m)))
            lower[one_sided == 1] = -np.inf
            upper[one_sided == 2] = np.inf
            tasks.append(hqp.Inequality(C, lower, upper, f"i{k}"))
        levels.append(hqp.Level(tasks, f"L{k}"))
    bounded = draw(st.booleans())
    bound = 3 * np.ones(n) if bounded else None
    return hqp.Stack(levels, lb=None if bound is None else -bound, ub=bound)


def data_scale(stack: hqp.Stack) -> float:
    values = [0.0]
    for level in stack.levels:
        for array in (level.A, level.b, level.lower, level.upper):
            finite = array[np.isfinite(array)]
            values.append(float(np.abs(finite).max(initial=0.0)))
    return max(values)


# Derandomised: the same 40 stacks on every run, so CI cannot flake. Long
# random campaigns (thousands of stacks) are run by hand; see the README.
HYPOTHESIS = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)


@HYPOTHESIS
@given(stack=integer_stacks())
def test_random_stacks_match_the_reference(qp_solver, stack):
    x_ref = reference_cascade(stack)
    solution = hqp.solve(stack, solver=qp_solver)
    # QP accuracy is relative to the data: integer products reach the hundreds.
    tol = 10 * solver_tolerance(qp_solver) * (1 + data_scale(stack))
    np.testing.assert_allclose(solution.residuals, residuals_at(stack, x_ref), rtol=tol, atol=tol)


def test_proxsuite_holds_a_slowly_varying_stack_with_large_multipliers():
    """A vertex with multipliers near 1e4: the polish must not reject the right active set."""
    rng = np.random.default_rng(0)
    n = 8
    A0, b0 = rng.standard_normal((2, n)), rng.standard_normal(2)
    C1, C2 = rng.standard_normal((5, n)), rng.standard_normal((4, n))
    A3, b3 = rng.standard_normal((6, n)), 3 * rng.standard_normal(6)

    def stack(t):
        s = 0.05 * t
        return hqp.Stack(
            [
                hqp.Level([hqp.Equality(A0, b0 * np.cos(s))]),
                hqp.Level([hqp.Inequality(C1 + 0.3 * np.sin(s) * np.eye(5, n),
                                          np.full(5, -0.3 + 0.2 * np.cos(s)), np.full(5, 0.4))]),
                hqp.Level([hqp.Inequality(C2, np.full(4, 0.5 * np.sin(2 * s)), np.inf)]),
                hqp.Level([hqp.Equality(A3, b3 + np.sin(s))]),
            ],
            lb=-np.full(n, 1.5),
            ub=np.full(n, 1.5),
        )

    solver = hqp.make_solver("proxsuite")
    for t in range(120):
        solution = solver.solve(stack(t))
        if t in (0, 83, 119):
            x_ref = reference_cascade(stack(t))
            np.testing.assert_allclose(solution.residuals, residuals_at(stack(t), x_ref),
                                       rtol=1e-6, atol=1e-6)


def test_failed_fallbacks_leave_a_nominal_workspace():
    from hqp.solvers.level_qp import LevelQP
    from hqp.solvers.proxsuite_backend import ProxsuiteBackend

    backend = ProxsuiteBackend(eps_abs=1e-9, max_iter=1)  # one iteration: every attempt fails
    rng = np.random.default_rng(1)
    C = rng.standard_normal((6, 3))
    problem = LevelQP(np.eye(3), rng.standard_normal(3), C, -np.ones(6), 0.1 * np.ones(6), None)
    result = backend.solve(0, problem)
    assert result.y is None and result.candidate is not None
    settings = backend._workspaces[0].settings
    assert settings.eps_abs == 1e-9 and not settings.primal_infeasibility_solving


@pytest.mark.parametrize(
    ("name", "options"),
    [
        ("proxsuite", {"rank_tolerance": np.nan}),
        ("proxsuite", {"freeze_margin": -1.0}),
        ("proxsuite", {"eps_abs": 0.0}),
        ("proxsuite", {"max_iter": True}),
        ("proxsuite", {"max_iter": 2.5}),
        ("proxsuite", {"reuse_active_set": "yes"}),
        ("dls", {"bias": np.nan}),
        ("dls", {"error_gain": np.nan}),
        ("dls", {"error_gain": 0.0}),
        ("pinv", {"rcond": np.nan}),
        ("pinv", {"inequalities": "qp"}),
        ("dls", {"inequalities": None}),
        ("proxsuite", {"inequalities": "active_set"}),
        ("no_such_solver", {"no_such_solver": 1}),
        ("daqp-hierarchical", {"rho_sof": 1e-9}),
        ("qpsolvers:quadprog", {"definite_shift": -1.0}),
    ],
)
def test_bad_solver_options_raise_option_errors_naming_them(name, options):
    with pytest.raises(hqp.SolverOptionError, match=next(iter(options))) as caught:
        hqp.make_solver(name, **options)
    assert isinstance(caught.value, ValueError) and isinstance(caught.value, hqp.HQPError)


def test_numpy_scalar_options_are_accepted():
    solver = hqp.make_solver("proxsuite", max_iter=np.int64(50), eps_abs=np.float32(1e-8))
    x = solver.solve(hqp.Stack([hqp.Level([hqp.Equality(np.eye(2), [1.0, 2.0])])])).x
    np.testing.assert_allclose(x, [1.0, 2.0], atol=1e-7)


def test_dls_error_gain_per_level():
    """W_i = ||b_i|| / k_i + W_bar level by level; inf gain leaves the bias only."""
    rng = np.random.default_rng(8)
    A1, b1 = rng.standard_normal((2, 5)), rng.standard_normal(2)
    stack = hqp.Stack([hqp.Level([hqp.Equality(A1, b1)])])
    x = hqp.solve(stack, solver="dls", error_gain=(np.inf,)).x
    expected = np.linalg.solve(A1.T @ A1 + 1e-3 * np.eye(5), A1.T @ b1)
    np.testing.assert_allclose(x, expected, atol=1e-12)
    with pytest.raises(hqp.SolverOptionError, match="2 entries for a stack of 1 levels"):
        hqp.solve(stack, solver="dls", error_gain=(1.0, 2.0))


@pytest.mark.parametrize("bounded", [False, True])
def test_packaged_solution_is_the_dataclass_constructors(bounded):
    """make_solution sets the instance dict at once: the same fields and values as __init__."""
    import dataclasses

    from hqp.solution import Solution, bound_violation, level_result

    rng = np.random.default_rng(3)
    bounds = {"lb": np.full(4, -0.1), "ub": np.full(4, 0.1)} if bounded else {}
    stack = hqp.Stack(
        [hqp.Level([hqp.Equality(rng.standard_normal((2, 4)), rng.standard_normal(2), "e")])],
        **bounds,
    )
    x = rng.standard_normal(4)
    made = make_solution(stack, x, solve_time=1.5, solver="s", tolerance=1e-9, extras={"k": 1})
    expected = Solution(
        made.x,
        (level_result(stack.levels[0], x),),
        hqp.Status.RESIDUAL,
        1.5,
        "s",
        bound_violation(stack, x),
        {"k": 1},
    )
    assert list(vars(made)) == [f.name for f in dataclasses.fields(Solution)]
    assert made == expected and repr(made) == repr(expected)
    assert (made.bound_violation > 0) == bounded
    with pytest.raises(dataclasses.FrozenInstanceError):
        made.solver = "other"  # type: ignore[misc]
