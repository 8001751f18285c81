import copy

import coal
import numpy as np
import pinocchio as pin
import pytest
import robot_models as rm

import hqp
from hqp.tasks import POSITION_ONLY, _pair_geometry, collision_avoidance
from hqp.tasks._pair_geometry import translations_view

INEQUALITY_SOLVERS = [s for s in ("proxsuite", "daqp-hierarchical") if s in hqp.available_solvers()]
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@pytest.fixture(scope="module")
def box_system() -> rm.RobotSystem:
    system = rm.arms_and_box(2)
    rm.add_collision_pairs(system.geometry_model, rm.BOX_SYSTEM_PAIRS)
    return system


@pytest.fixture(scope="module")
def obstacle_system() -> rm.RobotSystem:
    return rm.panda_and_obstacle()


def _point_jacobian(model, data, joint, point):
    """pinocchio's Jacobian of a point fixed on a joint's body (the per-pair loop)."""
    if joint == 0:
        return np.zeros((3, model.nv))
    placement = pin.SE3(np.eye(3), data.oMi[joint].actInv(point))
    return pin.getFrameJacobian(model, data, joint, placement, LWA)[:3]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vectorised_rows_match_pinocchio_point_jacobians(box_system, seed):
    model, geometry = box_system.model, box_system.geometry_model
    q = rm.random_configuration(model, np.random.default_rng(seed))
    configuration = hqp.Configuration(model, q, geometry_model=geometry)
    task = hqp.CollisionAvoidance(model, geometry, influence_distance=10.0)
    jacobian = task.compute_jacobian(configuration)
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    for k, (pair, result) in enumerate(zip(geometry.collisionPairs,
                                           configuration.distance_results, strict=True)):
        joint_1 = geometry.geometryObjects[pair.first].parentJoint
        joint_2 = geometry.geometryObjects[pair.second].parentJoint
        expected = result.normal @ (
            _point_jacobian(model, data, joint_2, result.getNearestPoint2())
            - _point_jacobian(model, data, joint_1, result.getNearestPoint1())
        )
        assert np.allclose(jacobian[k], expected, atol=1e-12)


def test_distances_match_coal(box_system):
    """compute_value against coal.distance on the shapes at pinocchio's placements."""
    model, geometry = box_system.model, box_system.geometry_model
    q = rm.random_configuration(model, np.random.default_rng(3))
    configuration = hqp.Configuration(model, q, geometry_model=geometry)
    distances = hqp.CollisionAvoidance(model, geometry).compute_value(configuration)
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    for k, pair in enumerate(geometry.collisionPairs):
        shapes, transforms = [], []
        for index in (pair.first, pair.second):
            geometry_object = geometry.geometryObjects[index]
            placement = data.oMi[geometry_object.parentJoint] * geometry_object.placement
            shapes.append(geometry_object.geometry)
            transforms.append(coal.Transform3s(placement.rotation, placement.translation))
        result = coal.DistanceResult()
        expected = coal.distance(shapes[0], transforms[0], shapes[1], transforms[1],
                                 coal.DistanceRequest(), result)
        assert distances[k] == pytest.approx(expected, abs=1e-9)


def test_rows_are_dampers_for_close_pairs_only(obstacle_system):
    model, geometry = obstacle_system.model, obstacle_system.geometry_model
    d_s, d_i, xi = 0.02, 0.3, 0.5  # [m], [m], [m/s]
    configuration = hqp.Configuration(model, obstacle_system.q0, geometry_model=geometry)
    task = hqp.CollisionAvoidance(model, geometry, safety_distance=d_s,
                                  influence_distance=d_i, damper_gain=xi)
    distances = task.compute_value(configuration)
    jacobian = task.compute_jacobian(configuration)
    rows = task.compute_rows(configuration)
    active = distances < d_i
    assert active.any() and not active.all()  # the configuration exercises both cases
    assert rows.C.shape == (len(geometry.collisionPairs), model.nv)
    assert np.array_equal(rows.C[active], jacobian[active])
    assert np.allclose(rows.lower[active], -xi * (distances[active] - d_s) / (d_i - d_s))
    assert not rows.C[~active].any() and np.isneginf(rows.lower[~active]).all()
    assert np.isposinf(rows.upper).all()


