"""ForceMotionGroup (the closed loop's controllers in a few calls) against the loop over the
controllers' own torque_into, bit for bit: torques, memories and errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import coop.control.force_motion as fmc
from coop import ControllerError, ForceMotionController, ForceMotionState
from coop.control.force_motion_group import ForceMotionGroup

DT = 1e-3
EXACT_SIGN = {"sgn_width_q": 0.0, "sgn_width_r": 0.0}
ALL_EXACT = {"sgn_width_q": 0.0, "sgn_width_f": 0.0, "sgn_width_r": 0.0}


def _inputs(rng, scenario, J, scale=1.0):
    system = scenario.system
    return [
        scenario.q0 + 0.01 * rng.normal(size=system.nq),
        scale * rng.normal(size=system.nv),
        10 * rng.normal(size=system.n_contact_rows),
        scenario.q0 + 0.01 * rng.normal(size=system.nq),
        scale * rng.normal(size=system.nv),
        10 * rng.normal(size=system.n_contact_rows),
        J + 0.01 * rng.normal(size=J.shape),
    ]


def _random_state(rng, n, r):
    return ForceMotionState(
        anchored=True,
        elapsed=0.037,
        xi_q0=rng.normal(size=n),
        xi_f0=rng.normal(size=r),
        sgn_a_integral=rng.normal(size=n),
        force_error_integral=rng.normal(size=r),
        sgn_b_integral=rng.normal(size=r),
        p_error_integral=rng.normal(size=r) * 0.01,
        sgn_c_integral=rng.normal(size=r),
    )


def _pair(system, gains):
    """The group's controllers and the reference's (stepped one by one)."""
    arms = range(len(system.arms))
    return (
        [ForceMotionController.for_arm(system, k, gains) for k in arms],
        [ForceMotionController.for_arm(system, k, gains) for k in arms],
    )


def _same_memories(grouped, stepped):
    for a, b in zip(grouped, stepped, strict=True):
        for x, y in zip(a.state, b.state, strict=True):
            assert np.array_equal(x, y)


@pytest.mark.parametrize("options", [{}, EXACT_SIGN, ALL_EXACT])
@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_the_group_is_each_controllers_torque_into(name, options, request, monkeypatch):
    """Random whole-system inputs with resets, prior force integrals, restored memories and
    new gains: the same tau (every entry) and memories as the loop over torque_into, and the
    group never falls back to a controller's own torque_into on the compiled path."""
    scenario = request.getfixturevalue(name)
    system = scenario.system
    rng = np.random.default_rng(len(name) + 3 * len(options))
    J = system.contact_jacobian(system.configuration(scenario.q0, geometry=False))
    gains = dataclasses.replace(scenario.controller_gains, **options)
    grouped, stepped = _pair(system, gains)
    group = ForceMotionGroup()
    calls = []
    own = fmc.ForceMotionController.torque_into
    monkeypatch.setattr(
        fmc.ForceMotionController,
        "torque_into",
        lambda self, *a: calls.append(self) or own(self, *a),
    )
    for k in range(150):
        if k % 41 == 20:
            for arm, (a, b) in enumerate(zip(grouped, stepped, strict=True)):
                prior = rng.normal(size=a.n_rows) if (k + arm) % 2 else None
                a.reset(prior)
                b.reset(prior)
        if k == 70:
            for a, b in zip(grouped, stepped, strict=True):
                state = _random_state(rng, a.n_joints, a.n_rows)
                a.set_state(state)
                b.set_state(state)
        if k == 100:  # new gains: the group's buffers are rebuilt
            new = dataclasses.replace(gains, eta=2.0 * gains.eta)
            grouped[1].gains = stepped[1].gains = new
        inputs = _inputs(rng, scenario, J)
        tau, expected = np.full(system.nv, 7.0), np.full(system.nv, 7.0)
        before = len(calls)
        group.torques_into(grouped, tau, *inputs, DT)
        assert len(calls) == before, k
        for controller in stepped:
            controller.torque_into(expected, *inputs, DT)
        assert np.array_equal(tau, expected), k
        _same_memories(grouped, stepped)


