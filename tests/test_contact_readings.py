"""contact_readings (what the own plant's contacts did) against geometry and finite differences."""

from __future__ import annotations

import importlib

import numpy as np
import pinocchio as pin
import pytest

import coop


def offset_in_object(system, contact, q):
    """``R_b^T (p_a - p_b)``: the tip point in the contact frame, which moves with the object."""
    data = system.model.createData()
    pin.framesForwardKinematics(system.model, data, q)
    task = contact.task
    oMb = data.oMf[task.frame_b_id]
    return oMb.rotation.T @ (data.oMf[task.frame_a_id].translation - oMb.translation), oMb


@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_readings_of_the_own_plant(name, request):
    """Away from the contact manifold, with a random velocity and random forces: the forces
    split along the surface normal, the gap and drift of the tip point, and the slip speed as
    the central difference of the tip point seen from the object."""
    scenario = request.getfixturevalue(name)
    system = scenario.system
    rng = np.random.default_rng(4)
    q = pin.integrate(system.model, scenario.q0, rng.normal(scale=0.02, size=system.nv))
    v = rng.normal(scale=0.2, size=system.nv)
    lam = rng.normal(scale=5.0, size=system.n_contact_rows)
    configuration = system.configuration(q, geometry=False)
    readings = coop.contact_readings(system, configuration, v, lam)
    step = 1e-6
    for k, contact in enumerate(system.contacts):
        local, oMb = offset_in_object(system, contact, q)
        n_world = oMb.rotation @ contact.task.normal
        force = lam[contact.rows] if contact.kind == "point" else None
        if force is not None:  # point rows are the world force on the tip
            along = force @ n_world
            assert readings.normal_force[k] == pytest.approx(along, rel=1e-12)
            assert readings.tangential_force[k] == pytest.approx(
                np.linalg.norm(force - along * n_world), rel=1e-12)
        offset = oMb.rotation @ local
        assert readings.gap[k] == pytest.approx(offset @ n_world, abs=1e-15)
        assert readings.tangential_drift[k] == pytest.approx(
            np.linalg.norm(offset - (offset @ n_world) * n_world), rel=1e-9)
        plus, _ = offset_in_object(system, contact, pin.integrate(system.model, q, v * step))
        minus, _ = offset_in_object(system, contact, pin.integrate(system.model, q, -v * step))
        relative = oMb.rotation @ ((plus - minus) / (2 * step))
        expected = np.linalg.norm(relative - (relative @ n_world) * n_world)
        assert readings.slip_speed[k] == pytest.approx(expected, rel=1e-6, abs=1e-9)
    np.testing.assert_array_equal(readings.contact_point_drift, readings.tangential_drift)
    assert readings.in_contact.all()


def test_rigid_readings_are_the_grasp_force_along_the_face(two_panda):
    """A weld's normal force is its force on the fingertip along the face normal
    (hqp.ContactTask.compute_normal_force), the tangential one the rest of that force."""
    system = two_panda.system
    configuration = system.configuration(two_panda.q0, geometry=False)
    lam = np.random.default_rng(1).normal(scale=3.0, size=system.n_contact_rows)
    readings = coop.contact_readings(system, configuration, np.zeros(system.nv), lam)
    data = configuration.data
    for k, contact in enumerate(system.contacts):
        task = contact.task
        oMa, oMb = data.oMf[task.frame_a_id], data.oMf[task.frame_b_id]
        force = oMa.rotation @ (pin.Jlog6(oMb.actInv(oMa)).T @ lam[contact.rows])[:3]
        n_world = oMb.rotation @ task.normal
        assert readings.normal_force[k] == pytest.approx(
            task.compute_normal_force(configuration, lam[contact.rows]), rel=1e-12)
        assert readings.tangential_force[k] == pytest.approx(
            np.linalg.norm(force - (force @ n_world) * n_world), rel=1e-10)
        assert readings.slip_speed[k] == 0.0