def test_row_count_is_fixed(obstacle_system):
    model, geometry = obstacle_system.model, obstacle_system.geometry_model
    configuration = hqp.Configuration(model, obstacle_system.q0, geometry_model=geometry)
    task = hqp.CollisionAvoidance(model, geometry, influence_distance=0.1)
    far = obstacle_system.q0.copy()
    far[0] = np.pi / 2  # arm turned away from the obstacle
    counts = set()
    for q in (obstacle_system.q0, far):
        configuration.update(q)
        rows = task.compute_rows(configuration)
        counts.add(rows.m)
    assert counts == {len(geometry.collisionPairs)}


def test_named_pairs_select_rows_in_order(box_system):
    model, geometry = box_system.model, box_system.geometry_model
    configuration = hqp.Configuration(model, box_system.q0, geometry_model=geometry)
    everything = hqp.CollisionAvoidance(model, geometry)
    chosen = [("arm0/link7", "arm1/link4"), ("arm0/link4", "object")]
    subset = hqp.CollisionAvoidance(model, geometry, pairs=chosen,
                                    safety_distance=[0.01, 0.03])
    assert subset.pairs == tuple(chosen)
    assert np.allclose(subset.compute_value(configuration),
                       everything.compute_value(configuration)[[4, 0]])
    assert np.allclose(subset.compute_jacobian(configuration),
                       everything.compute_jacobian(configuration)[[4, 0]])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"pairs": [("arm0/link4", "nope")]},
         r"pairs holds \('arm0/link4', 'nope'\): 'nope' is not a geometry"),
        ({"pairs": [("arm0/link2", "arm1/link2")]}, "is not a collision pair"),
        ({"pairs": ["arm0/link4"]}, r"pairs must hold \(name1, name2\) tuples"),
        ({"safety_distance": 0.1, "influence_distance": 0.1},
         r"safety_distance must be < influence_distance, got 0.1 >= 0.1 for pair \("),
        ({"safety_distance": 0.2, "influence_distance": 0.1},
         "safety_distance must be < influence_distance"),
        ({"safety_distance": [0.01, 0.02]},
         r"safety_distance must be a finite scalar or have shape \(6,\) \(one per pair\)"),
        ({"influence_distance": [0.1, np.inf, 0.1, 0.1, 0.1, 0.1]},
         r"influence_distance must be a finite scalar or have shape \(6,\)"),
        ({"damper_gain": 0.0}, "damper_gain must be finite and > 0"),
    ],
)
def test_bad_arguments(box_system, kwargs, match):
    with pytest.raises(hqp.TaskDefinitionError, match=match):
        hqp.CollisionAvoidance(box_system.model, box_system.geometry_model, **kwargs)


def test_pair_on_one_joint_is_rejected(box_system):
    model = box_system.model
    geometry = pin.GeometryModel(box_system.geometry_model)
    joint = model.getJointId("arm0/panda_joint7")
    geometry.addGeometryObject(
        pin.GeometryObject("arm0/extra", joint, pin.SE3.Identity(), coal.Sphere(0.05))
    )
    rm.add_collision_pairs(geometry, [("arm0/link7", "arm0/extra")])
    with pytest.raises(hqp.TaskDefinitionError, match="both geometries on joint 'arm0/panda_j"):
        hqp.CollisionAvoidance(model, geometry)


