import warnings

import numpy as np
import pinocchio as pin
import pytest
import robot_models as rm

import hqp


@pytest.fixture(scope="module")
def system() -> rm.RobotSystem:
    return rm.panda_and_obstacle()


@pytest.fixture(scope="module")
def box_system() -> rm.RobotSystem:
    return rm.arms_and_box(2)


def test_update_matches_pinocchio_from_scratch(box_system):
    model = box_system.model
    rng = np.random.default_rng(1)
    configuration = hqp.Configuration(model, box_system.q0)
    q = rm.random_configuration(model, rng)
    configuration.update(q)
    reference = model.createData()
    pin.framesForwardKinematics(model, reference, q)
    pin.computeJointJacobians(model, reference, q)
    for frame in range(model.nframes):
        assert np.allclose(configuration.data.oMf[frame].homogeneous,
                           reference.oMf[frame].homogeneous, atol=1e-12)
    assert np.allclose(configuration.data.J, reference.J, atol=1e-12)
    assert np.array_equal(configuration.q, q)
    assert configuration.v is None
    assert (configuration.nq, configuration.nv) == (model.nq, model.nv)


def test_update_with_velocity_gives_zero_acceleration_kinematics(box_system):
    model = box_system.model
    rng = np.random.default_rng(2)
    q, v = rm.random_configuration(model, rng), rm.random_velocity(model, rng)
    configuration = hqp.Configuration(model, q, v)
    reference = model.createData()
    pin.forwardKinematics(model, reference, q, v, np.zeros(model.nv))
    for joint in range(model.njoints):
        assert np.allclose(configuration.data.v[joint].vector, reference.v[joint].vector)
        assert np.allclose(configuration.data.a[joint].vector, reference.a[joint].vector)
    assert np.array_equal(configuration.v, v)
    configuration.update(q)  # a later update without v forgets it
    assert configuration.v is None


def test_distances_match_computeDistances(system):
    rng = np.random.default_rng(3)
    configuration = hqp.Configuration(system.model, system.q0, geometry_model=system.geometry_model)
    q = rm.random_configuration(system.model, rng)
    configuration.update(q)
    reference = pin.GeometryData(system.geometry_model)
    pin.computeDistances(system.model, system.model.createData(), system.geometry_model,
                         reference, q)
    ours = [r.min_distance for r in configuration.geometry_data.distanceResults]
    theirs = [r.min_distance for r in reference.distanceResults]
    assert len(ours) == len(system.geometry_model.collisionPairs) > 0
    assert np.allclose(ours, theirs, atol=1e-12)


def test_distance_results_follow_updates(system):
    """The cached list of results is refreshed in place at every update."""
    rng = np.random.default_rng(4)
    configuration = hqp.Configuration(system.model, system.q0, geometry_model=system.geometry_model)
    reference = pin.GeometryData(system.geometry_model)
    data = system.model.createData()
    changed = False
    for _ in range(3):
        before = [r.min_distance for r in configuration.distance_results]
        q = rm.random_configuration(system.model, rng)
        configuration.update(q)
        pin.computeDistances(system.model, data, system.geometry_model, reference, q)
        for ours, theirs in zip(configuration.distance_results, reference.distanceResults,
                                strict=True):
            assert ours.min_distance == pytest.approx(theirs.min_distance, abs=1e-12)
            assert np.allclose(ours.getNearestPoint1(), theirs.getNearestPoint1(), atol=1e-12)
            assert np.allclose(ours.normal, theirs.normal, atol=1e-12)
        changed |= not np.allclose(before, [r.min_distance for r in configuration.distance_results])
    assert changed


def test_q_is_a_read_only_copy(system):
    q = system.q0.copy()
    configuration = hqp.Configuration(system.model, q)
    q[0] += 1.0
    assert configuration.q[0] == system.q0[0]
    with pytest.raises(ValueError):
        configuration.q[0] = 3.0


def test_default_q_is_neutral(system):
    configuration = hqp.Configuration(system.model)
    assert np.array_equal(configuration.q, pin.neutral(system.model))