def random_geometry(rng, count):
    """Inputs of the geometry kernel: forces, points, unit normals, velocities."""
    normals = rng.standard_normal((count, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return (
        rng.standard_normal((count, 2)) * 10.0,
        rng.standard_normal((count, 3)),
        rng.standard_normal((count, 3)),
        normals,
        rng.standard_normal((count, 3)),
        rng.standard_normal((count, 6)),
    )


@pytest.mark.parametrize("count", [1, 2, 3, 6])
def test_the_geometry_kernel_is_the_numpy_reference_bit_for_bit(count):
    from coop.model._contact_kernel import contact_geometry
    from coop.model.contact_readings import contact_geometry_reference

    rng = np.random.default_rng(count)
    for _ in range(300):
        inputs = random_geometry(rng, count)
        # also on the surface (a zero gap, a drift of rounding size, no tangential force)
        inputs[1][0] = inputs[2][0]
        inputs[0][-1] = 0.0
        for compiled, reference in zip(
            contact_geometry(*inputs), contact_geometry_reference(*inputs), strict=True
        ):
            np.testing.assert_array_equal(compiled, reference)


@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_readings_are_the_numpy_references(name, request):
    """contact_readings through the kernel: the reference formulas at the same state."""
    from coop.model.contact_readings import contact_geometry_reference
    from coop.model.grasp_forces import contact_force_maps

    scenario = request.getfixturevalue(name)
    system = scenario.system
    rng = np.random.default_rng(5)
    q = pin.integrate(system.model, scenario.q0, rng.normal(scale=0.02, size=system.nv))
    v = rng.normal(scale=0.2, size=system.nv)
    lam = rng.normal(scale=10.0, size=system.n_contact_rows)
    configuration = system.configuration(q)
    readings = coop.contact_readings(system, configuration, v, lam)
    maps = contact_force_maps(system, configuration)
    model, data = system.model, configuration.data
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    tasks = [c.task for c in system.contacts]
    expected = contact_geometry_reference(
        maps.tangent @ lam,
        np.array([data.oMf[t.frame_a_id].translation for t in tasks]),
        np.array([data.oMf[t.frame_b_id].translation for t in tasks]),
        maps.normal_world,
        np.array([pin.getFrameJacobian(model, data, t.frame_a_id, lwa)[:3] @ v for t in tasks]),
        np.array([pin.getFrameJacobian(model, data, t.frame_b_id, lwa) @ v for t in tasks]),
    )
    np.testing.assert_array_equal(readings.normal_force, maps.normal @ lam)
    for value, reference in zip(
        (readings.tangential_force, readings.gap, readings.tangential_drift, readings.slip_speed),
        expected, strict=True,
    ):
        np.testing.assert_array_equal(value, reference)
    np.testing.assert_array_equal(readings.contact_point_drift, readings.tangential_drift)


@pytest.mark.parametrize("viewed", [True, False], ids=["oMf-view", "frame-by-frame"])
@pytest.mark.parametrize("name", ["three_pa10", "two_panda", "wall"])
def test_the_reader_is_contact_readings(name, viewed, request, monkeypatch):
    """ContactReader.geometry (the recorder's, buffers reused) gives contact_readings' numbers
    bit for bit at successive states, of one configuration updated in place (its view of
    ``data.oMf`` follows) and of new ones, also when the placements cannot be viewed; no
    result aliases a buffer or an earlier result."""
    module = importlib.import_module("coop.model.contact_readings")  # not the function
    if not viewed:
        monkeypatch.setattr(module, "translations_view", lambda placements: None)
        monkeypatch.setattr(module, "placements_views", lambda placements: None)
    scenario = request.getfixturevalue(name)
    system = scenario.system
    reader = module.ContactReader(system)
    rng = np.random.default_rng(len(name))
    kept = []
    shared = system.configuration(scenario.q0)
    for k in range(6):
        q = pin.integrate(system.model, scenario.q0, rng.normal(scale=0.02, size=system.nv))
        v = rng.normal(scale=0.2, size=system.nv)
        lam = rng.normal(scale=10.0, size=system.n_contact_rows)
        if k % 3:
            configuration = shared
            configuration.update(q)
        else:
            configuration = system.configuration(q)
        geometry = reader.geometry(configuration, v, lam)  # first: nothing read the frames
        expected = coop.contact_readings(system, configuration, v, lam)
        fields = (expected.tangential_force, expected.gap, expected.tangential_drift,
                  expected.slip_speed)
        for value, reference in zip(geometry, fields, strict=True):
            np.testing.assert_array_equal(value, reference)
        kept.append((geometry, [x.copy() for x in geometry]))
    for geometry, copies in kept:  # later calls left earlier results alone
        for value, copy in zip(geometry, copies, strict=True):
            np.testing.assert_array_equal(value, copy)


@pytest.mark.parametrize("name", ["three_pa10", "two_panda", "wall"])
def test_the_readers_kernel_reads_pinocchios_jacobians_and_maps(name, request):
    """The compiled path's inputs: the frame Jacobians (LOCAL_WORLD_ALIGNED, from data.J) are
    pin.getFrameJacobian's, the points data.oMf's, the normals and T contact_force_maps'
    (signed zeros included), at random states far from the grasp; write_rows writes its row
    only."""
    from coop.model.grasp_cones import contact_force_maps_reference

    module = importlib.import_module("coop.model.contact_readings")
    scenario = request.getfixturevalue(name)
    system = scenario.system
    model = system.model
    reader = module.ContactReader(system)
    rng = np.random.default_rng(7)
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    configuration = system.configuration(scenario.q0)
    count = len(system.contacts)
    for _ in range(10):
        q = pin.integrate(model, scenario.q0, rng.normal(scale=0.5, size=system.nv))
        configuration.update(q)
        v = rng.normal(size=system.nv)
        lam = rng.normal(scale=10.0, size=system.n_contact_rows)
        rows = [np.full((3, count), np.nan) for _ in range(5)]
        reader.write_rows(configuration, v, lam, 1, *rows)
        assert reader._views is not None  # the compiled path
        data = configuration.data
        for k, contact in enumerate(system.contacts):
            task = contact.task
            tip = pin.getFrameJacobian(model, data, task.frame_a_id, lwa)[:3]
            surface = pin.getFrameJacobian(model, data, task.frame_b_id, lwa)
            for value, reference in ((reader._tip_jacobians[k], tip),
                                     (reader._surface_jacobians[k], surface)):
                np.testing.assert_array_equal(value, reference)
                np.testing.assert_array_equal(np.signbit(value), np.signbit(reference))
            np.testing.assert_array_equal(
                reader._tip_points[k], data.oMf[task.frame_a_id].translation)
            np.testing.assert_array_equal(
                reader._surface_points[k], data.oMf[task.frame_b_id].translation)
        maps = contact_force_maps_reference(system, configuration)
        np.testing.assert_array_equal(reader._normals, maps.normal_world)
        np.testing.assert_array_equal(reader._tangent, maps.tangent)
        readings = coop.contact_readings(system, configuration, v, lam)
        fields = (readings.tangential_force, readings.gap, readings.tangential_drift,
                  readings.contact_point_drift, readings.slip_speed)
        for out, reference in zip(rows, fields, strict=True):
            np.testing.assert_array_equal(out[1], reference)
            assert np.isnan(out[0]).all() and np.isnan(out[2]).all()


def test_the_geometry_rows_kernel_is_the_numpy_reference_bit_for_bit():
    from coop.model._reader_kernel import geometry_rows
    from coop.model.contact_readings import contact_geometry_reference

    rng = np.random.default_rng(11)
    for count in (1, 3, 6):
        for _ in range(200):
            inputs = random_geometry(rng, count)
            inputs[1][0] = inputs[2][0]  # on the surface, as above
            inputs[0][-1] = 0.0
            rows = [np.full((2, count), np.nan) for _ in range(5)]
            geometry_rows(*inputs, 1, *rows)
            tangential, gap, drift, slip = contact_geometry_reference(*inputs)
            for out, reference in zip(rows, (tangential, gap, drift, drift, slip), strict=True):
                np.testing.assert_array_equal(out[1], reference)
                assert np.isnan(out[0]).all()
