"""Issue 9's acceptance runs: whole motions of Algorithm 2 on the MuJoCo plant (slow).

Run with ``pytest -m slow tests/test_real_contacts_acceptance.py`` (a few minutes each). The
short versions are in tests/test_planner_plants.py.
"""

from __future__ import annotations

import numpy as np
import pytest

import coop

GOAL = (0.005, np.deg2rad(2.0))


@pytest.mark.slow
def test_bilateral_mujoco_plant_ends_where_the_own_plant_does(three_pa10):
    system = three_pa10.system
    own = coop.IterativePlanner(three_pa10).run()
    mujoco = coop.IterativePlanner(three_pa10, coop.PlannerSettings(plant="mujoco")).run()
    assert own.extras["converged"] and mujoco.extras["converged"]
    end_own = system.object_placement(own.q[-1]).translation
    end_mujoco = system.object_placement(mujoco.q[-1]).translation
    assert np.linalg.norm(end_own - end_mujoco) <= 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("name", ["three_pa10", "two_panda"])
def test_algorithm_2_holds_real_frictional_contacts(name, request):
    scenario = request.getfixturevalue(name)
    settings = coop.PlannerSettings(plant="mujoco", contacts="friction", friction_coefficient=0.8)
    trajectory = coop.IterativePlanner(scenario, settings).run()
    metrics = coop.compute_metrics(trajectory, goal_tolerance=GOAL)
    assert metrics.converged
    assert metrics.separation_steps == 0
    assert metrics.cone_violation_steps == 0
    assert metrics.max_slip_m <= 0.002
    assert metrics.collision_steps == 0
