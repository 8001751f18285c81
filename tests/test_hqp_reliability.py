"""Reliability of every backend (issue 14's solver cases, issue 11's defects, issue 13's damping).

The shared stacks come from runs that broke the solvers: two_panda at
``dt = 0.1`` (proxsuite took seconds to minutes, or failed) and a Panda with
a goal under a conflicting one (an ill-conditioned lowest level).
"""

from __future__ import annotations

import math
import pathlib
import warnings

import numpy as np
import pytest
from conftest import ALL_SOLVERS, QP_SOLVERS, solver_tolerance
from hqp_reference import reference_cascade
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_hqp_solvers import integer_stacks, residuals_at

import hqp
from hqp.solvers.level_qp import TIE_BREAK_SLOT, LevelQP, qp_budget
from hqp.solvers.proxsuite_backend import ProxsuiteBackend

# The regression stacks (copies of ../shared/data/, 34 kB), kept with the tests so
# that a fresh clone runs them.
DATA = pathlib.Path(__file__).resolve().parent / "data"


def load_stack(name: str) -> hqp.Stack:
    """A stack saved as levels ``A{k}, b{k}, C{k}, lower{k}, upper{k}``."""
    data = np.load(DATA / f"{name}.npz")
    levels = []
    for k in range(int(data["levels"])):
        tasks = []
        if data[f"A{k}"].shape[0]:
            tasks.append(hqp.Equality(data[f"A{k}"], data[f"b{k}"], f"e{k}"))
        if data[f"C{k}"].shape[0]:
            tasks.append(
                hqp.Inequality(data[f"C{k}"], data[f"lower{k}"], data[f"upper{k}"], f"i{k}")
            )
        levels.append(hqp.Level(tasks, f"L{k}"))
    return hqp.Stack(levels)


# -- the shared stacks -------------------------------------------------------------

# (stack, level residuals every backend must reach, relative): measured with
# qpsolvers:quadprog; stack_2 needs |x| = 1.2e8 to meet level 0 exactly.
SHARED = {
    "two_panda_dt0.1_stack_1": (0.0, 63.6456895, 0.0, 67.8050708),
    "two_panda_dt0.1_stack_2": (0.0, 3.17498380e5, 0.0, 9.37335853e7),
}


@pytest.mark.parametrize("name", SHARED)
def test_shared_two_panda_stacks_solve_fast_on_every_backend(qp_solver, name):
    stack = load_stack(name)
    quadprog = hqp.solve(stack, solver="qpsolvers:quadprog")
    hqp.solve(stack, solver=qp_solver)  # compiles the numba kernels on a cold cache
    solution = hqp.solve(stack, solver=qp_solver)
    # A guard against the hangs of before (2.9 s to 177 s, every solve of these
    # stacks), not a speed target: the benchmark (hqp_speed, "shared stacks")
    # prints the times. The first solve above keeps a cold cache's compile out.
    assert solution.solve_time < 0.5
    expected = np.array(SHARED[name])
    scale = np.abs(quadprog.x).max()
    np.testing.assert_allclose(quadprog.residuals, expected, rtol=1e-8, atol=1e-12 * scale)
    np.testing.assert_allclose(
        solution.residuals, quadprog.residuals, rtol=1e-6, atol=1e-12 * scale
    )


def test_stack_2_is_too_ill_conditioned_for_daqps_own_hierarchy():
    """Level 0's singular values span 7.5e7: daqp-hierarchical hands it to the cascade."""
    stack = load_stack("two_panda_dt0.1_stack_2")
    singular = np.linalg.svd(stack.levels[0].A, compute_uv=False)
    assert singular[0] / singular[-1] > 1e7
    solution = hqp.solve(stack, solver="daqp-hierarchical")
    assert solution.extras["fallback"] == "cascade"
    assert solution.extras["ill_conditioned_levels"] == (0,)
    assert solution.levels[0].residual < 1e-3  # DAQP's own call left 163


def test_proxsuite_on_stack_1_needs_no_degenerate_qp():
    """The rows at their limits (l = u) and the violated ones are eliminated, not thin slabs."""
    stack = load_stack("two_panda_dt0.1_stack_1")
    solution = hqp.solve(stack, solver="proxsuite")
    assert solution.extras["backend_qps"] == (1,)  # before: levels 1, 3 and the tie-break
    assert solution.extras["skipped_levels"] == (2, 3)  # no freedom left after level 1