@pytest.mark.parametrize(
    ("q", "v", "match"),
    [
        (np.zeros(3), None, r"q must have shape \(21,\)"),
        ("nan", None, "q contains NaN"),
        ("quaternion", None, "non-unit quaternion"),
        (None, np.zeros(5), r"v must have shape \(20,\)"),
        (None, "inf", "v contains NaN or inf"),
    ],
)
def test_bad_state_raises(box_system, q, v, match):
    model = box_system.model
    configuration = hqp.Configuration(model, box_system.q0)
    if q is None:
        q = box_system.q0
    elif isinstance(q, str) and q == "nan":
        q = box_system.q0.copy()
        q[0] = np.nan
    elif isinstance(q, str):
        q = box_system.q0.copy()
        q[-1] = 2.0  # the object's quaternion w
    if isinstance(v, str):
        v = np.full(model.nv, np.inf)
    with pytest.raises(hqp.ConfigurationError, match=match):
        configuration.update(q, v)


def test_finite_entries_whose_sum_overflows_are_accepted(box_system):
    """Huge finite entries pass the per-step test, silently; an inf fails it."""
    model = box_system.model
    configuration = hqp.Configuration(model, box_system.q0)
    huge = np.full(model.nv, 1e308)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # and says nothing of it
        configuration.update(box_system.q0, huge)
    assert np.array_equal(configuration.v, huge) and configuration.v is not huge
    huge[-1] = np.inf
    with pytest.raises(hqp.ConfigurationError, match="v contains NaN or inf"):
        configuration.update(box_system.q0, huge)


@pytest.mark.parametrize("kind", ["float64", "float32", "list"])
def test_update_keeps_its_own_read_only_copies(box_system, kind):
    """Whatever the input's type, update stores copies the caller cannot change."""
    model = box_system.model
    q = np.array(box_system.q0)
    v = np.linspace(-0.1, 0.1, model.nv)
    given_q = {"float64": q, "float32": q.astype(np.float32), "list": list(q)}[kind]
    given_v = {"float64": v, "float32": v.astype(np.float32), "list": list(v)}[kind]
    configuration = hqp.Configuration(model)
    configuration.update(given_q, given_v)
    expected_q, expected_v = np.array(given_q, dtype=float), np.array(given_v, dtype=float)
    if kind == "float64":
        given_q[0] += 1.0
        given_v[0] += 1.0
    assert np.array_equal(configuration.q, expected_q)
    assert np.array_equal(configuration.v, expected_v)
    assert configuration.q.dtype == np.float64 and not configuration.q.flags.writeable
    assert not configuration.v.flags.writeable


def test_geometry_data_checks(system):
    with pytest.raises(hqp.ConfigurationError, match="geometry_data was given without"):
        hqp.Configuration(system.model, geometry_data=pin.GeometryData(system.geometry_model))
    geometry = pin.GeometryModel(system.geometry_model)
    stale = pin.GeometryData(geometry)
    geometry.addCollisionPair(pin.CollisionPair(0, 1))
    with pytest.raises(hqp.ConfigurationError, match="create the GeometryData after"):
        hqp.Configuration(system.model, geometry_model=geometry, geometry_data=stale)


def test_configuration_error_is_a_value_error_and_an_hqp_error():
    assert issubclass(hqp.ConfigurationError, ValueError)
    assert issubclass(hqp.ConfigurationError, hqp.HQPError)
    assert not issubclass(hqp.ConfigurationError, hqp.TaskDefinitionError)


def test_require_velocity_and_geometry(system):
    configuration = hqp.Configuration(system.model)
    with pytest.raises(hqp.ConfigurationError, match="me: needs the velocity"):
        configuration.require_velocity("me")
    with pytest.raises(hqp.ConfigurationError, match="me: the configuration has no geometry"):
        configuration.require_geometry("me")


