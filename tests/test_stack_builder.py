import numpy as np
import pinocchio as pin
import pytest
import robot_models as rm

import hqp

INEQUALITY_SOLVERS = [s for s in ("proxsuite", "daqp-hierarchical") if s in hqp.available_solvers()]


@pytest.fixture(scope="module")
def box_system() -> rm.RobotSystem:
    system = rm.arms_and_box(2)
    rm.add_collision_pairs(system.geometry_model, rm.BOX_SYSTEM_PAIRS)
    return system


def _paper_stack_tasks(system, dt=0.01):
    """The paper's four levels (Section IV.A) on the two-arm box system."""
    model = system.model
    contacts = [
        hqp.ContactTask(model, tip, contact, normal=normal)
        for tip, contact, normal in zip(system.tips, system.contacts, system.normals, strict=True)
    ]
    limits = hqp.JointLimits(model, dt=dt)
    collisions = hqp.CollisionAvoidance(model, system.geometry_model, influence_distance=0.3)
    goal = hqp.FrameTask(model, "object",
                         target=pin.SE3(np.eye(3), np.array([0.5, 0.0, 0.6])))
    return [contacts, limits, collisions, goal]


def test_levels_hold_each_tasks_rows(box_system):
    configuration = hqp.Configuration(box_system.model, box_system.q0,
                                      geometry_model=box_system.geometry_model)
    levels = _paper_stack_tasks(box_system)
    stack = hqp.build_stack(configuration, levels)
    assert isinstance(stack, hqp.Stack) and stack.n == box_system.model.nv
    assert [level.name for level in stack.levels] == [
        "contact:arm0/panda_hand_tcp-object/contact0+contact:arm1/panda_hand_tcp-object/contact1",
        "joint_limits", "collision_avoidance", "frame:object",
    ]
    contacts = stack.levels[0]
    assert np.array_equal(contacts.A, np.vstack([t.compute_jacobian(configuration)
                                                 for t in levels[0]]))
    assert np.allclose(contacts.b, np.concatenate([-t.gain * t.compute_error(configuration)
                                                   for t in levels[0]]))
    limits = levels[1].compute_rows(configuration)
    assert np.array_equal(stack.levels[1].C, limits.C)
    assert np.array_equal(stack.levels[1].upper, limits.upper)
    assert stack.levels[2].C.shape == (len(rm.BOX_SYSTEM_PAIRS), box_system.model.nv)
    assert stack.levels[3].A.shape == (6, box_system.model.nv)
    assert stack.lb is None and stack.ub is None


def test_names_rows_and_bounds(box_system):
    configuration = hqp.Configuration(box_system.model, box_system.q0)
    nv = box_system.model.nv
    extra = hqp.Equality(np.eye(nv)[:2], np.zeros(2), "custom")
    limits = hqp.JointLimits(box_system.model, dt=0.01)
    lb, ub = limits.compute_bounds(configuration)
    stack = hqp.build_stack(configuration, [extra, [hqp.PostureTask(box_system.model,
                                                                    box_system.q0)]],
                            level_names=["first", "second"], lb=lb, ub=ub)
    assert [level.name for level in stack.levels] == ["first", "second"]
    assert stack.levels[0].tasks == (extra,)
    assert np.array_equal(stack.lb, lb) and np.array_equal(stack.ub, ub)


def test_bad_levels(box_system):
    configuration = hqp.Configuration(box_system.model, box_system.q0)
    posture = hqp.PostureTask(box_system.model, box_system.q0)
    with pytest.raises(hqp.TaskDefinitionError, match="level 1 holds a str"):
        hqp.build_stack(configuration, [posture, ["nope"]])
    with pytest.raises(hqp.TaskDefinitionError, match="level_names has 1 names for 2 levels"):
        hqp.build_stack(configuration, [posture, posture], level_names=["a"])
    narrow = hqp.Equality(np.ones((1, 3)), [0.0], "narrow")
    with pytest.raises(hqp.TaskDefinitionError,
                       match=r"task 'narrow' in level 0 has rows of shape \(1, 3\) but .* nv=20"):
        hqp.build_stack(configuration, [narrow])