def test_the_panda_conflicting_goals_have_one_answer():
    """Issue 11: daqp-hierarchical returned |x| = 3.50 (at a velocity limit), the cascades 1.78.

    The lowest level's reduced rows have a singular value 4.6e-10 of the level's
    scale: a step along it changes the level's residual by 3e-10. Below the
    relative rank tolerance (1e-9) every backend leaves that direction to the
    tie-break, so all return the same point, the smallest.
    """
    stack = load_stack("panda_conflicting_goals_stack")
    points = {name: hqp.solve(stack, solver=name).x for name in QP_SOLVERS}
    reference = points["proxsuite"]
    assert np.linalg.norm(reference) == pytest.approx(0.03423, abs=1e-4)
    for name, x in points.items():
        np.testing.assert_allclose(x, reference, atol=10 * solver_tolerance(name), err_msg=name)
    strict = hqp.solve(stack, solver="qpsolvers:quadprog", rank_tolerance=1e-12)
    np.testing.assert_allclose(
        strict.residuals[2], hqp.solve(stack).residuals[2], rtol=1e-9
    )  # the direction the tolerance drops is worth less than 1e-9 of the residual


def test_at_the_exact_rank_daqp_hierarchical_returns_the_active_set_cascades_point():
    """Issue 11's figure: with the direction kept (rank tolerance 1e-12), |x| = 1.78, not 3.50.

    The exact active-set cascades (quadprog, DAQP level QPs) step along the
    ill-conditioned direction as far as the level's optimum asks; DAQP's own
    hierarchy now returns the same point (it returned 3.50, at a velocity limit).
    """
    stack = load_stack("panda_conflicting_goals_stack")
    quadprog = hqp.solve(stack, solver="qpsolvers:quadprog", rank_tolerance=1e-12).x
    assert np.linalg.norm(quadprog) == pytest.approx(1.78158, abs=1e-4)
    for name in ("daqp-hierarchical", "qpsolvers:daqp"):
        x = hqp.solve(stack, solver=name, rank_tolerance=1e-12).x
        np.testing.assert_allclose(x, quadprog, atol=1e-6, err_msg=name)


# -- scale invariance ----------------------------------------------------------------

SCALED = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)


def scaled(stack: hqp.Stack, factors: list[float]) -> hqp.Stack:
    """Each level's rows, targets and bounds times its factor."""
    levels = []
    for level, f in zip(stack.levels, factors, strict=False):
        tasks = [
            hqp.Equality(t.A * f, t.b * f, t.name)
            if isinstance(t, hqp.Equality)
            else hqp.Inequality(t.C * f, t.lower * f, t.upper * f, t.name)
            for t in level.tasks
        ]
        levels.append(hqp.Level(tasks, level.name))
    return hqp.Stack(levels, lb=stack.lb, ub=stack.ub)


SCALE_INVARIANT = [name for name in ALL_SOLVERS if name != "dls"]  # dls: W is absolute


@pytest.mark.parametrize("name", SCALE_INVARIANT)
@SCALED
@given(data=st.data())
def test_scaling_a_level_leaves_the_solution_unchanged(name, data):
    equalities_only = not hqp.make_solver(name).supports_inequalities
    stack = data.draw(integer_stacks(pure_levels=equalities_only))
    if equalities_only:
        levels = [level for level in stack.levels if not level.inequalities]
        if not levels:
            return
        stack = hqp.Stack(levels)
    exponents = data.draw(
        st.lists(st.floats(-12, 12), min_size=len(stack.levels), max_size=len(stack.levels))
    )
    x = hqp.solve(stack, solver=name).x
    x_scaled = hqp.solve(scaled(stack, [10.0**e for e in exponents]), solver=name).x
    tol = 1e-6 if name not in ("qpsolvers:osqp", "qpsolvers:scs") else 1e-4
    np.testing.assert_allclose(x_scaled, x, rtol=tol, atol=tol * (1 + np.abs(x).max()))