@pytest.mark.parametrize("x", [0.0, -0.1, 0.05])  # touching, apart, penetrating [m]
def test_touching_pair_uses_coal_normal(x):
    """Spheres of radius 0.25 at x and 0.5 on a prismatic joint: d = 0.5 - x - 0.5 = -x."""
    model = pin.Model()
    joint = model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "slider")
    model.lowerPositionLimit, model.upperPositionLimit = np.array([-1.0]), np.array([1.0])
    geometry = pin.GeometryModel()
    moving = geometry.addGeometryObject(
        pin.GeometryObject("moving", joint, pin.SE3.Identity(), coal.Sphere(0.25)))
    fixed = geometry.addGeometryObject(
        pin.GeometryObject("fixed", 0, pin.SE3(np.eye(3), np.array([0.5, 0.0, 0.0])),
                           coal.Sphere(0.25)))
    geometry.addCollisionPair(pin.CollisionPair(moving, fixed))
    configuration = hqp.Configuration(model, np.array([x]), geometry_model=geometry)
    task = hqp.CollisionAvoidance(model, geometry, safety_distance=0.01, influence_distance=0.2)
    assert task.compute_value(configuration) == pytest.approx([-x], abs=1e-12)
    assert np.allclose(task.compute_jacobian(configuration), [[-1.0]], atol=1e-12)
    rows = task.compute_rows(configuration)
    assert np.allclose(rows.C, [[-1.0]]) and rows.lower[0] == pytest.approx(
        -0.2 * (-x - 0.01) / 0.19)


def test_configuration_without_geometry(box_system):
    task = hqp.CollisionAvoidance(box_system.model, box_system.geometry_model)
    configuration = hqp.Configuration(box_system.model, box_system.q0)
    with pytest.raises(hqp.ConfigurationError, match="has no geometry model"):
        task.compute_rows(configuration)


@pytest.mark.parametrize("solver", INEQUALITY_SOLVERS)
def test_kinematic_loop_toward_an_obstacle_keeps_the_safety_distance(obstacle_system, solver):
    """The tool is sent to the obstacle's centre; the dampers stop the arm at d_s."""
    model, geometry = obstacle_system.model, obstacle_system.geometry_model
    dt, d_s = 0.01, 0.02  # [s], [m]
    configuration = hqp.Configuration(model, obstacle_system.q0, geometry_model=geometry)
    obstacle = geometry.geometryObjects[geometry.getGeometryId("obstacle0")].placement
    limits = hqp.JointLimits(model, dt=dt)
    collisions = hqp.CollisionAvoidance(model, geometry, safety_distance=d_s,
                                        influence_distance=0.1, damper_gain=0.2)
    goal = hqp.FrameTask(model, "arm0/panda_hand_tcp", target=obstacle, gain=1.0,
                         mask=POSITION_ONLY)
    hqp_solver = hqp.make_solver(solver)
    closest = np.inf
    for _ in range(400):
        stack = hqp.build_stack(configuration, [limits, collisions, goal])
        configuration.integrate_inplace(hqp_solver.solve(stack).x, dt)
        closest = min(closest, collisions.compute_value(configuration).min())
    assert closest >= d_s
    assert closest < d_s + 0.005  # the goal did press the arm against the safety distance