@pytest.mark.parametrize("kind", ["frictionless", "point", "rigid"])
@pytest.mark.parametrize("solver", INEQUALITY_SOLVERS)
def test_contacts_at_top_priority_hold_while_the_object_moves(box_system, kind, solver):
    """Closed loop through the box: |Phi| < 1e-6 at every step, the goal still progresses.

    A velocity-level step leaves a second-order contact error ~ |qdot dt|^2 per step;
    at a 1 kHz planner rate with half of Phi corrected per step (gain = 0.5 / dt) it
    stays well below 1e-6.
    """
    model = box_system.model
    dt = 1e-3  # [s]
    q = rm.close_contacts(box_system, kind)
    configuration = hqp.Configuration(model, q)
    contacts = [
        hqp.ContactTask(model, tip, contact, kind=kind, normal=normal, gain=0.5 / dt)
        for tip, contact, normal in zip(box_system.tips, box_system.contacts,
                                        box_system.normals, strict=True)
    ]
    goal = hqp.FrameTask(model, "object", gain=1.0)
    start = configuration.get_transform_frame_to_world("object")
    goal.set_target(pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, 0.2),
                            start.translation + np.array([0.1, 0.0, 0.05])))
    levels = [contacts, hqp.JointLimits(model, dt=dt), goal, hqp.PostureTask(model, q, gain=0.1)]
    initial_error = np.linalg.norm(goal.compute_error(configuration))
    hqp_solver = hqp.make_solver(solver)
    worst = 0.0
    for _ in range(400):
        qdot = hqp_solver.solve(hqp.build_stack(configuration, levels)).x
        configuration.integrate_inplace(qdot, dt)
        worst = max(worst, max(np.abs(c.compute_error(configuration)).max() for c in contacts))
    assert worst < 1e-6
    moved = np.linalg.norm(configuration.get_transform_frame_to_world(goal.frame_id).translation
                           - start.translation)
    assert moved > 0.02  # [m]
    assert np.linalg.norm(goal.compute_error(configuration)) < 0.8 * initial_error


@pytest.mark.parametrize(
    ("system", "contact_rows", "collision_rows"),
    [("three_pa10", 9, 20), ("three_pa10_all_rows", 9, None), ("three_panda", 3, None)],
)
def test_benchmark_stage_builds_the_27_dof_paper_stack(system, contact_rows, collision_rows):
    """The benchmark's systems: nv 27, >= 30 pairs, rows per level, some pairs active."""
    from benchmarks.stack_build_speed import measure_stack_build

    result = measure_stack_build(repeats=3, system=system)
    assert result["nv"] == 27
    assert result["collision_pairs"] >= 30
    rows = result["collision_pairs"] if collision_rows is None else collision_rows
    assert result["rows_per_level"] == [contact_rows, 21, rows, 6]
    assert 0 < result["active_pairs"] < result["collision_pairs"]
    assert result["median_ms"] > 0.0 and result["p95_ms"] >= result["median_ms"]


def test_benchmark_system_starts_in_contact():
    from benchmarks.stack_build_speed import build_levels, build_system

    system = build_system()
    configuration = hqp.Configuration(system["model"], system["q"],
                                      geometry_model=system["geometry_model"])
    contacts = build_levels(system)[0]
    assert max(abs(c.compute_error(configuration)[0]) for c in contacts) < 1e-12
    for contact in contacts:  # each tip sits on the contact point itself, not just its plane
        point = hqp.ContactTask(system["model"], contact.frame_a, contact.frame_b, kind="point")
        assert np.abs(point.compute_error(configuration)).max() < 1e-12


# --- StackBuilder: the fast path against the checked one ---------------------------------


