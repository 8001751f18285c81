"""The cascade's compiled kernels against their pure-Python references, bit for bit.

The references (``compiled=False``) are the definitions; the kernels must give
the same floating-point answers, not merely close ones, so that switching them
on changes no trajectory.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import scipy.optimize
from hqp_reference import reference_cascade
from hypothesis import given
from test_hqp_solvers import HYPOTHESIS, data_scale, integer_stacks, mixed_stack, residuals_at

import hqp
from benchmarks.paper_shaped_stacks import paper_shaped_stacks
from hqp.solvers import proxsuite_backend
from hqp.solvers._kernels import active_set_kkt, svd_step
from hqp.solvers._warm_kernel import degenerate_vertex_kkt
from hqp.solvers.active_set import (
    ActiveSet,
    _proximal_weight,
    equality_qp,
    equality_qp_reference,
    solve_on_active_set,
)
from hqp.solvers.cascade_state import equality_step, full_rank_step, svd_equality_step
from hqp.solvers.level_qp import LevelQP, qp_budget


@pytest.fixture(autouse=True)
def untimed_retries(monkeypatch):
    """No wall-time cut-off of proxsuite's retries in these comparisons.

    A QP that fails is retried on fresh workspaces until one solves or its budget's
    time is spent (:class:`~hqp.solvers.proxsuite_backend.ProxsuiteBackend`): on a
    loaded machine the compiled and the Python cascades, solved one after the other, can
    then stop at different retries and remember different active sets (seen once at
    load 12). The iteration limits stay.
    """
    monkeypatch.setattr(
        proxsuite_backend, "qp_budget", lambda ny, nc: qp_budget(ny, nc)._replace(seconds=np.inf)
    )


def random_active_set_problem(rng: np.random.Generator, optimal: bool):
    """A random level QP (PSD Hessian, maybe singular; fixed rows, infinite bounds), a guess.

    With ``optimal``, the QP is built around a point and multipliers that make
    the guess its active set (rows at their bounds, multipliers of the right
    signs, the other rows inactive): the guess should pass the KKT test.
    """
    ny, nc = int(rng.integers(1, 15)), int(rng.integers(0, 20))
    B = rng.standard_normal((ny, int(rng.integers(0, ny + 1))))
    H = B @ B.T
    C = rng.standard_normal((nc, ny))
    lower, upper = -rng.uniform(0, 1, nc), rng.uniform(0, 1, nc)
    lower[rng.random(nc) < 0.2] = -np.inf
    fixed = rng.random(nc) < 0.1
    guess = rng.permutation(nc)[: int(rng.integers(0, min(nc, ny) + 1))]
    half = guess.size // 2
    up, low = np.sort(guess[:half]), np.sort(guess[half:])
    g = rng.standard_normal(ny)
    if optimal:
        fixed[:] = False
        y = rng.standard_normal(ny)
        Cy = C @ y
        lower, upper = Cy - rng.uniform(0.1, 1, nc), Cy + rng.uniform(0.1, 1, nc)
        upper[up], lower[low] = Cy[up], Cy[low]
        mu = np.concatenate([rng.uniform(0.1, 1, up.size), -rng.uniform(0.1, 1, low.size)])
        g = -(H @ y + C[np.concatenate([up, low])].T @ mu)
    lower[fixed] = upper[fixed] = 0.3
    problem = LevelQP(H, g, C, lower, upper, None)
    center = rng.standard_normal(ny)
    return problem, up[~fixed[up]], low[~fixed[low]], np.flatnonzero(fixed), center


@pytest.mark.parametrize("seed", range(3))
def test_kkt_kernel_is_the_reference_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    passed = failed = 0
    for trial in range(200):
        problem, up, low, equal, center = random_active_set_problem(rng, trial % 2 == 0)
        y, ok, mu = equality_qp(problem, up, low, equal, center, 1e-8)
        y_ref, ok_ref, mu_ref = equality_qp_reference(problem, up, low, equal, center, 1e-8)
        assert ok == ok_ref
        assert (y is None) == (y_ref is None)
        if y is not None:
            assert np.array_equal(y, y_ref) and np.array_equal(mu, mu_ref)
        passed += ok
        failed += not ok
        # the whole active-set solve (fixed rows, degenerate vertices) both ways
        guess = ActiveSet(np.concatenate([up, equal[:1]]), low, problem.C.shape[0])
        compiled = solve_on_active_set(problem, guess, center, 1e-8, compiled=True)
        reference = solve_on_active_set(problem, guess, center, 1e-8, compiled=False)
        assert (compiled is None) == (reference is None)
        if compiled is not None:
            assert np.array_equal(compiled, reference)
    assert passed > 10 and failed > 10  # both outcomes of the test were exercised


def degenerate_vertex_problem(rng: np.random.Generator):
    """A level QP whose optimum is a degenerate vertex: more rows active there than variables.

    The rows listed active pass through the optimum ``y`` (some with ``l = u``),
    the multipliers (some zero) have the right signs, so the listed set is an
    optimal active set; whether the first KKT solve passes, or the nnls step
    must pick the rows, depends on the draw.
    """
    ny = int(rng.integers(2, 8))
    active, inactive = ny + int(rng.integers(1, 5)), int(rng.integers(0, 4))
    B = rng.standard_normal((ny, int(rng.integers(0, ny + 1))))
    H = B @ B.T
    y = rng.standard_normal(ny)
    C = rng.standard_normal((active + inactive, ny))
    Cy = C @ y
    lower, upper = Cy - rng.uniform(0.1, 1, Cy.size), Cy + rng.uniform(0.1, 1, Cy.size)
    up = np.sort(rng.permutation(active)[: active // 2])
    low = np.setdiff1d(np.arange(active), up)
    upper[up], lower[low] = Cy[up], Cy[low]
    fixed = np.flatnonzero(rng.random(active) < 0.15)
    lower[fixed] = upper[fixed] = Cy[fixed]
    mu = np.zeros(Cy.size)
    mu[up], mu[low] = rng.uniform(0, 1, up.size), -rng.uniform(0, 1, low.size)
    mu[rng.random(Cy.size) < 0.3] = 0.0
    problem = LevelQP(H, -(H @ y + C.T @ mu), C, lower, upper, None)
    return problem, ActiveSet(up, low, Cy.size), rng.standard_normal(ny)


def test_the_degenerate_vertex_kernel_is_the_reference_bit_for_bit():
    """The nnls step in a kernel (the warm kernel's) against the pure-Python reference."""
    rng = np.random.default_rng(0)
    steps = {True: 0, False: 0}  # the nnls step's outcomes
    for _ in range(200):
        problem, active, center = degenerate_vertex_problem(rng)
        H, g, C, lower, upper, _ = problem
        delta = _proximal_weight(H)
        status, y, held = active_set_kkt(
            H, g, C, lower, upper, active.upper, active.lower, center, 1e-8, delta
        )
        if status == 0 and held > g.size:  # where the reference takes the nnls step
            status, y = degenerate_vertex_kkt(
                H, g, C, lower, upper, active.upper, active.lower, y, center, 1e-8, delta
            )
            steps[status == 1] += 1
        reference = solve_on_active_set(problem, active, center, 1e-8, compiled=False)
        assert (status == 1) == (reference is not None)
        if reference is not None:
            assert np.array_equal(y, reference)
    assert steps[True] > 50 and steps[False] > 3  # both outcomes of the step were exercised


def test_kkt_kernel_reports_a_singular_system_as_the_reference():
    # Two copies of one row held at different bounds, no curvature: no solution.
    C = np.array([[1.0, 0.0], [1.0, 0.0]])
    problem = LevelQP(np.zeros((2, 2)), np.ones(2), C, np.array([0.0, 1.0]),
                      np.array([0.0, 1.0]), None)
    args = (problem, np.zeros(0, np.int64), np.zeros(0, np.int64), np.array([0, 1]),
            np.zeros(2), 1e-8)
    kernel, reference = equality_qp(*args), equality_qp_reference(*args)
    assert kernel[1] == reference[1] is False


def random_rows(rng: np.random.Generator):
    """Random rows of random rank (some layouts other than C order), and a residual."""
    m, nz = int(rng.integers(1, 10)), int(rng.integers(1, 28))
    rank = int(rng.integers(1, min(m, nz) + 1))
    M = rng.standard_normal((m, rank)) @ rng.standard_normal((rank, nz))
    if rng.random() < 0.3:  # a column-ordered or strided input
        M = np.asfortranarray(M) if rng.random() < 0.5 else np.repeat(M, 2, axis=1)[:, ::2]
    return M, rng.standard_normal(m)


def assert_same_step(compiled, reference):
    for a, b in zip(compiled, reference, strict=True):
        assert a.shape == b.shape and np.array_equal(a, b)
        if min(a.shape) > 1:  # the orientation that later products see
            assert a.strides == b.strides


@pytest.mark.parametrize("seed", range(2))
def test_svd_step_kernel_is_the_reference_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    ranks = set()
    for _ in range(300):
        M, residual = random_rows(rng)
        compiled = svd_step(M, residual, 1e-9)
        assert_same_step(compiled, svd_equality_step(M, residual, 1e-9, 0.0, None))
        ranks.add(compiled[0].shape[0])
    assert {1, 2, 5} <= ranks  # single-row and rank-deficient cases included


@pytest.mark.parametrize("seed", range(2))
def test_equality_step_kernels_are_the_reference_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    paths = set()
    for _ in range(300):
        M, residual = random_rows(rng)
        compiled = equality_step(M, residual, 1e-9, 0.0, None, compiled=True)
        assert_same_step(compiled, equality_step(M, residual, 1e-9, 0.0, None, compiled=False))
        paths.add(full_rank_step(M, residual, 1e-9, compiled=False) is not None)
    assert paths == {True, False}  # both the QR and the SVD path


def test_the_qr_step_is_the_svd_step_where_it_certifies_full_rank():
    rng = np.random.default_rng(5)
    certified = 0
    for _ in range(300):
        M, residual = random_rows(rng)
        qr = full_rank_step(M, residual, 1e-9, compiled=False)
        svd = svd_equality_step(M, residual, 1e-9, 0.0, None)
        rank = np.linalg.matrix_rank(M)
        if qr is None:
            continue
        certified += 1
        assert rank == M.shape[0] == svd.V.shape[0]  # the SVD keeps every row too
        scale = 1.0 + np.abs(svd.step).max()
        np.testing.assert_allclose(qr.step, svd.step, rtol=0, atol=1e-10 * scale)
        # the same null space (projectors), the same Hessian and linear cost
        P_qr, P_svd = qr.null_basis @ qr.null_basis.T, svd.null_basis @ svd.null_basis.T
        np.testing.assert_allclose(P_qr, P_svd, rtol=0, atol=1e-10)
        np.testing.assert_allclose((qr.V.T * qr.gain) @ qr.V, (svd.V.T * svd.gain) @ svd.V,
                                   rtol=0, atol=1e-10 * (1 + np.abs(M).max() ** 2))
        np.testing.assert_allclose(qr.V.T @ qr.target, svd.V.T @ svd.target, rtol=0,
                                   atol=1e-10 * (1 + np.abs(M).max() * np.abs(residual).max()))
    assert certified > 50


def test_the_qr_step_leaves_dependent_rows_to_the_svd():
    rng = np.random.default_rng(6)
    M = rng.standard_normal((3, 8))
    dependent = np.vstack([M, M[0] + 2 * M[1]])
    nearly = np.vstack([M, M[0] + 1e-12 * rng.standard_normal(8)])
    ill = np.vstack([M, M[0] + 1e-7 * rng.standard_normal(8)])  # condition ~1e7
    assert 1e6 < np.linalg.cond(ill) < 1e9  # full rank at the rank tolerance
    for rows in (dependent, nearly, ill, rng.standard_normal((9, 8))):
        for compiled in (True, False):
            assert full_rank_step(rows, np.ones(rows.shape[0]), 1e-9, compiled) is None
    assert full_rank_step(M, np.ones(3), 1e-9, compiled=True) is not None


def solve_both(stack: hqp.Stack) -> tuple[hqp.Solution, hqp.Solution]:
    return (hqp.make_solver("proxsuite").solve(stack),
            hqp.make_solver("proxsuite", compiled=False).solve(stack))


@HYPOTHESIS
@given(stack=integer_stacks())
def test_compiled_cascade_is_the_python_cascade_on_random_stacks(stack):
    compiled, python = solve_both(stack)
    assert np.array_equal(compiled.x, python.x)
    # Not the backend's extras: its retries stop at a wall-time budget, which
    # a loaded machine reaches in one run and not in the other.
    assert compiled.extras["reused_active_sets"] == python.extras["reused_active_sets"]
    # and both are the independent reference's optimum
    tol = 1e-6 * (1 + data_scale(stack))
    np.testing.assert_allclose(compiled.residuals, residuals_at(stack, reference_cascade(stack)),
                               rtol=tol, atol=tol)


@pytest.mark.parametrize("seed", range(4))
def test_compiled_cascade_is_the_python_cascade_on_mixed_stacks(seed):
    compiled, python = solve_both(mixed_stack(seed))
    assert np.array_equal(compiled.x, python.x)


def test_compiled_cascade_is_the_python_cascade_along_a_warm_started_sequence():
    compiled = hqp.make_solver("proxsuite")
    python = hqp.make_solver("proxsuite", compiled=False)
    reused = 0
    for stack in paper_shaped_stacks(27, 150, seed=1):
        a, b = compiled.solve(stack), python.solve(stack)
        assert np.array_equal(a.x, b.x)
        assert a.extras["reused_active_sets"] == b.extras["reused_active_sets"]
        reused += len(a.extras["reused_active_sets"])
    assert reused > 150  # the kernel's path (active-set reuse) is the common one


def drifting_mixed_stacks(seed: int, count: int):
    """Slowly varying stacks with hard bounds, ``l = u`` rows, an empty level, conflicts."""
    rng = np.random.default_rng(seed)
    n = 7
    parts = [rng.standard_normal(shape) for shape in ((2, n), (4, n), (3, n), (3, n), (2, n))]
    drift = [rng.standard_normal(p.shape) for p in parts]
    targets = 3 * rng.standard_normal(3)
    for step in range(count):
        s = 0.01 * step
        E, J, Dr, G, F = (p + s * d for p, d in zip(parts, drift, strict=True))
        J = J / np.linalg.norm(J, axis=1, keepdims=True)
        fixed = np.array([0.1 * np.sin(3 * s), 0.0])
        yield hqp.Stack(
            [
                hqp.Level([hqp.Equality(E, np.sin(s) * np.ones(2), "contact")]),
                hqp.Level([hqp.Inequality(J, np.full(4, -0.4), np.full(4, 0.3 + s), "limits"),
                           hqp.Inequality(F, fixed, fixed, "fixed rows")]),
                hqp.Level([]),
                hqp.Level([hqp.Inequality(Dr, np.full(3, -np.inf), [-0.8, 0.1, 2.0], "d")]),
                hqp.Level([hqp.Equality(G, targets, "goal")]),
            ],
            lb=np.full(n, -1.5),
            ub=np.full(n, 1.5),
        )


def count_kernel_answers(monkeypatch) -> list:
    """The status of every one-call kernel solve from now on (truthy: it answered)."""
    from hqp.solvers import _warm_kernel

    answered = []
    kernel = _warm_kernel.warm_solve

    def counted(*args):
        out = kernel(*args)
        answered.append(int(out.size > 0))  # an empty answer: it gave up
        return out

    monkeypatch.setattr(_warm_kernel, "warm_solve", counted)
    return answered


@pytest.mark.parametrize("seed", range(3))
def test_the_one_call_warm_path_is_the_python_cascade_bit_for_bit(seed, monkeypatch):
    answered = count_kernel_answers(monkeypatch)
    compiled = hqp.make_solver("proxsuite")
    python = hqp.make_solver("proxsuite", compiled=False)
    stacks = list(drifting_mixed_stacks(seed, 60))
    for k, stack in enumerate(stacks):
        a, b = compiled.solve(stack), python.solve(stack)
        assert np.array_equal(a.x, b.x)
        assert a.levels == b.levels and a.status == b.status
        assert a.extras["reused_active_sets"] == b.extras["reused_active_sets"]
        assert a.extras["skipped_levels"] == b.extras["skipped_levels"]
        if k % 20 == 0:  # and both are the independent reference's optimum
            tol = 1e-6 * (1 + data_scale(stack))
            np.testing.assert_allclose(a.residuals, residuals_at(stack, reference_cascade(stack)),
                                       rtol=tol, atol=tol)
    assert sum(answered) >= 5  # the one-call path answered (and kept its state right)
    assert len(answered) > sum(answered)  # and gave some up to the Python path


def test_the_one_call_path_takes_the_nnls_step_at_degenerate_vertices_bit_for_bit(monkeypatch):
    """n = 14 paper stacks: about half the solves meet a degenerate vertex, in the kernel."""
    from hqp.solvers import _warm_kernel

    in_kernel = [False]
    calls = []  # per nnls call: whether the kernel made it
    kernel, nnls = _warm_kernel.warm_solve, scipy.optimize.nnls

    def warm_solve(*args):
        in_kernel[0] = True
        try:
            return kernel(*args)
        finally:
            in_kernel[0] = False

    def counted_nnls(*args, **kwargs):
        calls.append(in_kernel[0])
        return nnls(*args, **kwargs)

    monkeypatch.setattr(_warm_kernel, "warm_solve", warm_solve)
    monkeypatch.setattr(scipy.optimize, "nnls", counted_nnls)
    compiled = hqp.make_solver("proxsuite")
    python = hqp.make_solver("proxsuite", compiled=False)
    answered_with_nnls = 0
    for stack in paper_shaped_stacks(14, 60, seed=14):
        calls.clear()
        a = compiled.solve(stack)
        kernel_calls = sum(calls)
        b = python.solve(stack)
        # the kernel answered (the Python path did not redo it) after its own nnls step
        answered_with_nnls += kernel_calls > 0 and len(calls) == 2 * kernel_calls
        assert np.array_equal(a.x, b.x)
        assert a.levels == b.levels and a.status == b.status
        assert a.extras["reused_active_sets"] == b.extras["reused_active_sets"]
        assert a.extras["backend_qps"] == b.extras["backend_qps"]
    assert answered_with_nnls > 15


def structure_changing_stacks():
    """Stacks whose structure changes from one to the next: sizes, bounds, empty levels."""
    paper = list(paper_shaped_stacks(27, 6, seed=3))
    small = list(paper_shaped_stacks(14, 4, seed=4))
    mixed = list(drifting_mixed_stacks(1, 6))
    unbounded = [hqp.Stack(stack.levels) for stack in mixed[:2]]
    lb = np.r_[-np.inf, np.full(6, -1.0)]
    one_sided = [hqp.Stack(stack.levels, lb=lb) for stack in mixed[2:4]]
    # paper, its 14-variable twin, bounded, unbounded, one-sided bounds, back and forth
    order = [
        (paper, 0), (paper, 1), (small, 0), (paper, 2), (mixed, 0), (mixed, 1),
        (unbounded, 0), (mixed, 2), (one_sided, 0), (one_sided, 1), (unbounded, 1),
        (small, 1), (small, 2), (paper, 3), (mixed, 3), (paper, 4), (mixed, 4),
        (small, 3), (mixed, 5), (paper, 5),
    ]  # fmt: skip
    return [stacks[k] for stacks, k in order]


def kernel_structure(stack):
    """What the argument buffers are kept for: level shapes, bound rows, ``n``."""
    from hqp.solvers.warm_path import kernel_arguments

    rows, _, shapes, bound_rows = kernel_arguments(stack)
    return rows.shape, shapes.tolist(), bound_rows


def test_the_argument_buffers_hold_the_fresh_assembly_as_the_structure_changes():
    from hqp.solvers.warm_path import KernelArgumentBuffers, kernel_arguments

    buffers = KernelArgumentBuffers()
    stacks = structure_changing_stacks()
    no_rows = hqp.Stack([hqp.Level([])], lb=np.full(3, -np.inf))
    fortran = hqp.Stack([hqp.Level([hqp.Equality(np.asfortranarray(np.ones((2, 3))), [1, 2])])])
    for stack in [*stacks, no_rows, stacks[0], fortran, stacks[0], stacks[0], stacks[4]]:
        cached, fresh = buffers.of(stack), kernel_arguments(stack)
        assert (cached is None) == (fresh is None)
        if fresh is None:
            continue
        for a, b in zip(cached, fresh, strict=True):
            assert np.array_equal(a, b) and np.asarray(a).dtype == np.asarray(b).dtype
    assert kernel_arguments(no_rows) is None and kernel_arguments(fortran) is None


def test_the_same_stack_object_updated_in_place_is_read_anew():
    """A StackBuilder hands the same stack at every step: its new rows must reach the kernel."""
    from hqp.solvers.warm_path import KernelArgumentBuffers, kernel_arguments

    rng = np.random.default_rng(0)
    stack = hqp.Stack(
        [
            hqp.Level([hqp.Equality(rng.standard_normal((3, 5)), rng.standard_normal(3))]),
            hqp.Level([hqp.Inequality(rng.standard_normal((2, 5)), -np.ones(2), np.ones(2))]),
        ],
        lb=-np.ones(5),
    )
    A, upper = stack.levels[0].A, stack.levels[1].upper
    for array in (A, upper):
        array.setflags(write=True)  # as a StackBuilder's buffers are
    buffers = KernelArgumentBuffers()
    for step in range(3):
        A += 0.1 * step
        upper *= 1.5
        cached, fresh = buffers.of(stack), kernel_arguments(stack)
        for a, c in zip(cached, fresh, strict=True):
            assert np.array_equal(a, c)
        assert np.array_equal(cached[0][:3], A)


def test_a_structure_change_between_solves_is_the_python_cascade_bit_for_bit(monkeypatch):
    answered = count_kernel_answers(monkeypatch)
    compiled = hqp.make_solver("proxsuite")
    python = hqp.make_solver("proxsuite", compiled=False)
    after_a_change, previous = 0, None
    for stack in structure_changing_stacks() * 3:
        answered.clear()
        a, b = compiled.solve(stack), python.solve(stack)
        structure = kernel_structure(stack)
        after_a_change += answered == [1] and structure != previous
        previous = structure
        assert np.array_equal(a.x, b.x)
        assert a.levels == b.levels and a.status == b.status
        assert a.extras["reused_active_sets"] == b.extras["reused_active_sets"]
        assert a.extras["skipped_levels"] == b.extras["skipped_levels"]
        # and a solver that never saw another structure agrees on the optimum
        alone = hqp.make_solver("proxsuite").solve(stack)
        tol = 1e-6 * (1 + data_scale(stack))
        np.testing.assert_allclose(a.residuals, alone.residuals, rtol=tol, atol=tol)
    assert after_a_change > 0  # the one-call path answered on rebuilt buffers


def test_a_stack_builders_rows_reach_the_kernel_as_views_of_its_buffer(three_pa10):
    """The builder lays its buffer out in the kernel's order: no copy, the same arguments."""
    import coop
    from hqp.solvers.warm_path import KernelArgumentBuffers, kernel_arguments

    planning = coop.PlanningStack(three_pa10, coop.PlannerSettings().resolved(three_pa10))
    configuration = three_pa10.system.configuration(three_pa10.q0)
    levels = [list(planning.contacts), planning.joint_limits, planning.collisions, planning.goal]
    builder = hqp.StackBuilder(configuration, levels)
    buffers = KernelArgumentBuffers()
    rng = np.random.default_rng(3)
    model = three_pa10.system.model
    for _ in range(3):
        q = pin.integrate(model, three_pa10.q0, 0.05 * rng.standard_normal(model.nv))
        configuration.update(q)
        stack = builder.update(configuration)
        cached, fresh = buffers.of(stack), kernel_arguments(stack)
        for a, b in zip(cached, fresh, strict=True):
            assert np.array_equal(a, b) and np.asarray(a).dtype == np.asarray(b).dtype
        rows, vectors = cached[0], cached[1]
        assert rows.flags.writeable and vectors.flags.writeable  # the kernel's specialisation
        for level in stack.levels:  # views of the stack's own memory, not copies
            for array in (level.A, level.C):
                assert not array.size or np.shares_memory(array, rows)
            for array in (level.b, level.lower, level.upper):
                assert not array.size or np.shares_memory(array, vectors)


def test_rows_end_to_end_in_another_order_are_copied_in_the_kernels_order():
    """One buffer holding a stack's arrays out of the kernel's order: concatenated as before."""
    from hqp.solvers.warm_path import KernelArgumentBuffers, kernel_arguments

    rng = np.random.default_rng(4)
    buffer = rng.standard_normal(64)
    buffer[40:42] = -np.abs(buffer[40:42]) - 1.0  # lower
    buffer[42:44] = np.abs(buffer[42:44]) + 1.0  # upper
    first = hqp.Equality(buffer[12:24].reshape(3, 4), buffer[44:47], "first")
    second = hqp.Inequality(buffer[:8].reshape(2, 4), buffer[40:42], buffer[42:44], "second")
    in_order = hqp.Stack([hqp.Level([first]), hqp.Level([second])])
    swapped = hqp.Stack([hqp.Level([second]), hqp.Level([first])])
    for stack in (in_order, swapped):
        cached, fresh = KernelArgumentBuffers().of(stack), kernel_arguments(stack)
        for a, b in zip(cached, fresh, strict=True):
            assert np.array_equal(a, b)
        assert not np.shares_memory(cached[0], buffer)  # never end to end: copied


def test_the_planner_stack_solves_as_the_python_cascade_bit_for_bit(three_pa10, monkeypatch):
    """A StackBuilder's stack along a drifting state: the one-call path on views of it."""
    import coop

    answered = count_kernel_answers(monkeypatch)
    planning = coop.PlanningStack(three_pa10, coop.PlannerSettings().resolved(three_pa10))
    configuration = three_pa10.system.configuration(three_pa10.q0)
    levels = [list(planning.contacts), planning.joint_limits, planning.collisions, planning.goal]
    builder = hqp.StackBuilder(configuration, levels)
    compiled, python = hqp.make_solver("proxsuite"), hqp.make_solver("proxsuite", compiled=False)
    model, q = three_pa10.system.model, three_pa10.q0
    rng = np.random.default_rng(5)
    for _ in range(8):
        q = pin.integrate(model, q, 0.002 * rng.standard_normal(model.nv))
        configuration.update(q)
        stack = builder.update(configuration)
        before = [level.A.copy() for level in stack.levels]
        a, b = compiled.solve(stack), python.solve(stack)
        assert np.array_equal(a.x, b.x) and a.levels == b.levels
        unchanged = zip(before, stack.levels, strict=True)  # the kernel only reads its views
        assert all(np.array_equal(x, level.A) for x, level in unchanged)
    assert sum(answered) >= 3