def test_max_rows_keeps_the_nearest_pairs_within_the_influence_distance(box_system):
    model, geometry = box_system.model, box_system.geometry_model
    q = rm.random_configuration(model, np.random.default_rng(4))
    configuration = hqp.Configuration(model, q, geometry_model=geometry)
    full = hqp.CollisionAvoidance(model, geometry, influence_distance=10.0)
    distances = full.compute_value(configuration)
    k = max(1, distances.size // 3)
    nearest = np.sort(np.argsort(distances)[:k])
    limited = hqp.CollisionAvoidance(model, geometry, influence_distance=10.0, max_rows=k)
    rows, rows_full = limited.compute_rows(configuration), full.compute_rows(configuration)
    assert rows.C.shape == (k, model.nv)
    np.testing.assert_allclose(rows.C, rows_full.C[nearest])
    np.testing.assert_allclose(rows.lower, rows_full.lower[nearest])
    assert np.isposinf(rows.upper).all()
    # Fewer pairs within d_i than rows: the rest stay inactive.
    close = np.sort(distances)[1] + 1e-6
    sparse = hqp.CollisionAvoidance(model, geometry, safety_distance=close / 2,
                                    influence_distance=close, max_rows=k)
    inactive = sparse.compute_rows(configuration)
    assert np.isfinite(inactive.lower).sum() == min(2, k)
    assert not inactive.C[min(2, k):].any()


@pytest.mark.parametrize("max_rows", [0, -1, 10**6, 2.5])
def test_bad_max_rows_is_named(box_system, max_rows):
    with pytest.raises(hqp.TaskDefinitionError, match="max_rows"):
        hqp.CollisionAvoidance(box_system.model, box_system.geometry_model, max_rows=max_rows)


@pytest.mark.parametrize("max_rows", [None, 1, 3])
@pytest.mark.parametrize("influence", [1e-3, 0.3, 10.0])  # no pair, some, every pair active
def test_write_rows_equals_compute_rows_to_the_last_bit(box_system, max_rows, influence):
    model, geometry = box_system.model, box_system.geometry_model
    task = hqp.CollisionAvoidance(model, geometry, safety_distance=influence / 4,
                                  influence_distance=influence, max_rows=max_rows)
    rng = np.random.default_rng(5)
    configuration = hqp.Configuration(model, geometry_model=geometry)
    rows = max_rows or len(geometry.collisionPairs)
    C, lower, upper = np.full((rows, model.nv), 7.0), np.full(rows, 7.0), np.full(rows, 7.0)
    for _ in range(3):  # the buffers keep the previous step's rows: all are overwritten
        configuration.update(rm.random_configuration(model, rng))
        expected = task.compute_rows(configuration)
        task.write_rows(configuration, C, lower, upper)
        np.testing.assert_array_equal(C, expected.C)
        np.testing.assert_array_equal(lower, expected.lower)
        np.testing.assert_array_equal(upper, expected.upper)


def _every_pair_read(task):
    """The same task with its broad phase off: every pair's distance is read."""
    reference = copy.copy(task)
    reference._broad_phase = copy.copy(task._broad_phase)
    reference._broad_phase.near_pairs = lambda data, reach: np.arange(task.pair_indices.size)
    reference._near = None
    return reference


@pytest.mark.parametrize("max_rows", [None, 2])
def test_broad_phase_bounds_hold_and_rows_are_unchanged(box_system, max_rows):
    model, geometry = box_system.model, box_system.geometry_model
    task = hqp.CollisionAvoidance(model, geometry, safety_distance=0.02,
                                  influence_distance=0.15, max_rows=max_rows)
    reference = _every_pair_read(task)
    configuration = hqp.Configuration(model, geometry_model=geometry)
    rng = np.random.default_rng(6)
    read = []
    for _ in range(20):
        configuration.update(rm.random_configuration(model, rng))
        distances = task.compute_value(configuration)
        bounds = task._broad_phase.lower_bounds(configuration.geometry_data)
        assert (bounds <= distances + 1e-9).all()  # a lower bound of coal's distance
        near = task._broad_phase.near_pairs(configuration.geometry_data, task._reach)
        # the square-root-free test reads the pairs the bounds select (none is near the edge)
        reach = task.influence_distance + collision_avoidance.WARM_START_BAND + 1e-4
        np.testing.assert_array_equal(near, np.flatnonzero(bounds < reach))
        rows, expected = task.compute_rows(configuration), reference.compute_rows(configuration)
        np.testing.assert_array_equal(rows.C, expected.C)
        np.testing.assert_array_equal(rows.lower, expected.lower)
        assert task.smallest_distance(configuration) == distances.min()
        among = np.zeros(distances.size, dtype=bool)
        among[[0, 2]] = True
        assert task.smallest_distance(configuration, among) == distances[among].min()
        assert task.smallest_distance(configuration, ~among) == distances[~among].min()
        read.append(task._near.near.size)
    assert min(read) < task.pair_indices.size  # the broad phase did skip pairs


def test_broad_phase_on_the_planner_rows_of_six_pa10():
    import coop

    scenario = coop.six_pa10()
    system = scenario.system
    task = hqp.CollisionAvoidance(system.model, system.collision_model, safety_distance=0.01,
                                  influence_distance=0.05, max_rows=20)
    reference = _every_pair_read(task)
    configuration = system.configuration(scenario.q0)
    rng = np.random.default_rng(7)
    for k in range(10):
        q = scenario.q0 + (0.05 * k) * rng.standard_normal(system.nq) * 0.1
        q = pin.normalize(system.model, q)
        configuration.update(q)
        rows, expected = task.compute_rows(configuration), reference.compute_rows(configuration)
        np.testing.assert_array_equal(rows.C, expected.C)
        np.testing.assert_array_equal(rows.lower, expected.lower)
        assert task.smallest_distance(configuration) == configuration.distances.min()
    assert task._near.near.size < 0.5 * task.pair_indices.size


def test_translations_view_follows_the_geometry_placements(box_system):
    model, geometry = box_system.model, box_system.geometry_model
    configuration = hqp.Configuration(model, geometry_model=geometry)
    placements = configuration.geometry_data.oMg
    view = translations_view(placements)
    assert view is not None and not view.flags.writeable
    rng = np.random.default_rng(8)
    for _ in range(3):  # pinocchio refreshes the placements in place: the view follows
        configuration.update(rm.random_configuration(model, rng))
        expected = np.array([placement.translation for placement in placements])
        np.testing.assert_array_equal(view, expected)
    assert translations_view([pin.SE3.Random(), pin.SE3.Random()]) is None  # not a vector


def test_broad_phase_without_the_view_selects_the_same_pairs(box_system, monkeypatch):
    model, geometry = box_system.model, box_system.geometry_model
    task = hqp.CollisionAvoidance(model, geometry, influence_distance=0.15)
    configuration = hqp.Configuration(model, geometry_model=geometry)
    rng = np.random.default_rng(9)
    states = [rm.random_configuration(model, rng) for _ in range(5)]
    viewed = []
    for q in states:
        configuration.update(q)
        data = configuration.geometry_data
        viewed.append((task._broad_phase.lower_bounds(data),
                       task._broad_phase.near_pairs(data, task._reach)))
    monkeypatch.setattr(_pair_geometry, "translations_view", lambda placements: None)
    read = hqp.CollisionAvoidance(model, geometry, influence_distance=0.15)
    for q, (bounds, near) in zip(states, viewed, strict=True):
        configuration.update(q)
        data = configuration.geometry_data
        np.testing.assert_array_equal(read._broad_phase.lower_bounds(data), bounds)
        np.testing.assert_array_equal(read._broad_phase.near_pairs(data, read._reach), near)


@pytest.mark.parametrize("max_rows", [None, 2])
def test_deferred_distances_give_the_same_rows_and_minima(box_system, max_rows, monkeypatch):
    """On a path, a configuration computing only the broad phase's pairs: the same bits."""
    model, geometry = box_system.model, box_system.geometry_model
    task = hqp.CollisionAvoidance(model, geometry, safety_distance=0.02,
                                  influence_distance=0.15, max_rows=max_rows)
    reference = hqp.CollisionAvoidance(model, geometry, safety_distance=0.02,
                                       influence_distance=0.15, max_rows=max_rows)
    eager = hqp.Configuration(model, box_system.q0, geometry_model=geometry)
    deferred = hqp.Configuration(model, box_system.q0, geometry_model=geometry)
    deferred.defer_distances()
    calls = []
    compute = pin.computeDistance
    monkeypatch.setattr(pin, "computeDistance", lambda m, d, k: calls.append(k) or compute(m, d, k))
    among = np.zeros(len(geometry.collisionPairs), dtype=bool)
    among[[0, 2]] = True
    rng = np.random.default_rng(12)
    q, rows, active, fewest = box_system.q0, max_rows or among.size, 0, among.size
    C, lower, upper = np.zeros((rows, model.nv)), np.zeros(rows), np.zeros(rows)
    for _ in range(40):
        q = pin.integrate(model, q, 0.03 * rng.standard_normal(model.nv))
        eager.update(q)
        deferred.update(q)
        calls.clear()
        expected = reference.compute_rows(eager)
        task.write_rows(deferred, C, lower, upper)
        np.testing.assert_array_equal(C, expected.C)
        np.testing.assert_array_equal(lower, expected.lower)
        near = task._near.near
        assert calls == near.tolist()  # coal ran for the broad phase's pairs only
        fewest = min(fewest, len(calls))
        for mask in (None, among, ~among):
            assert task.smallest_distance(deferred, mask) == reference.smallest_distance(
                eager, mask)
        active += int(np.isfinite(expected.lower).sum())
    assert active  # some pairs were within the influence distance
    assert fewest < among.size  # and the broad phase skipped some


def _same_bits(a, b):
    return a.shape == b.shape and a.tobytes() == b.tobytes()  # signed zeros too


def test_cross_weights_equal_the_product_bit_for_bit():
    """cross_weights against [W[:3]; _CROSS @ W[3:]], zeros of both signs included."""
    rng = np.random.default_rng(21)
    for nv in (1, 7, 27, 40):
        for _ in range(20):
            world = rng.standard_normal((6, nv)) * 10.0 ** rng.integers(-8, 3, (6, nv))
            zero = rng.random((6, nv)) < 0.3
            world[zero] = np.where(rng.random((6, nv)) < 0.5, 0.0, -0.0)[zero]
            out = np.full((12, nv), np.nan)
            expected = _pair_geometry.cross_weights_reference(world)
            assert _same_bits(_pair_geometry.cross_weights(world, out), expected)


@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_cross_weights_on_the_scenarios_equal_the_product(name):
    import coop

    scenario = getattr(coop, name)()
    system = scenario.system
    configuration = system.configuration(scenario.q0)
    rng = np.random.default_rng(22)
    out = np.empty((12, system.nv))
    for _ in range(5):
        world = configuration.data.J
        expected = _pair_geometry.cross_weights_reference(world)
        assert _same_bits(_pair_geometry.cross_weights(world, out), expected)
        q = pin.integrate(system.model, configuration.q, 0.2 * rng.standard_normal(system.nv))
        configuration.update(q)


def test_smallest_distance_checks_a_swapped_geometry_model(box_system):
    """A new choice of computed pairs is checked at the next minimum."""
    model, geometry = box_system.model, box_system.geometry_model
    task = hqp.CollisionAvoidance(model, geometry, influence_distance=0.15)
    configuration = hqp.Configuration(model, box_system.q0, geometry_model=geometry)
    smallest = task.smallest_distance(configuration)
    assert smallest == configuration.distances.min()
    configuration.set_collision_pairs([0])  # a new computed-pairs mask, same q object
    with pytest.raises(hqp.ConfigurationError, match="does not compute"):
        task.smallest_distance(configuration)


@pytest.mark.parametrize("per_pair", [False, True])
def test_smallest_distance_among_pairs_with_their_own_influence_distances(box_system, per_pair):
    """Masked minima with one influence distance and with one per pair: coal's minima."""
    model, geometry = box_system.model, box_system.geometry_model
    count = len(geometry.collisionPairs)
    influence = np.linspace(0.05, 0.4, count) if per_pair else 0.15
    task = hqp.CollisionAvoidance(model, geometry, influence_distance=influence)
    configuration = hqp.Configuration(model, geometry_model=geometry)
    rng = np.random.default_rng(23)
    masks = [rng.random(count) < 0.5 for _ in range(4)]
    for _ in range(20):
        configuration.update(rm.random_configuration(model, rng))
        for among in masks:
            expected = configuration.distances[among].min() if among.any() else np.inf
            assert task.smallest_distance(configuration, among) == expected
