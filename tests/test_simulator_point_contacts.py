"""The plant's point contacts in one kernel call: the contact tasks' Phi and drift bit for bit."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import hqp
from coop import Simulator
from coop.dynamics._point_contacts import PointContactTerms, storage_view


def random_point_contacts(model: pin.Model, rng: np.random.Generator, count: int) -> list:
    """Point contacts between random pairs of the model's frames (joint frames, tips, object)."""
    names = [frame.name for frame in model.frames]
    pairs = [rng.choice(np.arange(1, model.nframes), 2, replace=False) for _ in range(count)]
    return [hqp.ContactTask(model, names[a], names[b], "point") for a, b in pairs]


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_the_kernel_is_the_tasks_phi_and_drift_bit_for_bit(name, request):
    """On random states and random frame pairs (every frame of both arms' models, moving or
    not), the kernel's Phi and drift are compute_error's and compute_drift's, concatenated:
    pinocchio's arithmetic in its order (a different summation order fails here)."""
    scenario = request.getfixturevalue(name)
    model = scenario.system.model
    rng = np.random.default_rng(11)
    contacts = random_point_contacts(model, rng, 16)
    if all(c.kind == "point" for c in scenario.system.contact_tasks):
        contacts += list(scenario.system.contact_tasks)
    terms = PointContactTerms.of(model, contacts)
    assert terms is not None
    configuration = scenario.system.configuration(scenario.q0, np.zeros(model.nv))
    for _ in range(100):
        q = pin.integrate(model, scenario.q0, 0.5 * rng.normal(size=model.nv))
        configuration.update(q, 3.0 * rng.normal(size=model.nv))
        phi, drift = terms(configuration)
        assert same_bits(phi, np.concatenate([c.compute_error(configuration) for c in contacts]))
        assert same_bits(drift, np.concatenate([c.compute_drift(configuration) for c in contacts]))


def test_the_simulators_steps_are_the_tasks_steps(three_pa10):
    """A run of steps with the kernel and one with the tasks' methods (the reference) give the
    same states, forces and contact terms, bit for bit; with and without a given J_Phi, from
    the caller's kinematics and with RK4's stages."""
    system = three_pa10.system
    rng = np.random.default_rng(12)
    for integrator in ("semi_implicit_euler", "rk4"):
        fast = Simulator.for_system(system, integrator=integrator)
        reference = Simulator.for_system(system, integrator=integrator)
        assert fast._point_terms is not None
        reference._point_terms = None
        q, v = three_pa10.q0, np.zeros(system.nv)
        for k in range(6):
            tau = np.zeros(system.nv)
            tau[system.actuated_v] = rng.normal(scale=20.0, size=system.actuated_v.size)
            kinematics = system.configuration(q, v, geometry=False)
            J = system.contact_jacobian(kinematics)
            if k % 3 == 0:
                steps = [s.step(q, v, tau, 1e-3) for s in (fast, reference)]
            elif k % 3 == 1:
                steps = [s.step(q, v, tau, 1e-3, contact_jacobian=J) for s in (fast, reference)]
            else:
                steps = [s.step_from(kinematics, tau, 1e-3) for s in (fast, reference)]
            got, expected = steps
            for field in ("q", "v", "qddot", "lam", "lam_mean"):
                assert same_bits(getattr(got, field), getattr(expected, field)), field
            for field in ("phi", "drift", "jacobian", "baumgarte"):
                assert same_bits(getattr(got.dynamics, field), getattr(expected.dynamics, field))
            q, v = got.q, got.v


def test_where_the_kernel_does_not_apply_the_tasks_compute(two_panda, three_pa10):
    """Other kinds, tasks built on another model object, no contacts: None (the tasks'
    path); a configuration without velocity or of another model: None (the tasks raise)."""
    model = three_pa10.system.model
    assert PointContactTerms.of(two_panda.system.model, two_panda.system.contact_tasks) is None
    assert Simulator.for_system(two_panda.system)._point_terms is None
    assert PointContactTerms.of(model, ()) is None
    copy = pin.Model(model)
    assert PointContactTerms.of(copy, three_pa10.system.contact_tasks) is None
    mixed = [*three_pa10.system.contact_tasks]
    mixed[0] = hqp.ContactTask(model, mixed[0].frame_a, mixed[0].frame_b, "frictionless")
    assert PointContactTerms.of(model, mixed) is None
    terms = PointContactTerms.of(model, three_pa10.system.contact_tasks)
    assert terms(hqp.Configuration(model, three_pa10.q0)) is None
    assert terms(hqp.Configuration(copy, three_pa10.q0, np.zeros(model.nv))) is None
    assert storage_view([model.frames[0].placement] * 3, 12, None) is None


def test_the_views_follow_the_data_as_pinocchio_refreshes_it(three_pa10):
    """A view of data.oMi or data.v reads every element's doubles, and still does after an
    update moves them (the storage is viewed, not copied)."""
    model = three_pa10.system.model
    configuration = hqp.Configuration(model, three_pa10.q0, np.ones(model.nv))
    data = configuration.data

    def se3(placement):
        rotation = placement.rotation
        return rotation, np.concatenate([rotation.ravel(order="F"), placement.translation])

    placements = storage_view(data.oMi, 12, se3)
    velocities = storage_view(data.v, 6, lambda motion: (motion.linear, motion.vector))
    assert placements is not None and velocities is not None
    assert not placements.flags.writeable
    rng = np.random.default_rng(13)
    configuration.update(
        pin.integrate(model, three_pa10.q0, rng.normal(size=model.nv)), rng.normal(size=model.nv)
    )
    for j in range(model.njoints):
        assert np.array_equal(placements[j, :9], data.oMi[j].rotation.ravel(order="F"))
        assert np.array_equal(placements[j, 9:], data.oMi[j].translation)
        assert np.array_equal(velocities[j], data.v[j].vector)