@pytest.mark.parametrize("name", SCALE_INVARIANT)
def test_a_tiny_consistent_level_is_met(name):
    """Issue 14: ``Equality(1e-12 I, 1e-12 (1, 2))`` gave x = 0 as OPTIMAL on every backend."""
    tiny = hqp.Equality(1e-12 * np.eye(2), 1e-12 * np.array([1.0, 2.0]))
    stack = hqp.Stack([hqp.Level([tiny])])
    solution = hqp.solve(stack, solver=name)
    np.testing.assert_allclose(solution.x, [1.0, 2.0], rtol=1e-9)
    assert solution.status is hqp.Status.OPTIMAL


def test_a_tiny_level_keeps_its_priority():
    """A 1e-12-scaled top level is not overridden by an ordinary level below it."""
    stack = hqp.Stack(
        [
            hqp.Level([hqp.Equality(1e-12 * np.array([[1.0, 1.0]]), [1e-12])]),
            hqp.Level([hqp.Equality(np.eye(2), [3.0, 0.0])]),
        ]
    )
    for name in SCALE_INVARIANT:
        x = hqp.solve(stack, solver=name).x
        np.testing.assert_allclose(x, [2.0, -1.0], atol=1e-8, err_msg=name)
        assert hqp.solve(stack, solver=name).status is hqp.Status.RESIDUAL


@pytest.mark.parametrize("name", SCALE_INVARIANT)
def test_huge_rows_give_finite_residuals_without_warnings(name):
    """Issue 14: ``Equality([[1e200, 1e200]], [1e200])`` reported inf, with an overflow warning."""
    stack = hqp.Stack([hqp.Level([hqp.Equality([[1e200, 1e200]], [1e200])])])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        solution = hqp.solve(stack, solver=name)
    tol = solver_tolerance(name)
    np.testing.assert_allclose(solution.x, [0.5, 0.5], rtol=tol)
    assert math.isfinite(solution.levels[0].residual)
    assert solution.levels[0].residual <= tol * 1e200
    assert solution.status is hqp.Status.OPTIMAL


def test_residuals_neither_overflow_nor_underflow():
    big = hqp.Level([hqp.Equality(np.eye(2), [3e200, 4e200])])
    small = hqp.Level([hqp.Equality(np.eye(2), [3e-200, 4e-200])])
    assert hqp.solution.level_result(big, np.zeros(2)).residual == pytest.approx(5e200)
    assert hqp.solution.level_result(small, np.zeros(2)).residual == pytest.approx(5e-200)


# -- daqp-hierarchical ---------------------------------------------------------------


def test_daqp_hierarchical_takes_rows_of_any_norm():
    """Issue 14: rows of norm 1e-6 to 1e-9 raised a spurious exit flag -1 (170 of 200 stacks)."""
    rng = np.random.default_rng(7)
    for seed in range(20):
        stack = _tiny_rows(np.random.default_rng(seed), rng)
        daqp = hqp.solve(stack, solver="daqp-hierarchical")
        cascade = hqp.solve(stack, solver="qpsolvers:quadprog")
        # DAQP's soft levels meet a level to about 1e-6 of its scale.
        scale = max(np.abs(cascade.residuals).max(), 1e-12)
        np.testing.assert_allclose(daqp.residuals, cascade.residuals, atol=1e-5 * scale)


def test_daqp_hierarchical_places_an_unmet_level_as_exactly_as_its_rows_allow():
    """An unmet level is flat at its optimum: DAQP places it to about eps / rho_soft.

    With rho_soft = 1e-9 x was off by 2.4e-6 here (the scaled copy of the
    stack was exact); the default 1e-8 leaves it within 1e-6.
    """
    s = 1 / np.sqrt(2.0)
    stack = hqp.Stack(
        [
            hqp.Level([hqp.Equality([[2.0, 2.0], [1.0, 1.0]], [-2.0, 2.0])]),
            hqp.Level(
                [hqp.Inequality([[1.0, 0.0], [1.0, 0.0], [s, s]], [-np.inf, -0.5, -0.5],
                                [1.5, 1.0, np.inf])]
            ),
            hqp.Level(
                [hqp.Inequality([[-s, -s], [-1.0, 0.0], [1 / np.sqrt(10), -3 / np.sqrt(10)]],
                                [1.0, -np.inf, -np.inf], [np.inf, 1.5, 0.5])]
            ),
            hqp.Level([hqp.Equality([[4.0, 4.0]], [2.0])]),
        ],
        lb=-3 * np.ones(2),
        ub=3 * np.ones(2),
    )
    np.testing.assert_allclose(reference_cascade(stack), [-0.2, -0.2], atol=1e-9)
    x = hqp.solve(stack, solver="daqp-hierarchical").x
    np.testing.assert_allclose(x, [-0.2, -0.2], atol=1e-6)
    loose = hqp.solve(stack, solver="daqp-hierarchical", rho_soft=1e-9).x
    assert np.abs(loose - [-0.2, -0.2]).max() > 1e-6  # the trade-off the default avoids