def _assert_same_stack(fast: hqp.Stack, reference: hqp.Stack) -> None:
    """Every field of every level and row block equal to the last bit."""
    import dataclasses

    assert fast.n == reference.n and len(fast.levels) == len(reference.levels)
    for mine, theirs in zip(fast.levels, reference.levels, strict=True):
        for field in dataclasses.fields(hqp.Level):
            a, b = getattr(mine, field.name), getattr(theirs, field.name)
            if isinstance(b, np.ndarray):
                assert a.shape == b.shape and np.array_equal(a, b), field.name
        assert mine.name == theirs.name
        for block, expected in zip(mine.tasks, theirs.tasks, strict=True):
            assert type(block) is type(expected) and block.name == expected.name
            for field in dataclasses.fields(expected):
                value = getattr(expected, field.name)
                if isinstance(value, np.ndarray):
                    assert np.array_equal(getattr(block, field.name), value), field.name
    for bound in ("lb", "ub"):
        a, b = getattr(fast, bound), getattr(reference, bound)
        assert (a is None) == (b is None) and (a is None or np.array_equal(a, b))


@pytest.mark.parametrize("max_rows", [None, 3])
def test_builder_equals_build_stack_at_every_state(box_system, max_rows):
    model = box_system.model
    levels = _paper_stack_tasks(box_system)
    levels[2] = hqp.CollisionAvoidance(model, box_system.geometry_model, influence_distance=0.3,
                                       max_rows=max_rows)
    levels.append([hqp.PostureTask(model, box_system.q0),
                   hqp.Inequality(np.ones((1, model.nv)), [-1.0], [1.0], "ready-made")])
    configuration = hqp.Configuration(model, box_system.q0,
                                      geometry_model=box_system.geometry_model)
    lb, ub = -np.full(model.nv, 3.0), np.full(model.nv, 3.0)
    builder = hqp.StackBuilder(configuration, levels, lb=lb, ub=ub)
    rng = np.random.default_rng(0)
    for _ in range(6):
        configuration.update(rm.random_configuration(model, rng))
        stack = builder.update(configuration)
        assert stack is builder.stack
        _assert_same_stack(stack, hqp.build_stack(configuration, levels, lb=lb, ub=ub))


@pytest.mark.parametrize("kind", ["frictionless", "point", "rigid"])
def test_contact_rows_written_in_place_are_the_checked_rows(box_system, kind):
    """ContactTask.write_rows (products straight into the buffers) against compute_rows."""
    model = box_system.model
    contacts = [
        hqp.ContactTask(model, tip, contact, kind=kind, normal=normal, gain=3.7)
        for tip, contact, normal in zip(
            box_system.tips, box_system.contacts, box_system.normals, strict=True
        )
    ]
    configuration = hqp.Configuration(model, box_system.q0)
    builder = hqp.StackBuilder(configuration, [contacts, hqp.JointLimits(model, 0.01)])
    rng = np.random.default_rng(7)
    for _ in range(5):
        configuration.update(rm.random_configuration(model, rng))
        _assert_same_stack(
            builder.update(configuration),
            hqp.build_stack(configuration, [contacts, hqp.JointLimits(model, 0.01)]),
        )
        for contact in contacts:  # and into fresh (non-contiguous) arrays
            rows = contact.compute_rows(configuration)
            A, b = np.full((rows.m, 2 * model.nv), np.nan)[:, ::2], np.full(2 * rows.m, np.nan)[::2]
            contact.write_rows(configuration, A, b)
            assert np.array_equal(A, rows.A) and np.array_equal(b, rows.b)


@pytest.mark.parametrize("every", [1, 2])  # the joints' positions a run (a slice), or not
def test_joint_limit_bounds_written_in_place_are_the_definition(box_system, every):
    """JointLimits.write_rows (bounds computed into the buffers) against the formula."""
    model = box_system.model
    names = [model.names[j] for j in range(1, model.njoints) if model.nqs[j] == 1][::every]
    limits = hqp.JointLimits(model, 0.01, gain=0.7, joints=names)
    configuration = hqp.Configuration(model, box_system.q0)
    builder = hqp.StackBuilder(configuration, [limits])
    rng = np.random.default_rng(8)
    for _ in range(5):
        q = rm.random_configuration(model, rng)
        q[limits.q_indices] *= 1.3  # some joints outside their range
        configuration.update(q)
        stack = builder.update(configuration)
        _assert_same_stack(stack, hqp.build_stack(configuration, [limits]))
        rate = limits.gain / limits.dt
        positions = q[limits.q_indices]
        for bound, limit in ((stack.levels[0].lower, limits.lower_position),
                             (stack.levels[0].upper, limits.upper_position)):
            expected = np.minimum(
                np.maximum((limit - positions) * rate, -limits.velocity_limit),
                limits.velocity_limit,
            )
            np.testing.assert_array_equal(bound, expected)