def test_frame_helpers(system):
    configuration = hqp.Configuration(system.model, system.q0)
    name = "arm0/panda_hand_tcp"
    frame = configuration.get_frame_id(name)
    assert frame == system.model.getFrameId(name)
    transform = configuration.get_transform_frame_to_world(frame)
    transform.translation = np.zeros(3)  # a copy: the data is untouched
    assert np.linalg.norm(configuration.data.oMf[frame].translation) > 0.1
    reference_data = system.model.createData()
    pin.framesForwardKinematics(system.model, reference_data, system.q0)
    assert configuration.get_transform_frame_to_world(name).isApprox(reference_data.oMf[frame],
                                                                     1e-12)
    for reference_frame in pin.ReferenceFrame.LOCAL, pin.ReferenceFrame.WORLD:
        reference = pin.computeFrameJacobian(system.model, system.model.createData(),
                                             system.q0, frame, reference_frame)
        assert np.allclose(configuration.get_frame_jacobian(frame, reference_frame), reference)
        assert np.allclose(configuration.get_frame_jacobian(name, reference_frame), reference)
    local = pin.computeFrameJacobian(system.model, system.model.createData(), system.q0, frame)
    assert np.allclose(configuration.get_frame_jacobian(name), local)  # LOCAL by default
    for getter in (configuration.get_frame_id, configuration.get_transform_frame_to_world,
                   configuration.get_frame_jacobian):
        with pytest.raises(hqp.ConfigurationError,
                           match="Configuration: frame='nope' is not a frame"):
            getter("nope")


def test_integrate_is_pinocchio_integrate_on_the_manifold(box_system):
    """integrate leaves the configuration alone; integrate_inplace moves and updates it."""
    model = box_system.model
    rng = np.random.default_rng(6)
    q, v = rm.random_configuration(model, rng), rm.random_velocity(model, rng)
    dt = 0.01  # [s]
    configuration = hqp.Configuration(model, q, v)
    expected = pin.integrate(model, q, v * dt)
    np.testing.assert_array_equal(configuration.integrate(v, dt), expected)
    np.testing.assert_array_equal(configuration.q, q)
    assert pin.isNormalized(model, expected, 1e-12)  # the object's quaternion stays unit
    configuration.integrate_inplace(v, dt)
    np.testing.assert_array_equal(configuration.q, expected)
    assert configuration.v is None
    reference = model.createData()
    pin.framesForwardKinematics(model, reference, expected)
    frame = configuration.get_frame_id("object")
    assert configuration.data.oMf[frame].isApprox(reference.oMf[frame], 1e-12)


@pytest.mark.parametrize(
    ("v", "dt", "match"),
    [
        (np.zeros(3), 0.01, r"integrate: v must have shape \(20,\), got \(3,\)"),
        (np.full(20, np.nan), 0.01, "integrate: v contains NaN or inf"),
        (np.zeros(20), np.inf, "integrate: dt must be finite"),
    ],
)
def test_integrate_bad_arguments(box_system, v, dt, match):
    configuration = hqp.Configuration(box_system.model, box_system.q0)
    with pytest.raises(hqp.ConfigurationError, match=match):
        configuration.integrate(v, dt)
    with pytest.raises(hqp.ConfigurationError, match=match):
        configuration.integrate_inplace(v, dt)
    np.testing.assert_array_equal(configuration.q, box_system.q0)


def test_distances_are_the_coal_results_of_this_update():
    system = rm.arms_and_box(2)
    rm.add_collision_pairs(system.geometry_model, rm.BOX_SYSTEM_PAIRS)
    rng = np.random.default_rng(5)
    q = rm.random_configuration(system.model, rng)
    configuration = hqp.Configuration(system.model, q, geometry_model=system.geometry_model)
    first = configuration.distances
    np.testing.assert_array_equal(first, [r.min_distance for r in configuration.distance_results])
    configuration.update(rm.random_configuration(system.model, rng))
    second = configuration.distances
    np.testing.assert_array_equal(second, [r.min_distance for r in configuration.distance_results])
    assert not np.allclose(first, second)


