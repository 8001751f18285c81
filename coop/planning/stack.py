"""The paper's task stack (Section IV.A) for a scenario, shared by both planners.

In decreasing priority:

1. contacts between each arm tip and the object (``J_Phi qdot = -k Phi``);
2. joint limits (position limits as velocity bounds, with the velocity limits);
3. collision avoidance (velocity dampers on the nearest collision pairs
   within the influence distance);
4. move the object to its next waypoint (via points, then the goal), at a
   bounded speed.

The decision variable is the velocity of the whole system, ``qdot``
(``nv``, the object's 6 included). :meth:`PlanningStack.plan` is lines 1-3 of
Algorithm 2 at one configuration: the stack, the solve, ``q_d = q + qdot_d dt``
and the force reference there, returned as one :class:`PlanStep`.

On a frictional plant the contact level also holds the sphere tips' tilt
(:mod:`coop.planning.tilt`, ``PlannerSettings.lock_tilt``), after the contacts'
rows; the force reference is the one the settings name
(:mod:`coop.planning.force_reference`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

import hqp
from coop.model.poses import ObjectPoses, pose_error
from coop.planning.force_reference import ForceReference, make_force_reference
from coop.planning.scenario import Scenario
from coop.planning.settings import PlannerSettings
from coop.planning.tilt import tilt_tasks
from coop.planning.trajectory import Stopwatch

Array = npt.NDArray[np.float64]


class PlanStep(NamedTuple):
    """The stack evaluated and solved at one configuration (Algorithm 2, lines 1-3).

    Attributes:
        q_d: ``q_c^d = q_c + qdot_c^d dt``, on the manifold, shape (nq,).
        v_d: ``qdot_c^d``, the stack's solution, shape (nv,) [rad/s, m/s].
        lam_d: Desired contact forces there (the settings' reference), shape (r,)
            [N, N m] (``None`` for a kinematic plan).
        normal_matrix: ``N`` there, shape (n_contacts, r) (``None`` for a kinematic plan).
        contact_jacobian: ``J_Phi`` there, the contact level's rows, shape (r, nv).
        phi: ``Phi`` there, the contact level's errors, shape (r,) [m, rad].
        residuals: Residual of each level of the stack, shape (L,).
        build_time: Wall time of the stack and the force reference [s].
        solve_time: Wall time of the solve and the integration [s].
    """

    q_d: Array
    v_d: Array
    lam_d: Array | None
    normal_matrix: Array | None
    contact_jacobian: Array
    phi: Array
    residuals: Array
    build_time: float
    solve_time: float


class PlanningStack:
    """The four levels of Section IV.A for one scenario, evaluated at a configuration.

    Attributes:
        scenario: The problem.
        settings: Resolved settings.
        contacts: Contact tasks with the planner's gain, in the system's order.
        tilts: The sphere tips' tilt rows (:mod:`coop.planning.tilt`), empty unless
            ``settings.lock_tilt``; in the contact level after the contacts.
        forces: The force reference (:mod:`coop.planning.force_reference`).
        joint_limits: The joint-limit task.
        collisions: The collision-avoidance task (every pair of the system).
        goal: The object's frame task (``None`` without an object).
        waypoints: Via points then the goal.
        waypoint: Index of the waypoint the goal task pulls to.
    """

    LEVEL_NAMES = ("contacts", "joint_limits", "collision_avoidance", "object_goal")

    def __init__(self, scenario: Scenario, settings: PlannerSettings) -> None:
        system = scenario.system
        model = system.model
        self.scenario = scenario
        self.settings = settings
        self.contacts = tuple(
            hqp.ContactTask(
                model, t.frame_a, t.frame_b, t.kind, t.normal, settings.contact_gain, t.name
            )
            for t in system.contact_tasks
        )
        self.joint_limits = hqp.JointLimits(model, settings.dt, gain=settings.joint_limit_gain)
        self.collisions = hqp.CollisionAvoidance(
            model,
            system.collision_model,
            safety_distance=settings.safety_distance,
            influence_distance=settings.influence_distance,
            damper_gain=settings.damper_gain,
            max_rows=(
                None
                if settings.collision_rows is None
                else min(settings.collision_rows, len(system.collision_model.collisionPairs))
            ),
        )
        self.tilts = (
            tilt_tasks(system, scenario.q0, settings.contact_gain) if settings.lock_tilt else ()
        )
        self.forces = make_force_reference(scenario, settings)
        self._contact_rows = system.n_contact_rows
        # The object's velocity indices (system.object_v, read once), None without one.
        self._object_v = None if system.object is None else system.object.v_indices
        self._object_velocity = np.zeros(6)  # last commanded object velocity (LOCAL)
        self.waypoints = scenario.waypoints
        self.waypoint = 0
        self._object_poses: ObjectPoses | None = None  # object_poses(), made on first use
        # The last commanded goal-error rate, J_goal qdot [m/s, rad/s]; changed in place only
        # (the rate limiter keeps views of it).
        self._commanded = np.zeros(6)
        # (part of the goal rows, speed cap, largest change of the rate in one step)
        dt = settings.dt
        self._rate_limits = (
            (slice(0, 3), settings.max_linear_speed, settings.max_linear_acceleration * dt),
            (slice(3, 6), settings.max_angular_speed, settings.max_angular_acceleration * dt),
        )
        # The goal rows' target the limiter last ran on, and per part its view, the
        # commanded rate's, the caps (the StackBuilder hands the same target each step).
        self._limited_target: Array | None = None
        self._limited_parts: tuple[tuple[Array, Array, float, float], ...] = ()
        self.goal = None
        self._builder: hqp.StackBuilder | None = None
        # The built stack's contact rows (J_Phi, -k Phi) as views, kept with the stack
        # they are views of (the builder hands the same stack at every step).
        self._contact_views: tuple[hqp.Stack | None, Array, Array] = (None, _NONE, _NONE)
        if system.object is not None and self.waypoints:
            self.goal = hqp.FrameTask(model, "object", self.waypoints[0], settings.goal_gain)

    @property
    def level_names(self) -> tuple[str, ...]:
        """Names of the stack's levels (no goal level without an object)."""
        return self.LEVEL_NAMES[: 3 + (self.goal is not None)]

    def reset(self) -> None:
        """Start again from the first waypoint, the object at rest.

        The force reference keeps its memory (:meth:`reset_forces` clears it).
        """
        self.waypoint = 0
        self._commanded[...] = 0.0
        self._object_velocity = np.zeros(6)
        if self.goal is not None:
            self.goal.set_target(self.waypoints[0])

    def advance_waypoint(self, object_pose: pin.SE3) -> bool:
        """Move on to the next waypoint once a via point is passed.

        Returns:
            Whether the goal task now pulls to the final goal.
        """
        if self.goal is None:
            return True
        last = len(self.waypoints) - 1
        while self.waypoint < last:
            position, rotation = pose_error(object_pose, self.waypoints[self.waypoint])
            position_tolerance, rotation_tolerance = self.settings.via_tolerance
            if position > position_tolerance or rotation > rotation_tolerance:
                break
            self.waypoint += 1
            self.goal.set_target(self.waypoints[self.waypoint])
        return self.waypoint == last

    def arrived(self, q: Array) -> bool:
        """Advance the waypoint; whether the object is within tolerance of the goal.

        Algorithm 2's test ``E(q_c) < tol`` on its lowest level, with the
        scenario's ``goal_tolerance``; never true without an object goal.
        :meth:`advance_waypoint`'s steps and :func:`coop.pose_error`'s numbers, through
        :meth:`object_poses` (the recorder's object error at the same ``q`` reuses them).

        Args:
            q: The configuration, float64, shape (nq,).
        """
        scenario = self.scenario
        if scenario.object_goal is None:
            return False
        q = np.asarray(q, dtype=float)
        poses = self.object_poses()
        if self.goal is not None:  # advance_waypoint, the errors from the shared placement
            last = len(self.waypoints) - 1
            position_tolerance, rotation_tolerance = self.settings.via_tolerance
            while self.waypoint < last:
                position, rotation = poses.error(q, self.waypoint)
                if position > position_tolerance or rotation > rotation_tolerance:
                    return False
                self.waypoint += 1
                self.goal.set_target(self.waypoints[self.waypoint])
        position, rotation = poses.error(q, len(poses.targets) - 1)
        return position <= scenario.goal_tolerance[0] and rotation <= scenario.goal_tolerance[1]

    def object_poses(self) -> ObjectPoses:
        """The object's placement and errors to the waypoints, then to the goal, made once.

        Only with an object goal. :class:`coop.PlantMonitor` reads the goal's error from
        the same one (the last target).
        """
        poses = self._object_poses
        if poses is None:
            scenario = self.scenario
            poses = self._object_poses = ObjectPoses(
                scenario.system.object_q, (*self.waypoints, scenario.object_goal)
            )
        return poses

    def continue_from(self, configuration: hqp.Configuration, v: Array, waypoint: int) -> None:
        """Carry on from an executed state instead of starting over.

        The goal task pulls to ``waypoint`` (the one the executed state was
        heading to) and advances from there, never back to the first; the rate
        of the goal's error coordinates there, ``J_goal v``, becomes the last
        commanded one, so that a replan does not restart from rest.

        Args:
            configuration: The executed configuration (updated).
            v: Executed velocity, shape (nv,).
            waypoint: Index of the waypoint it was heading to.
        """
        system = self.scenario.system
        if system.object is None or self.goal is None:
            return
        self.waypoint = min(max(int(waypoint), 0), len(self.waypoints) - 1)
        self.goal.set_target(self.waypoints[self.waypoint])
        self.advance_waypoint(system.object_placement(configuration.q))
        # After the target is final: the goal rows are in its error's coordinates.
        jacobian = self.goal.compute_jacobian(configuration)
        self._commanded[...] = jacobian @ np.asarray(v, dtype=float)
        self.start_motion_from(v)

    def make_solver(self, name: str) -> hqp.HierarchicalSolver:
        """The hqp backend ``name`` for this stack.

        A backend without inequalities (the paper's Algorithm 1, ``pinv`` and
        ``dls``) takes the joint-limit and collision levels as an active set.
        For ``"dls"`` the per-level ``error_gain`` is this stack's: the contact
        and goal gains, and no error damping on the inequality levels (their
        active rows are not errors).
        """
        options = {}
        if name == "dls":
            gains = (self.settings.contact_gain, np.inf, np.inf, self.settings.goal_gain)
            options["error_gain"] = gains[: len(self.level_names)]
        solver = hqp.make_solver(name, **options)
        if not solver.supports_inequalities:
            solver = hqp.make_solver(name, inequalities="active_set", **options)
        return solver

    def goal_rows(self, configuration: hqp.Configuration) -> hqp.Equality:
        """``J qdot = -k e``, the commanded error rate capped in speed and in its change.

        ``e`` is the goal task's pose error (``log6``, linear then angular
        parts), ``J`` its Jacobian. Each call is one planner step: the
        commanded rate moves toward ``-k e`` by at most the acceleration caps
        times ``dt``, each part's norm within its speed cap.
        """
        nv = configuration.nv
        jacobian, target = np.empty((6, nv)), np.empty(6)
        self._write_goal_rows(configuration, jacobian, target)
        return hqp.Equality(jacobian, target, self.goal.name)

    def _write_goal_rows(self, configuration: hqp.Configuration, A: Array, b: Array) -> None:
        """The goal rows of :meth:`goal_rows` written into ``A`` (6, nv) and ``b`` (6,).

        The goal task writes ``J`` and ``-k e`` (one placement); the rate limiter then
        moves ``b`` in place, part by part, and it becomes the commanded rate.
        """
        self.goal.write_rows(configuration, A, b)
        if b is not self._limited_target:
            commanded = self._commanded
            self._limited_target = b
            self._limited_parts = tuple(
                (b[part], commanded[part], speed, largest)
                for part, speed, largest in self._rate_limits
            )
        sqrt = math.sqrt  # the norms as np.linalg.norm computes them, without its wrapper
        for target, commanded, speed, largest in self._limited_parts:
            norm = sqrt(target.dot(target))
            if norm > speed:
                target *= speed / norm
            change = target - commanded
            step = sqrt(change.dot(change))
            if step > largest:
                np.add(commanded, change * (largest / step), out=target)
        self._commanded[...] = b

    def build(self, configuration: hqp.Configuration) -> hqp.Stack:
        """The stack at ``configuration`` (updated, with geometry).

        The first call builds it with every check (:class:`hqp.StackBuilder`); the
        next ones have the tasks write their rows into that stack's buffers, so the
        returned stack (the same object each time) holds this call's rows until
        the next call.

        A configuration with geometry is set to defer its distances
        (:meth:`hqp.Configuration.defer_distances`): at its next updates coal runs only
        for the pairs the collision task's broad phase reads (and for every pair when
        something reads ``distances``).
        """
        if configuration.geometry_model is not None and not configuration.distances_deferred:
            configuration.defer_distances()
        if self._builder is None:
            levels: list = [[*self.contacts, *self.tilts], self.joint_limits, self.collisions]
            if self.goal is not None:
                levels.append(_GoalRows(self))
            self._builder = hqp.StackBuilder(
                configuration, levels, level_names=self.LEVEL_NAMES[: len(levels)]
            )
            return self._builder.stack
        return self._builder.update(configuration)

    def plan(
        self,
        configuration: hqp.Configuration,
        solver: hqp.HierarchicalSolver,
        watch: Stopwatch | None = None,
        forces: bool = True,
        velocity: Array | None = None,
    ) -> PlanStep:
        """Lines 1-3 of Algorithm 2 at ``configuration``: the stack, solved, one step on.

        Each call is one planner step (the goal rows' rate limiter moves on, and so does
        the commanded object velocity the force reference's inertial wrench is taken from).

        Args:
            configuration: The state's configuration, updated, with geometry.
            solver: A backend from :meth:`make_solver` (warm-started across calls).
            watch: Times the two stages: ``build_time`` is its lap up to the
                built stack (so it includes what the caller did since its last
                lap) plus the force reference's, ``solve_time`` the solve's; a
                fresh one if ``None``.
            forces: Whether to compute the force reference (a kinematic plan
                has no forces: ``lam_d`` and ``normal_matrix`` are then ``None``).
            velocity: The measured velocity, shape (nv,), for the force reference's
                velocity terms (``None``: at rest).

        Returns:
            The desired state and forces, the contact rows and the residuals.

        Raises:
            hqp.SolverError: The backend failed on the stack.
        """
        watch = watch or Stopwatch()
        builder = self._builder
        if builder is None or (
            configuration.geometry_model is not None and not configuration.distances_deferred
        ):
            stack = self.build(configuration)
        else:  # build's later calls, inlined
            stack = builder.update(configuration)
        built, jacobian, targets = self._contact_views
        if stack is not built:  # contacts (J_Phi qdot = -k Phi, system order), then tilts
            level, rows = stack.levels[0], self._contact_rows
            built, jacobian, targets = self._contact_views = (stack, level.A[:rows], level.b[:rows])
        build_time = watch.lap()
        solution = solver.solve(stack)
        q_d = pin.integrate(configuration.model, configuration.q, solution.x * self.settings.dt)
        solve_time = watch.lap()
        lam_d = normal_matrix = None
        if forces:
            lam_d, normal_matrix = self.force_reference(
                configuration, jacobian, velocity=velocity,
                object_acceleration=self.commanded_object_acceleration(solution.x),
            )
            build_time += watch.lap()
        # PlanStep's fields in order (tuple.__new__: the NamedTuple's __new__ is a Python
        # call with keywords on top of it).
        return _TUPLE_NEW(PlanStep, (
            q_d,
            solution.x,
            lam_d,
            normal_matrix,
            jacobian.copy(),  # contact_jacobian: the stack's rows change at the next build
            targets / -self.settings.contact_gain,  # phi
            solution.residuals,
            build_time,
            solve_time,
        ))  # fmt: skip

    def commanded_object_acceleration(self, v_d: Array) -> Array | None:
        """The object's commanded acceleration: the change of its commanded velocity over dt.

        Args:
            v_d: The new commanded velocity of the whole system, shape (nv,).

        Returns:
            ``(v_d[object] - previous) / dt`` (pinocchio's free-flyer convention, LOCAL),
            shape (6,), and ``v_d[object]`` becomes the previous one; ``None`` without an
            object.
        """
        indices = self._object_v
        if indices is None:
            return None
        commanded = np.asarray(v_d, dtype=float)[indices]  # a copy: fancy indexing
        acceleration = (commanded - self._object_velocity) / self.settings.dt
        self._object_velocity = commanded
        return acceleration

    def start_motion_from(self, v: Array) -> None:
        """Take the next commanded object acceleration from the velocity ``v``, shape (nv,)."""
        system = self.scenario.system
        if system.object is not None:
            self._object_velocity = np.array(v, dtype=float)[system.object_v]

    def reset_forces(self) -> None:
        """Forget the force reference's memory (the grasp optimisation's previous forces)."""
        self.forces.reset()

    def force_reference(
        self,
        configuration: hqp.Configuration,
        contact_jacobian: Array | None = None,
        *,
        velocity: Array | None = None,
        object_acceleration: Array | None = None,
    ) -> ForceReference:
        """``lambda_d`` at the state, from the settings' reference.

        Recomputed at each configuration: a squeeze computed once stops being
        internal when the object turns (see :mod:`coop.control.force_motion`).

        Args:
            configuration: The system's configuration, updated.
            contact_jacobian: ``J_Phi`` there, if the caller has it (the
                stack's first level holds it).
            velocity: The measured velocity, shape (nv,) (``None``: at rest).
            object_acceleration: The commanded object acceleration, shape (6,)
                (``None``: zero).

        Returns:
            The reference and the normal-force map at ``configuration``.

        Raises:
            InfeasibleGraspError: The grasp optimisation found no forces inside the cones.
        """
        return self.forces(
            configuration, contact_jacobian,
            velocity=velocity, object_acceleration=object_acceleration,
        )


_TUPLE_NEW = tuple.__new__
_NONE = np.empty(0)


class _GoalRows(hqp.EqualityTask):
    """The goal level as a task: :meth:`PlanningStack.goal_rows`, written in place.

    Each evaluation is one planner step of the stack's goal-rate limiter.
    """

    def __init__(self, planning: PlanningStack) -> None:
        super().__init__(planning.goal.name, planning.settings.goal_gain)
        self._bind_model(planning.scenario.system.model)
        self._planning = planning

    def compute_error(self, configuration: hqp.Configuration) -> Array:
        """The goal task's pose error (``log6``), shape (6,)."""
        return self._planning.goal.compute_error(configuration)

    def compute_jacobian(self, configuration: hqp.Configuration) -> Array:
        """The goal task's Jacobian, shape (6, nv)."""
        return self._planning.goal.compute_jacobian(configuration)

    def compute_rows(self, configuration: hqp.Configuration) -> hqp.Equality:
        """The rate-limited rows (:meth:`PlanningStack.goal_rows`)."""
        return self._planning.goal_rows(configuration)

    def write_rows(self, configuration: hqp.Configuration, A: Array, b: Array) -> None:
        """The rows of :meth:`compute_rows`, written into ``A`` (6, nv) and ``b`` (6,)."""
        self._planning._write_goal_rows(configuration, A, b)

