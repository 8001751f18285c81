"""The collision task's compiled rows against the Python reference, bit for bit."""

import copy
import types

import numpy as np
import pinocchio as pin
import pytest
import robot_models as rm

import hqp
from hqp import collision_geometry
from hqp.tasks import _pair_geometry, _pair_kernels
from hqp.tasks._pair_geometry import NearDistances, results_view
from hqp.tasks._pair_rows import CompiledNear


@pytest.fixture(scope="module")
def box_system() -> rm.RobotSystem:
    system = rm.arms_and_box(2)
    rm.add_collision_pairs(system.geometry_model, rm.BOX_SYSTEM_PAIRS)
    return system


def _same_bits(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def _accessors(results):
    return np.array(
        [[r.min_distance, *r.normal, *r.getNearestPoint1(), *r.getNearestPoint2()] for r in results]
    )


def test_results_view_follows_coal_results(box_system):
    model, geometry = box_system.model, box_system.geometry_model
    configuration = hqp.Configuration(model, geometry_model=geometry)
    view = results_view(configuration.geometry_data.distanceResults)
    assert view is not None and not view.flags.writeable
    assert view.shape == (len(geometry.collisionPairs), 17)
    rng = np.random.default_rng(31)
    for _ in range(3):  # pinocchio refreshes the results in place: the view follows
        configuration.update(rm.random_configuration(model, rng))
        expected = _accessors(configuration.distance_results)
        assert _same_bits(view[:, _pair_geometry.RESULT_DISTANCE :], expected)
    assert results_view(list(configuration.distance_results)) is None  # not the vector


class _Result:
    """A coal result's accessors over given numbers (random input for the reference)."""

    def __init__(self, distance, normal, p1, p2):
        self.min_distance, self.normal, self._p1, self._p2 = distance, normal, p1, p2

    def getNearestPoint1(self):  # noqa: N802 - coal's name
        return self._p1.copy()

    def getNearestPoint2(self):  # noqa: N802
        return self._p2.copy()


def _random_results(rng, count, touching):
    distance = rng.standard_normal(count) * 0.1
    if touching:
        distance[rng.integers(count)] = rng.choice([0.0, -0.0, 1e-10])
    fields = np.zeros((count, 17))
    fields[:, 7] = distance
    fields[:, 8:] = rng.standard_normal((count, 9))
    fields[:, 8:][rng.random((count, 9)) < 0.1] = -0.0
    results = [
        _Result(d, f[8:11].copy(), f[11:14].copy(), f[14:17].copy())
        for d, f in zip(distance, fields, strict=True)
    ]
    return fields, results


@pytest.mark.parametrize("max_rows", [None, 2, 5])
@pytest.mark.parametrize("touching", [False, True])
def test_rows_on_random_results_equal_the_reference(box_system, max_rows, touching):
    """The kernels' rows from random coal fields against the task's numpy methods."""
    model, geometry = box_system.model, box_system.geometry_model
    count = len(geometry.collisionPairs)
    rng = np.random.default_rng(32 + touching)
    task = hqp.CollisionAvoidance(
        model,
        geometry,
        safety_distance=-0.1,
        influence_distance=rng.uniform(0.0, 0.2, count),
        damper_gain=0.3,
        max_rows=max_rows,
    )
    compiled = task._compiled
    rows = compiled.rows
    for _ in range(30):
        fields, results = _random_results(rng, count, touching)
        compiled._view = fields  # what the kernels read coal's results from
        world = rng.standard_normal((6, model.nv))
        world[rng.random((6, model.nv)) < 0.2] = -0.0
        configuration = types.SimpleNamespace(data=types.SimpleNamespace(J=world))
        near = np.flatnonzero(rng.random(count) < 0.7)
        buffer = np.full(count, -1, dtype=np.intp)
        buffer[: near.size] = near
        within, smallest = _pair_kernels.near_rows(
            fields,
            compiled._pairs,
            compiled._floats,
            buffer,
            near.size,
            compiled._distances,
            compiled._active,
            world,
            compiled._left,
            compiled._weights,
        )
        reference = NearDistances.read(None, near, results)
        assert _same_bits(compiled._distances, reference.distances)
        if near.size:
            assert _same_bits(smallest, reference.distances[near].min())
        active = task._active_pairs(reference.distances)
        assert within == np.count_nonzero(reference.distances < task.influence_distance)
        reading = CompiledNear(None, near, compiled._distances, compiled._active, within, smallest)
        C, lower, upper = (np.full((rows, model.nv), 7.0), np.full(rows, 7.0), np.full(rows, 7.0))
        chosen = None if within <= rows else active
        assert compiled.write(configuration, reading, chosen, task.damper_gain, C, lower, upper)
        expected_C, expected_lower = np.zeros((rows, model.nv)), np.full(rows, -np.inf)
        task._fill_rows(
            configuration, results, reference.distances, active, expected_C, expected_lower
        )
        assert _same_bits(C, expected_C)
        assert _same_bits(lower, expected_lower)
        assert _same_bits(upper, np.full(rows, np.inf))


def test_near_pairs_on_random_centres_equal_the_broad_phase(box_system):
    model, geometry = box_system.model, box_system.geometry_model
    task = hqp.CollisionAvoidance(model, geometry, influence_distance=0.15)
    broad_phase, compiled = task._broad_phase, task._compiled
    rng = np.random.default_rng(33)
    configuration = hqp.Configuration(model, geometry_model=geometry)
    data = configuration.geometry_data
    for _ in range(20):
        centres = rng.uniform(-0.6, 0.6, (geometry.ngeoms, 3))
        broad_phase._centres = lambda data, centres=centres: centres
        near = np.empty(task.pair_indices.size, dtype=np.intp)
        count = _pair_kernels.select_near(centres, compiled._pairs, compiled._floats, near)
        np.testing.assert_array_equal(near[:count], broad_phase.near_pairs(data, task._reach))


@pytest.mark.parametrize("per_pair", [False, True])
def test_minima_from_the_kernels_equal_the_reference(box_system, per_pair):
    """CompiledNear.answer against NearDistances.smallest, NaN and signed zeros included."""
    model, geometry = box_system.model, box_system.geometry_model
    count = len(geometry.collisionPairs)
    rng = np.random.default_rng(34)
    threshold = rng.uniform(0.05, 0.3, count) if per_pair else np.full(count, 0.15)
    compiled = hqp.CollisionAvoidance(model, geometry, influence_distance=threshold)._compiled
    for _ in range(200):
        fields = np.zeros((count, 17))
        near = np.flatnonzero(rng.random(count) < 0.5)
        fields[near, 7] = rng.choice([0.0, -0.0, np.nan, 0.01, -0.02, 0.2, 0.5], near.size)
        buffer = np.empty(count, dtype=np.intp)
        buffer[: near.size] = near
        distances = np.empty(count)
        within, smallest = _pair_kernels.near_distances(
            fields,
            compiled._pairs,
            compiled._floats,
            buffer,
            near.size,
            distances,
            np.empty(count, dtype=np.intp),
        )
        expected = distances[near].min() if near.size else np.inf
        assert _same_bits(smallest, expected) or smallest == expected == 0.0  # the sign: numpy's
        reading = CompiledNear(None, buffer[: near.size], distances, buffer, within, smallest)
        reference = NearDistances(None, near, distances)
        for among in (None, rng.random(count) < 0.5, np.zeros(count, dtype=bool)):
            limit = None if per_pair and among is not None else threshold.min()
            answer = reading.answer(among, limit, threshold)
            if among is not None and not among.any():
                assert answer == np.inf
            elif answer is not None:
                assert _same_bits(answer, reference.smallest(threshold, among, limit))
            else:  # the reference's answer (or every pair's minimum) is taken
                expected = reference.smallest(threshold, among, limit)
                assert expected is None or expected == 0.0
    assert reading.answer([True] * count, None, threshold) is None  # not a mask array


@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_planner_rows_and_minima_on_the_scenarios_equal_the_reference(name):
    """On states along a planner's path: the kernels' rows, the reference's, bit for bit."""
    import coop

    scenario = getattr(coop, name)()
    system = scenario.system
    task, reference = (
        hqp.CollisionAvoidance(
            system.model,
            system.collision_model,
            safety_distance=0.02,
            influence_distance=0.1,
            damper_gain=0.05,
            max_rows=20,
        )
        for _ in range(2)
    )
    configuration = system.configuration(scenario.q0)
    rng = np.random.default_rng(35)
    obstacle = np.zeros(task.pair_indices.size, dtype=bool)
    obstacle[::3] = True
    C, lower, upper = np.zeros((20, system.nv)), np.zeros(20), np.zeros(20)
    active = 0
    for k in range(12):
        q = pin.integrate(system.model, scenario.q0, (0.02 * k) * rng.standard_normal(system.nv))
        configuration.update(q)
        task.write_rows(configuration, C, lower, upper)
        assert type(task._near) is CompiledNear  # the kernels wrote the rows
        expected = reference.compute_rows(configuration)
        assert _same_bits(C, expected.C) and _same_bits(lower, expected.lower)
        assert _same_bits(upper, expected.upper)
        for among in (None, obstacle, ~obstacle):
            assert _same_bits(
                task.smallest_distance(configuration, among),
                reference.smallest_distance(configuration, among),
            )
        active += int(np.isfinite(lower).sum())
    assert active  # some pairs had rows


def test_compute_requested_equals_the_reference(box_system, monkeypatch):
    """The compiled claim: the same coal calls, in order, and the same fresh marks."""
    model, geometry = box_system.model, box_system.geometry_model
    configuration = hqp.Configuration(model, geometry_model=geometry)
    count = len(geometry.collisionPairs)
    rng = np.random.default_rng(36)
    calls = []
    monkeypatch.setattr(pin, "computeDistance", lambda m, d, k: calls.append(k))
    for _ in range(30):
        pairs = rng.integers(-count, count, rng.integers(0, 2 * count))
        fresh, computable = rng.random(count) < 0.3, rng.random(count) < 0.8
        runs = []
        for compute in (
            collision_geometry.compute_requested,
            collision_geometry.compute_requested_reference,
        ):
            calls.clear()
            marks = fresh.copy()
            compute(geometry, configuration.geometry_data, pairs, marks, computable)
            runs.append((list(calls), marks))
        assert runs[0][0] == runs[1][0]
        np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_compute_requested_errors_as_the_reference(box_system, monkeypatch):
    model, geometry = box_system.model, box_system.geometry_model
    configuration = hqp.Configuration(model, geometry_model=geometry)
    count = len(geometry.collisionPairs)
    data = configuration.geometry_data

    def failing(m, d, k):
        if k == 3:
            raise RuntimeError("coal failed")

    monkeypatch.setattr(pin, "computeDistance", failing)
    computable = np.ones(count, dtype=bool)
    outcomes = []
    for compute in (
        collision_geometry.compute_requested,
        collision_geometry.compute_requested_reference,
    ):
        marks = np.zeros(count, dtype=bool)
        with pytest.raises(RuntimeError, match="coal failed"):
            compute(geometry, data, np.array([0, 1, 3, 4], dtype=np.intp), marks, computable)
        outcomes.append(marks)
        with pytest.raises(IndexError):
            compute(geometry, data, np.array([0, count], dtype=np.intp), marks, computable)
    np.testing.assert_array_equal(outcomes[0], outcomes[1])


def test_a_copied_task_writes_its_rows_from_its_own_buffers(box_system):
    model, geometry = box_system.model, box_system.geometry_model
    task = hqp.CollisionAvoidance(model, geometry, influence_distance=0.3, max_rows=3)
    configuration = hqp.Configuration(model, geometry_model=geometry)
    rng = np.random.default_rng(37)
    C, lower, upper = np.zeros((3, model.nv)), np.zeros(3), np.zeros(3)
    for _ in range(5):
        configuration.update(rm.random_configuration(model, rng))
        task.write_rows(configuration, C, lower, upper)
        twin = copy.copy(task)  # the same reading, of the original's buffers
        twin.write_rows(configuration, C, lower, upper)
        assert twin._compiled is not task._compiled
        expected = task.compute_rows(configuration)
        assert _same_bits(C, expected.C) and _same_bits(lower, expected.lower)