def _results_of(results, pairs):
    """The bits of the results ``pairs``: distance, witness points and normal."""
    return [(results[k].min_distance, *results[k].getNearestPoint1(),
             *results[k].getNearestPoint2(), *results[k].normal) for k in pairs]


def test_deferred_distances_are_computed_on_request_once_per_update(monkeypatch):
    """The pairs asked for every update are the eager configuration's, bit for bit."""
    system = rm.arms_and_box(2)
    rm.add_collision_pairs(system.geometry_model, rm.BOX_SYSTEM_PAIRS)
    model, geometry = system.model, system.geometry_model
    count = len(geometry.collisionPairs)
    eager = hqp.Configuration(model, system.q0, geometry_model=geometry)
    deferred = hqp.Configuration(model, system.q0, geometry_model=geometry)
    deferred.defer_distances()
    assert deferred.distances_deferred and not eager.distances_deferred
    calls, every = [], []
    compute, compute_every = pin.computeDistance, pin.computeDistances
    monkeypatch.setattr(pin, "computeDistance", lambda m, d, k: calls.append(k) or compute(m, d, k))

    def computed_every(model, data):  # the pairs pinocchio's loop runs: the others
        every.append(np.flatnonzero(list(data.activeCollisionPairs)).tolist())
        return compute_every(model, data)

    monkeypatch.setattr(pin, "computeDistances", computed_every)
    asked = np.array([0, 2, count - 1], dtype=np.intp)
    rng = np.random.default_rng(11)
    q = system.q0
    for step in range(6):  # a continuous path: the warm starts of the pairs asked agree
        q = pin.integrate(model, q, 0.05 * rng.standard_normal(model.nv))
        eager.update(q)
        deferred.update(q)
        calls.clear()
        results = deferred.compute_distances_of(asked)
        deferred.compute_distances_of(asked[:2])  # asked again: not computed again
        assert calls == asked.tolist()
        assert _results_of(results, asked) == _results_of(eager.distance_results, asked)
        if step % 2:  # reading every distance computes the others, each once
            every.clear()
            distances = deferred.distances
            assert sorted(calls + every[0]) == list(range(count)) and len(every) == 1
            assert all(deferred.geometry_data.activeCollisionPairs)  # switched on again
            np.testing.assert_allclose(distances, eager.distances, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(distances[asked], eager.distances[asked])
            deferred.compute_distances_of(asked)
            assert len(deferred.distance_results) == count  # read again: nothing pending
            assert len(calls) == asked.size and len(every) == 1
    deferred.defer_distances(False)  # back to computing every pair at each update
    deferred.update(q)
    assert not deferred.distances_deferred
    np.testing.assert_allclose(deferred.distances, eager.distances, rtol=0, atol=1e-12)


def test_defer_distances_needs_geometry(box_system):
    with pytest.raises(hqp.ConfigurationError, match="defer_distances"):
        hqp.Configuration(box_system.model).defer_distances()


def test_deferred_distances_keep_the_chosen_pairs():
    """Pairs the configuration does not compute stay so (NaN), asked for or not."""
    system = rm.arms_and_box(2)
    rm.add_collision_pairs(system.geometry_model, rm.BOX_SYSTEM_PAIRS)
    model, geometry = system.model, system.geometry_model
    chosen = [0, 2]
    eager = hqp.Configuration(model, system.q0, geometry_model=geometry, collision_pairs=chosen)
    deferred = hqp.Configuration(model, system.q0, geometry_model=geometry,
                                 collision_pairs=chosen)
    deferred.defer_distances()
    q = pin.integrate(model, system.q0, 0.1 * np.ones(model.nv))
    eager.update(q)
    deferred.update(q)
    deferred.compute_distances_of(np.array([1, 2], dtype=np.intp))  # 1 is not computed
    np.testing.assert_array_equal(deferred.computed_pairs, eager.computed_pairs)
    np.testing.assert_array_equal(list(deferred.geometry_data.activeCollisionPairs),
                                  eager.computed_pairs)
    np.testing.assert_array_equal(deferred.distances, eager.distances)  # NaN where not chosen
    assert np.isnan(deferred.distances[1])