def _tiny_rows(rng: np.random.Generator, factors: np.random.Generator) -> hqp.Stack:
    """A small mixed stack whose every row is scaled by 1e-9 to 1e-6."""
    n = 5
    levels = []
    for k in range(3):
        A = rng.standard_normal((2, n)) * 10.0 ** factors.uniform(-9, -6, (2, 1))
        C = rng.standard_normal((3, n))
        f = 10.0 ** factors.uniform(-9, -6, 3)
        tasks = [hqp.Equality(A, rng.standard_normal(2) * np.abs(A).max(axis=1), f"e{k}")]
        tasks.append(hqp.Inequality(C * f[:, None], -0.3 * f, 0.2 * f, f"i{k}"))
        levels.append(hqp.Level(tasks))
    return hqp.Stack(levels)


# -- the random stacks of issues 11 and 14 -------------------------------------------

CAMPAIGN = settings(max_examples=60, deadline=None, derandomize=True)


@pytest.mark.parametrize("name", ["qpsolvers:proxqp", "qpsolvers:osqp"])
@CAMPAIGN
@given(stack=integer_stacks(pure_levels=True))
def test_proxqp_and_osqp_solve_stacks_of_pure_levels(name, stack):
    """They raised 'not found' on such stacks; a failed level QP now goes to the fallbacks."""
    x_ref = reference_cascade(stack)
    solution = hqp.solve(stack, solver=name)
    scale = 1 + max(np.abs(level.b).max(initial=0) for level in stack.levels)
    tol = 10 * solver_tolerance(name) * scale
    np.testing.assert_allclose(solution.residuals, residuals_at(stack, x_ref), atol=tol)


# -- budgets and fallbacks -------------------------------------------------------------


def thin_slab_qp() -> LevelQP:
    """The kind of QP that stalled proxsuite: 10 slabs of width ~1e-8 pinning 8 variables."""
    rng = np.random.default_rng(3)
    C = rng.standard_normal((10, 8))
    C /= np.linalg.norm(C, axis=1, keepdims=True)
    width = 10.0 ** rng.uniform(-9, -7.5, 10)
    W = rng.standard_normal((6, 8))
    return LevelQP(W.T @ W, rng.standard_normal(8), C, -width / 2, width / 2, None)


