"""The packaged PA10-7C against the published numbers (shared/notes/pa10.md)."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

import coop
from coop.model.pa10 import cylinders_to_capsules, load_pa10, pa10_urdf_path

G = 9.81
# pa10.md section 5: (joint, origin z [m], axis, limit [rad], velocity [rad/s], effort [N m])
TABLE = [
    ("S1", 0.200, 2, 3.0892, 1.0, 158.0),
    ("S2", 0.117, 1, 1.6406, 1.0, 158.0),
    ("S3", 0.317, 2, 3.0369, 2.0, 68.0),
    ("E1", 0.133, 1, 2.3911, 2.0, 68.0),
    ("E2", 0.285, 2, 4.4506, 6.283, 17.0),
    ("W1", 0.195, 1, 2.8798, 6.283, 17.0),
    ("W2", 0.000, 2, 4.4506, 6.283, 17.0),
]
# MHI link masses [kg] and CoM distance along the arm from the S2 axis [m] (7C lengths:
# S2-E1 0.450, E1-W1 0.480, W1-flange 0.070), plus our 0.10 kg probe centred 0.05 m past
# the flange.
LINKS_BEYOND_S2 = [
    (8.41, 0.063),
    (3.51, 0.450 - 0.089),
    (4.31, 0.450 + 0.046),
    (3.45, 0.930 - 0.165),
    (1.46, 0.930 - 0.030),
    (0.24, 0.930 + 0.041),
    (0.10, 1.000 + 0.050),
]
L1_MASS = 9.78


@pytest.fixture(scope="module")
def pa10() -> tuple[pin.Model, pin.GeometryModel]:
    return load_pa10()


def test_joints_limits_and_kinematics_match_the_table(pa10):
    model, _ = pa10
    assert (model.nq, model.nv) == (7, 7)
    assert tuple(model.names)[1:] == coop.PA10_JOINTS
    for name, z, axis, limit, velocity, effort in TABLE:
        j = model.getJointId(name)
        placement = model.jointPlacements[j]
        np.testing.assert_allclose(placement.translation, [0.0, 0.0, z], atol=1e-12)
        np.testing.assert_allclose(placement.rotation, np.eye(3), atol=1e-12)
        assert model.joints[j].shortname() == "JointModelR" + "XYZ"[axis]
        i = model.joints[j].idx_q
        assert model.upperPositionLimit[i] == pytest.approx(limit)
        assert model.lowerPositionLimit[i] == pytest.approx(-limit)
        assert model.velocityLimit[i] == pytest.approx(velocity)
        assert model.effortLimit[i] == pytest.approx(effort)


def test_tip_is_on_the_arm_axis_at_the_published_lengths(pa10):
    model, _ = pa10
    data = model.createData()
    tip = model.getFrameId("tip")
    flange = model.getFrameId("flange")
    pin.framesForwardKinematics(model, data, np.zeros(7))
    # straight up: base 0.317 to S2, 0.450, 0.480, 0.070 to the flange, probe 0.10
    np.testing.assert_allclose(data.oMf[flange].translation, [0, 0, 1.317], atol=1e-12)
    np.testing.assert_allclose(data.oMf[tip].translation, [0, 0, 1.417], atol=1e-12)
    q = np.zeros(7)
    q[1] = np.pi / 2  # S2 pitches the arm horizontal, along +x
    pin.framesForwardKinematics(model, data, q)
    np.testing.assert_allclose(data.oMf[tip].translation, [1.1, 0, 0.317], atol=1e-12)


def test_total_moving_mass_is_about_31_kg(pa10):
    model, _ = pa10
    mass = sum(model.inertias[j].mass for j in range(1, model.njoints))
    published = L1_MASS + sum(m for m, _ in LINKS_BEYOND_S2)
    assert mass == pytest.approx(published, abs=1e-9)
    assert mass == pytest.approx(31.0, rel=0.02)


def test_static_gravity_torque_at_s2_horizontal_is_about_80_nm(pa10):
    model, _ = pa10
    data = model.createData()
    q = np.zeros(7)
    q[1] = np.pi / 2
    tau = pin.rnea(model, data, q, np.zeros(7), np.zeros(7))
    # Closed form from the published masses and CoMs; the holding torque about +y is negative.
    expected = -G * sum(m * d for m, d in LINKS_BEYOND_S2)
    assert tau[1] == pytest.approx(expected, rel=1e-9)
    assert abs(tau[1]) == pytest.approx(80.0, rel=0.10)
    # E1 carries everything beyond the elbow; both torques are within the effort limits.
    expected_e1 = -G * sum(m * (d - 0.450) for m, d in LINKS_BEYOND_S2[2:])
    assert tau[3] == pytest.approx(expected_e1, rel=1e-9)
    assert np.all(np.abs(tau) <= model.effortLimit)


def test_inertias_are_physically_valid(pa10):
    model, _ = pa10
    for j in range(1, model.njoints):
        eig = np.linalg.eigvalsh(model.inertias[j].inertia)
        assert eig.min() > 0
        assert eig.sum() - 2 * eig.max() >= -1e-12  # triangle inequality


def test_armature_is_the_published_rotor_inertia():
    model, _ = load_pa10()
    np.testing.assert_array_equal(model.armature, coop.PA10_ARMATURE)
    bare, _ = load_pa10(armature=False)
    np.testing.assert_array_equal(bare.armature, np.zeros(7))
    data, bare_data = model.createData(), bare.createData()
    q = np.linspace(-1, 1, 7)
    inertia = pin.crba(model, data, q) - pin.crba(bare, bare_data, q)
    np.testing.assert_allclose(inertia, np.diag(coop.PA10_ARMATURE), atol=1e-12)


def test_collision_model_is_capsules_and_the_probe_ends_at_the_tip(pa10):
    model, geometry = pa10
    assert geometry.ngeoms == 9
    assert all(isinstance(obj.geometry, coal.Capsule) for obj in geometry.geometryObjects)
    probe = geometry.geometryObjects[geometry.getGeometryId("probe_0")]
    data = model.createData()
    geometry_data = pin.GeometryData(geometry)
    q = np.array([0.3, -0.7, 0.2, 1.1, -0.4, 0.9, 0.5])
    pin.framesForwardKinematics(model, data, q)
    pin.updateGeometryPlacements(model, data, geometry, geometry_data)
    tip = data.oMf[model.getFrameId("tip")].translation
    placement = geometry_data.oMg[geometry.getGeometryId("probe_0")]
    result = coal.DistanceResult()
    point = coal.Sphere(1e-9)
    distance = coal.distance(
        probe.geometry,
        coal.Transform3s(placement.rotation, placement.translation),
        point,
        coal.Transform3s(np.eye(3), tip),
        coal.DistanceRequest(),
        result,
    )
    assert abs(distance) < 1e-8  # the probe's surface passes through the tip


def test_cylinders_become_capsules_of_the_same_segment():
    model = pin.Model()
    geometry = pin.GeometryModel()
    geometry.addGeometryObject(
        pin.GeometryObject("c", 0, 0, pin.SE3.Identity(), coal.Cylinder(0.1, 0.4))
    )
    converted = cylinders_to_capsules(geometry).geometryObjects[0].geometry
    assert isinstance(converted, coal.Capsule)
    assert (converted.radius, converted.halfLength) == pytest.approx((0.1, 0.2))
    assert model.nq == 0


def test_missing_urdf_raises_a_named_error(tmp_path):
    missing = tmp_path / "nope.urdf"
    with pytest.raises(coop.ModelLoadError, match="nope.urdf") as info:
        load_pa10(missing)
    assert isinstance(info.value, coop.CoopError)


def test_unparsable_urdf_raises(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'/></robot>")
    with pytest.raises(coop.ModelLoadError, match="bad.urdf"):
        load_pa10(bad)


def test_packaged_urdf_says_the_inertias_are_estimates():
    text = pa10_urdf_path().read_text()
    assert "INERTIA TENSORS ARE ESTIMATES" in text