def test_the_group_leaves_other_cases_to_the_controllers(three_pa10, wall):
    """A strided J_Phi, a dt that is not a float and a system with a one-row arm run each
    controller's own torque_into: the same torques and memories."""
    for scenario in (three_pa10, wall):
        system = scenario.system
        rng = np.random.default_rng(5)
        J = system.contact_jacobian(system.configuration(scenario.q0, geometry=False))
        grouped, stepped = _pair(system, scenario.controller_gains)
        group = ForceMotionGroup()
        for k in range(6):
            inputs = _inputs(rng, scenario, J)
            if k % 3 == 1:
                inputs[-1] = np.asfortranarray(inputs[-1])
            dt = np.float64(DT) if k % 3 == 2 else DT
            tau, expected = np.zeros(system.nv), np.zeros(system.nv)
            group.torques_into(grouped, tau, *inputs, dt)
            for controller in stepped:
                controller.torque_into(expected, *inputs, dt)
            assert np.array_equal(tau, expected)
            _same_memories(grouped, stepped)


def test_an_arm_that_raises_stops_the_group_where_the_loop_stops(three_pa10):
    """An overflow in the second arm's desired forces: the first arm has stepped, the second and
    third have not, tau holds the first arm's torques only, as with the loop; a misshaped
    input raises before any arm steps, naming the first arm; NaN names the bad input."""
    system = three_pa10.system
    rng = np.random.default_rng(9)
    J = system.contact_jacobian(system.configuration(three_pa10.q0, geometry=False))
    grouped, stepped = _pair(system, three_pa10.controller_gains)
    group = ForceMotionGroup()
    inputs = _inputs(rng, three_pa10, J)
    group.torques_into(grouped, np.zeros(system.nv), *inputs, DT)
    for controller in stepped:
        controller.torque_into(np.zeros(system.nv), *inputs, DT)
    inputs = _inputs(rng, three_pa10, J)
    rows = grouped[1].channel.row_index  # read by the second arm only
    inputs[5][rows] *= 1e300
    inputs[6][rows] *= 1e10
    tau, expected = np.zeros(system.nv), np.zeros(system.nv)
    with pytest.raises(ControllerError, match="overflowed") as raised:
        group.torques_into(grouped, tau, *inputs, DT)
    with pytest.raises(ControllerError, match="overflowed") as expected_error:
        for controller in stepped:
            controller.torque_into(expected, *inputs, DT)
    assert str(raised.value) == str(expected_error.value)
    assert np.array_equal(tau, expected) and tau[grouped[0].channel.v_index].any()
    assert not tau[grouped[1].channel.v_index].any()
    _same_memories(grouped, stepped)
    kept = [c.state for c in grouped]
    inputs = _inputs(rng, three_pa10, J)
    with pytest.raises(ControllerError, match=grouped[0].name + ".*shape"):
        group.torques_into(grouped, tau, inputs[0], inputs[1][:-1], *inputs[2:], DT)
    inputs[1][0] = np.nan
    with pytest.raises(ControllerError, match="measured.v contains NaN"):
        group.torques_into(grouped, tau, *inputs, DT)
    for controller, state in zip(grouped, kept, strict=True):
        for x, y in zip(controller.state, state, strict=True):
            assert np.array_equal(x, y)


def test_the_group_follows_a_replaced_controller(three_pa10):
    """A controller replaced in the list (its memory elsewhere) is read afresh: the group's
    torques are the new list's loop's."""
    system = three_pa10.system
    rng = np.random.default_rng(11)
    J = system.contact_jacobian(system.configuration(three_pa10.q0, geometry=False))
    grouped, stepped = _pair(system, three_pa10.controller_gains)
    group = ForceMotionGroup()
    for k in range(8):
        if k == 4:
            grouped[2] = ForceMotionController.for_arm(system, 2, three_pa10.controller_gains)
            stepped[2] = ForceMotionController.for_arm(system, 2, three_pa10.controller_gains)
        inputs = _inputs(rng, three_pa10, J)
        tau, expected = np.zeros(system.nv), np.zeros(system.nv)
        group.torques_into(grouped, tau, *inputs, DT)
        for controller in stepped:
            controller.torque_into(expected, *inputs, DT)
        assert np.array_equal(tau, expected)
        _same_memories(grouped, stepped)
