"""The tilt rows of sphere tips (coop.planning.tilt) against finite differences and geometry."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import coop
from coop.planning.tilt import TipTiltTask, tilt_tasks


def test_tilt_is_zero_at_q0_and_its_jacobian_is_exact(three_pa10):
    """At random configurations: J is the derivative of e on the manifold (central
    differences), and e = 0 at q0 itself."""
    system = three_pa10.system
    tasks = tilt_tasks(system, three_pa10.q0, 20.0)
    assert [t.contact.name for t in tasks] == [c.name for c in system.contacts]
    start = system.configuration(three_pa10.q0, geometry=False)
    rng = np.random.default_rng(2)
    for task in tasks:
        np.testing.assert_allclose(task.compute_error(start), 0.0, atol=1e-12)
        q = pin.integrate(system.model, three_pa10.q0, rng.normal(scale=0.3, size=system.nv))
        configuration = system.configuration(q, geometry=False)
        jacobian = task.compute_jacobian(configuration)
        assert jacobian.shape == (2, system.nv)
        step = 1e-7
        numeric = np.zeros_like(jacobian)
        for i in range(system.nv):
            delta = np.zeros(system.nv)
            delta[i] = step
            plus = system.configuration(pin.integrate(system.model, q, delta), geometry=False)
            minus = system.configuration(pin.integrate(system.model, q, -delta), geometry=False)
            numeric[:, i] = (task.compute_error(plus) - task.compute_error(minus)) / (2 * step)
        np.testing.assert_allclose(jacobian, numeric, atol=1e-6)


def turned_tip(system, q0, contact, axis_world, angle):
    """q0 with the tip's last joint turned so that the tip frame rotates about ``axis_world``
    (through the tip) by ``angle``, found by Gauss-Newton on the arm's joints."""
    data = system.model.createData()
    pin.framesForwardKinematics(system.model, data, q0)
    tip = contact.task.frame_a_id
    target = pin.exp3(angle * np.asarray(axis_world)) @ data.oMf[tip].rotation
    arm = system.arms[contact.arm]
    q = np.array(q0)
    for _ in range(50):
        pin.framesForwardKinematics(system.model, data, q)
        error = pin.log3(target @ data.oMf[tip].rotation.T)  # world frame
        if np.linalg.norm(error) < 1e-13:
            return q
        pin.computeJointJacobians(system.model, data, q)
        jacobian = pin.getFrameJacobian(
            system.model, data, tip, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )[3:, arm.v_indices]
        step = np.zeros(system.nv)
        step[arm.v_indices] = np.linalg.lstsq(jacobian, error, rcond=None)[0]
        q = pin.integrate(system.model, q, step)
    raise AssertionError("the tip could not be turned")


def test_spin_about_the_normal_is_free_and_a_tilt_is_measured(three_pa10):
    """Turning a tip about its face's normal leaves the error at zero; about a tangent of
    the face, the error is that angle (the object held still)."""
    system = three_pa10.system
    contact = system.contacts[1]
    task = TipTiltTask(system, contact, three_pa10.q0, 20.0)
    start = system.configuration(three_pa10.q0, geometry=False)
    normal = contact.task.compute_normal_in_world(start)
    tangent = np.cross(normal, [0.0, 0.0, 1.0])
    tangent /= np.linalg.norm(tangent)
    spun = turned_tip(system, three_pa10.q0, contact, normal, 0.3)
    error = task.compute_error(system.configuration(spun, geometry=False))
    np.testing.assert_allclose(error, 0.0, atol=1e-10)
    tilted = turned_tip(system, three_pa10.q0, contact, tangent, 0.2)
    error = task.compute_error(system.configuration(tilted, geometry=False))
    assert np.linalg.norm(error) == pytest.approx(0.2, abs=1e-9)


def test_the_stack_holds_the_tilt_on_friction_only(three_pa10):
    friction = coop.PlannerSettings(plant="mujoco", contacts="friction")
    stack = coop.PlanningStack(three_pa10, friction.resolved(three_pa10))
    assert len(stack.tilts) == 3
    configuration = three_pa10.system.configuration(three_pa10.q0)
    level = stack.build(configuration).levels[0]
    assert level.A.shape[0] == three_pa10.system.n_contact_rows + 6
    bilateral = coop.PlanningStack(three_pa10, coop.PlannerSettings().resolved(three_pa10))
    assert bilateral.tilts == ()
    held = coop.PlannerSettings(lock_tilt=True).resolved(three_pa10)
    assert len(coop.PlanningStack(three_pa10, held).tilts) == 3


def test_rigid_grasps_get_no_tilt_rows(two_panda):
    assert tilt_tasks(two_panda.system, two_panda.q0, 20.0) == ()