def test_proxsuite_stays_within_the_budget_of_a_degenerate_qp():
    problem = thin_slab_qp()
    backend = ProxsuiteBackend()
    result = backend.solve(0, problem)
    budget = qp_budget(8, 10)
    attempts = 4  # the warm attempt and three fresh ones at most
    assert result.iterations <= attempts * (budget.iterations // 10) * 50


def test_the_cascade_falls_back_when_a_backend_fails():
    stack = hqp.Stack(
        [
            hqp.Level([hqp.Inequality(np.eye(3)[:2], [0.5, -np.inf], [np.inf, -0.5], "box")]),
            hqp.Level([hqp.Equality(np.ones((1, 3)), [3.0], "sum")]),
        ]
    )
    strict = hqp.make_solver("proxsuite", max_iter=1, reuse_active_set=False, fallback=False)
    with pytest.raises(hqp.SolverError):
        strict.solve(stack)
    solution = hqp.make_solver("proxsuite", max_iter=1, reuse_active_set=False).solve(stack)
    assert solution.extras["fallback_qps"]
    np.testing.assert_allclose(solution.x, reference_cascade(stack), atol=1e-8)


# -- a vertex too ill-conditioned for the polish -----------------------------------


def collision_tie_break_stack() -> hqp.Stack:
    """Step 157 of test_collision_avoidance's kinematic loop (a Panda pressed against d_s).

    In the tie-break, three joint-limit rows and the damper row are active at
    their frozen margins (a few 1e-9); in the reduced coordinates the damper
    row has norm 7e-4 against rows of norm 1, and the active rows' condition
    number is 4.5e7. Proxsuite stops at its iteration limit; DAQP solves the
    QP, but the active-set polish of its answer fails the KKT test. Before the
    cascade took the fallback's own answer, proxsuite, qpsolvers:osqp and
    qpsolvers:proxqp raised SolverError here.
    """
    joints = hqp.Inequality(
        np.eye(7),
        [-2.175, -2.175, -2.175, -2.175, -2.61, -2.61, -2.61],
        [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61],
        "joint_limits",
    )
    damper = np.array(
        [
            [
                0.1559886196780137, -0.0007817884798965887, 0.11844498490056866,
                -0.247558042035655, 0.03504890052209772, -0.1988736895499566,
                -9.388302991588228e-18,
            ],
        ]
    )
    collisions = hqp.Inequality(
        np.concatenate([np.zeros((4, 7)), damper]),
        [-np.inf] * 4 + [-0.007872983410173945],
        [np.inf] * 5,
        "collision_avoidance",
    )
    goal = hqp.Equality(
        np.array(
            [
                [
                    -0.18552661665228706, 0.19309752838188907, -0.11828901295266081,
                    -0.030879550671899843, -0.023376781466698957, 0.10768990565019412,
                    0.02883846793879651,
                ],
                [
                    0.009109382519560592, 0.6048480428670827, 0.07558823598108509,
                    -0.8750524297978092, 0.06487612946881054, -0.3153986388924068,
                    0.0763545901343959,
                ],
                [
                    0.5932740604042256, 0.040100086369182594, 0.4368454684144088,
                    0.24864015396324968, 0.16619994221891068, 0.0018611999594526708,
                    -0.11879837212996483,
                ],
            ]
        ),
        np.array([0.1556485881084216, -0.04851393619849174, 0.006382426097322683]),
        "goal",
    )
    return hqp.Stack([hqp.Level([joints]), hqp.Level([collisions]), hqp.Level([goal])])


def test_a_fallbacks_own_answer_is_taken_where_the_polish_fails(qp_solver):
    stack = collision_tie_break_stack()
    quadprog = hqp.solve(stack, solver="qpsolvers:quadprog")
    solution = hqp.solve(stack, solver=qp_solver)
    tol = 10 * solver_tolerance(qp_solver)
    np.testing.assert_allclose(solution.residuals, quadprog.residuals, atol=tol)
    if qp_solver == "proxsuite":
        assert TIE_BREAK_SLOT in solution.extras["fallback_qps"]
        np.testing.assert_allclose(solution.x, quadprog.x, atol=1e-8)


# -- damping (issue 13) ---------------------------------------------------------------


@pytest.mark.parametrize("name", ALL_SOLVERS)
def test_every_backend_takes_a_damping(name):
    solver = hqp.make_solver(name, damping=1e-3)
    x = solver.solve(hqp.Stack([hqp.Level([hqp.Equality(np.eye(2), [1.0, 2.0])])])).x
    assert np.linalg.norm(x) < np.linalg.norm([1.0, 2.0])
    with pytest.raises(hqp.SolverOptionError, match="damping"):
        hqp.make_solver(name, damping=-1.0)
    with pytest.raises(hqp.SolverOptionError, match="damping"):
        hqp.make_solver(name, damping=(0.0, 1.0)).solve(
            hqp.Stack([hqp.Level([hqp.Equality(np.eye(2), [1.0, 2.0])])])
        )


@pytest.mark.parametrize("name", [n for n in ALL_SOLVERS if n != "dls"])
def test_damping_is_the_damped_least_squares_of_each_level(name):
    """Level k minimises ||A_k x - b_k||^2 + eps s_k^2 ||P_k x||^2 in the freedom left."""
    rng = np.random.default_rng(5)
    n = 6
    A1, b1 = rng.standard_normal((2, n)), rng.standard_normal(2)
    A2, b2 = 3.0 * rng.standard_normal((3, n)), rng.standard_normal(3)
    stack = hqp.Stack([hqp.Level([hqp.Equality(A1, b1)]), hqp.Level([hqp.Equality(A2, b2)])])
    eps = (0.1, 0.2)
    # Independent: the damped normal equations in the null space of A1 (numpy only).
    s1, s2 = np.abs(A1).max(), np.abs(A2).max()
    x1 = np.linalg.solve(A1.T @ A1 + eps[0] * s1**2 * np.eye(n), A1.T @ b1)
    N = np.linalg.svd(A1)[2][2:].T
    M = A2 @ N
    z = np.linalg.solve(M.T @ M + eps[1] * s2**2 * np.eye(n - 2), M.T @ (b2 - A2 @ x1))
    expected = x1 + N @ z
    x = hqp.solve(stack, solver=name, damping=eps).x
    np.testing.assert_allclose(x, expected, atol=1e-8 if name != "daqp-hierarchical" else 1e-6)
    np.testing.assert_allclose(A1 @ x, A1 @ x1, atol=1e-10)  # the lower level kept away


def test_damping_bounds_the_panda_step_and_keeps_the_higher_levels():
    """The Panda case solved with the exact rank (1e-12): the backends disagree on the

    ill-conditioned direction (|x| from 0.03 to 1.78); damping the lowest level
    makes the step small and the same on all, levels 0 and 1 unchanged.
    """
    stack = load_stack("panda_conflicting_goals_stack")
    exact = {name: hqp.solve(stack, solver=name, rank_tolerance=1e-12) for name in QP_SOLVERS}
    spread = [np.linalg.norm(s.x) for s in exact.values()]
    assert max(spread) > 1.0  # the undamped step explodes on some backend
    damped = {
        name: hqp.solve(stack, solver=name, rank_tolerance=1e-12, damping=(0.0, 0.0, 1e-6))
        for name in QP_SOLVERS
    }
    reference = damped["proxsuite"].x
    assert np.linalg.norm(reference) < 0.05
    for name, solution in damped.items():
        np.testing.assert_allclose(solution.x, reference, atol=10 * solver_tolerance(name))
        higher = np.abs(solution.residuals[:2] - exact[name].residuals[:2]).max()
        assert higher <= 1e-9, name
    # pinv (Algorithm 1) on the equality levels: the same damped point.
    equalities = hqp.Stack(stack.levels[1:])
    x_pinv = hqp.solve(equalities, solver="pinv", damping=(0.0, 1e-6)).x
    np.testing.assert_allclose(x_pinv, reference, atol=1e-6)


@pytest.fixture(scope="module")
def panda():
    import robot_models

    return robot_models.panda_arm()


@pytest.mark.parametrize("name", QP_SOLVERS)
def test_solve_ik_passes_the_damping_to_every_backend(name, panda):
    """``hqp.solve_ik(..., damping=...)`` is ``make_solver(name, damping=...)`` on its stack."""
    import pinocchio as pin
    import robot_models as rm

    dt = 0.01
    configuration = hqp.Configuration(panda, rm.PANDA_READY)
    goal = hqp.FrameTask(
        panda, "panda_hand_tcp", target=pin.SE3(np.eye(3), np.array([0.5, 0.1, 0.4]))
    )
    levels = [
        [hqp.ConfigurationLimits(panda, dt), hqp.VelocityLimits(panda)],
        [goal],
        [hqp.PostureTask(panda, rm.PANDA_READY)],
    ]
    stack = hqp.build_stack(configuration, levels)
    exact = hqp.solve_ik(configuration, levels, dt, solver=name).velocity
    tol = 10 * solver_tolerance(name)
    for damping in (1e-2, (0.0, 0.1, 0.0)):
        damped = hqp.solve_ik(configuration, levels, dt, solver=name, damping=damping)
        expected = hqp.make_solver(name, damping=damping).solve(stack).x
        np.testing.assert_allclose(damped.velocity, expected, atol=tol)
        assert np.linalg.norm(damped.velocity) < np.linalg.norm(exact) - 0.1