def test_builder_equals_build_stack_on_the_planner_stack(three_pa10):
    """The tasks of three_pa10's PlanningStack (279 pairs, max_rows) at states along a run."""
    import coop

    planning = coop.PlanningStack(three_pa10, coop.PlannerSettings().resolved(three_pa10))
    configuration = three_pa10.system.configuration(three_pa10.q0)
    levels = [list(planning.contacts), planning.joint_limits, planning.collisions, planning.goal]
    builder = hqp.StackBuilder(configuration, levels)
    rng = np.random.default_rng(1)
    for _ in range(4):
        q = pin.integrate(three_pa10.system.model, three_pa10.q0,
                          0.05 * rng.standard_normal(three_pa10.system.model.nv))
        configuration.update(q)
        _assert_same_stack(builder.update(configuration), hqp.build_stack(configuration, levels))


def test_builder_arrays_are_read_only_views_that_follow_updates(box_system):
    model = box_system.model
    goal = hqp.FrameTask(model, "object", target=pin.SE3(np.eye(3), np.array([0.5, 0.0, 0.6])))
    configuration = hqp.Configuration(model, box_system.q0)
    builder = hqp.StackBuilder(configuration, [hqp.JointLimits(model, 0.01), goal])
    level = builder.stack.levels[1]
    before = level.b.copy()
    with pytest.raises(ValueError, match="read-only"):
        level.A[0, 0] = 1.0
    configuration.update(rm.random_configuration(model, np.random.default_rng(2)))
    builder.update(configuration)
    assert not np.array_equal(level.b, before)
    assert np.array_equal(level.tasks[0].b, level.b)  # the block is a view of the level


class _Flaky(hqp.EqualityTask):
    """Rows that go bad on demand: NaN, or another row count."""

    def __init__(self, nv, rows=2):
        super().__init__("flaky", gain=1.0)
        self.nv, self.rows, self.poison = nv, rows, False

    def compute_error(self, configuration):
        return np.full(self.rows, np.nan if self.poison else 0.0)

    def compute_jacobian(self, configuration):
        return np.ones((self.rows, self.nv))


class _BadBounds(hqp.InequalityTask):
    def __init__(self, nv):
        super().__init__("bad_bounds")
        self.nv, self.crossed = nv, False

    def compute_value(self, configuration):
        return np.zeros(1)

    def compute_jacobian(self, configuration):
        return np.ones((1, self.nv))

    def compute_rows(self, configuration):
        low = 1.0 if self.crossed else -1.0
        return hqp.Inequality(self.compute_jacobian(configuration), [low], [0.5], self.name)

    def write_rows(self, configuration, C, lower, upper):  # unchecked, as a fast task would
        C[...] = 1.0
        lower[...], upper[...] = (1.0 if self.crossed else -1.0), 0.5


def test_builder_names_the_task_that_writes_bad_rows(box_system):
    model = box_system.model
    configuration = hqp.Configuration(model, box_system.q0)
    flaky, bounds = _Flaky(model.nv), _BadBounds(model.nv)
    builder = hqp.StackBuilder(configuration, [[bounds], [hqp.PostureTask(model, box_system.q0),
                                                          flaky]])
    flaky.poison = True
    with pytest.raises(hqp.InvalidTask, match="_Flaky 'flaky' wrote NaN or inf"):
        builder.update(configuration)
    flaky.poison, bounds.crossed = False, True
    with pytest.raises(hqp.InvalidTask, match=r"Inequality 'bad_bounds': lower > upper"):
        builder.update(configuration)
    bounds.crossed, flaky.rows = False, 3
    with pytest.raises(hqp.TaskDefinitionError, match="_Flaky 'flaky' could not write its rows"):
        builder.update(configuration)
    with pytest.raises(hqp.TaskDefinitionError, match="nv=7, the stack was built for nv=20"):
        builder.update(hqp.Configuration(rm.panda_arm()))
