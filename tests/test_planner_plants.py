"""Both planners on the plant the settings name: the own Eq. 12 or MuJoCo (issue 9).

The short runs are in the default suite; the acceptance runs of issue 9 (whole motions) are
marked slow.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import coop
from coop.planning.closed_loop import make_plant
from coop.planning.force_reference import GraspForceReference, SqueezeReference

FRICTION = {"plant": "mujoco", "contacts": "friction", "friction_coefficient": 0.8}


def test_the_settings_choose_the_plant_and_the_contacts_defaults(three_pa10):
    own = coop.PlannerSettings().resolved(three_pa10)
    assert isinstance(make_plant(three_pa10, own), coop.Simulator)
    assert own.force_reference == "squeeze" and own.lock_tilt is False
    assert isinstance(coop.PlanningStack(three_pa10, own).forces, SqueezeReference)
    bilateral = coop.PlannerSettings(plant="mujoco").resolved(three_pa10)
    plant = make_plant(three_pa10, bilateral)
    assert isinstance(plant, coop.MujocoPlant)
    assert [c.model for c in plant.mujoco_model.contacts] == ["connect"] * 3
    friction = coop.PlannerSettings(**FRICTION).resolved(three_pa10)
    assert friction.force_reference == "grasp_optimization" and friction.lock_tilt is True
    assert friction.grasp_design.mu_design == pytest.approx(0.5)
    plant = make_plant(three_pa10, friction)
    assert [c.model for c in plant.mujoco_model.contacts] == ["contact"] * 3
    assert plant.options.friction_coefficient == 0.8
    assert isinstance(coop.PlanningStack(three_pa10, friction).forces, GraspForceReference)


@pytest.mark.parametrize(
    "options, match",
    [
        ({"plant": "bullet"}, "plant='bullet' is not one of"),
        ({"contacts": "soft"}, "contacts='soft' is not one of"),
        ({"contacts": "friction"}, "contacts='friction' needs plant='mujoco'"),
        ({"plant": "mujoco", "integrator": "rk4"}, "MuJoCo's semi-implicit Euler"),
        ({"friction_coefficient": 0.0}, "friction_coefficient must be finite and > 0"),
        ({"friction_coefficient": -0.3}, "friction_coefficient must be finite and > 0"),
        ({"friction_coefficient": float("nan")}, "friction_coefficient must be finite"),
        ({"friction_coefficient": float("inf")}, "friction_coefficient must be finite"),
        ({"force_reference": "fixed"}, "force_reference='fixed' is not one of"),
        ({"grasp_forces": coop.GraspForceSettings(mu_design=0.8)},
         r"mu_design=0.8 must be below the surfaces' friction coefficient mu=0.8"),
        ({"grasp_forces": "tight"}, "grasp_forces must be a coop.GraspForceSettings"),
        ({"lock_tilt": 1}, "lock_tilt must be True, False or None"),
        ({"mujoco": {"cone": "elliptic"}}, "mujoco must be a coop.MujocoOptions"),
    ],
)
def test_bad_plant_settings_are_refused(options, match):
    with pytest.raises(coop.PlannerError, match=match):
        coop.PlannerSettings(**options)


def test_the_grasp_optimisation_needs_an_object(wall):
    settings = coop.PlannerSettings(force_reference="grasp_optimization")
    with pytest.raises(coop.PlannerError, match="balances an object; scenario 'pa10_wall'"):
        settings.resolved(wall)


def test_an_infeasible_grasp_names_the_contact_and_the_cone(three_pa10):
    """With normal forces capped at 20 N and mu_design 0.1 the side contacts cannot carry the
    3 kg box: the run stops at its first reference with the binding contact and its cone."""
    design = coop.GraspForceSettings(mu_design=0.1, f_min=2.0, f_max=20.0)
    planner = coop.IterativePlanner(three_pa10, coop.PlannerSettings(**FRICTION,
                                                                      grasp_forces=design))
    with pytest.raises(coop.InfeasibleGraspError) as caught:
        planner.run()
    error = caught.value
    assert error.contact in ("contact1", "contact2")
    assert "pyramid of 8 edges, mu_design 0.1, f_min 2 N, f_max 20 N" in str(error)


def short_run(scenario, **options):
    settings = coop.PlannerSettings(max_iterations=80, hold_time=0.05, **options)
    planner = coop.IterativePlanner(scenario, settings)
    return planner, planner.run()


def test_short_frictional_run_keeps_every_contact_in_its_cone(three_pa10):
    """Algorithm 2 on MuJoCo's frictional tips (mu 0.8): the plant's forces push, inside the
    real cone; the references balance the object with its inertial wrench (pinocchio's RNEA
    at the recorded state and the commanded acceleration) inside the design cone."""
    planner, trajectory = short_run(three_pa10, **FRICTION)
    assert isinstance(planner.loop.plant, coop.MujocoPlant)
    metrics = coop.compute_metrics(trajectory)
    assert metrics.iterations == 80
    assert metrics.separation_steps == 0 and metrics.cone_violation_steps == 0
    assert metrics.min_cone_margin_N > 0.5
    assert metrics.max_slip_m < 2e-4 and metrics.slip_distance_m < 2e-4
    assert trajectory.friction_coefficient == 0.8
    system = three_pa10.system
    data = system.model.createData()
    design = planner.settings.grasp_design
    previous = np.zeros(6)
    for k in range(trajectory.iterations):
        q, v = trajectory.q[k], trajectory.v[k]
        configuration = system.configuration(q, geometry=False)
        commanded = trajectory.v_d[k][system.object_v]
        a = np.zeros(system.nv)
        a[system.object_v] = (commanded - previous) / trajectory.dt
        previous = commanded
        wrench = pin.rnea(system.model, data, q, v, a)[system.object_v]
        grasp = coop.grasp_matrix(system, configuration)
        lam_d = trajectory.lam_d[k]
        np.testing.assert_allclose(grasp @ lam_d, wrench, atol=1e-6)
        maps = coop.contact_force_maps(system, configuration)
        normal = maps.normal @ lam_d
        tangential = np.linalg.norm(maps.tangent @ lam_d, axis=1)
        assert np.all(normal >= design.f_min - 1e-6)
        assert np.all(tangential <= design.mu_design * normal + 1e-6)


def test_short_bilateral_mujoco_run_follows_the_own_plant(three_pa10):
    """MuJoCo's connect equalities are Eq. 12's contacts: the same short run on both plants
    moves the object the same way, to MuJoCo's constraint softness."""
    _, own = short_run(three_pa10)
    _, mujoco = short_run(three_pa10, plant="mujoco")
    system = three_pa10.system
    moved = np.linalg.norm(
        system.object_placement(own.q[-1]).translation
        - system.object_placement(own.q[0]).translation
    )
    difference = np.linalg.norm(
        system.object_placement(own.q[-1]).translation
        - system.object_placement(mujoco.q[-1]).translation
    )
    assert moved > 1e-3 and difference < 1e-3 * moved
    np.testing.assert_allclose(mujoco.lam[:-1], own.lam[:-1], atol=0.05)


def test_short_two_stage_run_on_the_frictional_plant(two_panda):
    """The two-stage plan executed open loop on MuJoCo (welds): the record carries the
    plant's readings and the cone figures."""
    settings = coop.PlannerSettings(max_iterations=60, hold_time=0.05, **FRICTION)
    result = coop.TwoStagePlanner(two_panda, settings, budget_factor=1).run()
    trajectory = result.trajectory
    assert trajectory.iterations > 0
    measured = np.isfinite(trajectory.tangential_force).all(axis=1)
    assert measured.sum() == trajectory.iterations
    metrics = coop.compute_metrics(trajectory)
    assert metrics.separation_steps == 0 and metrics.cone_violation_steps == 0
    assert np.isfinite(metrics.min_cone_margin_N)
