"""Time to build the paper's 4-level stack for three 7-dof arms and a free-flying object.

Two 27-dof systems (nv = 3 x 7 + 6):

* ``three_pa10`` (default): ``coop.scenarios.three_pa10()``, the paper's
  experiment: three PA10-7C arms, a box under a shelf, 3 point contacts
  (9 rows), the collision pairs ``coop.build_system`` keeps (279) and the
  scenario's safety and influence distances and ``dt``.
* ``three_panda``: three example_robot_data Pandas (fingers locked, link
  capsules as in pinocchio-api.md section 1), 120 degrees apart around a
  free-flying cylinder (radius 0.15 m, height 0.3 m), a box obstacle above it,
  3 frictionless contacts (the paper's model, 3 rows) and 33 chosen pairs. It
  was the stage's system before the coop scenario existed and stays as the
  small-pair-count case.

The stack (paper Section IV.A), in decreasing priority: contacts, joint limits
of the 21 arm joints, one velocity damper per collision pair, the object's
SE(3) goal. One timed step is what a planner pays before its solve:
``configuration.update(q)`` (kinematics, Jacobians, frames, geometry
placements, distances of every pair) then ``hqp.build_stack``. ``q`` moves a
little each step so that no cache can hold. Run
``python -m benchmarks.stack_build_speed``.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

import coal
import example_robot_data as erd
import numpy as np
import pinocchio as pin

import hqp
from benchmarks._cli import Parser, output_file, run_main, write_outputs, write_text

N_ARMS = 3
ARM_RADIUS = 0.75  # [m] distance of each arm base from the object's vertical axis
OBJECT_RADIUS = 0.15  # [m]
OBJECT_HEIGHT = 0.3  # [m]
OBJECT_CENTRE = np.array([0.0, 0.0, 0.45])  # [m]
LINK_RADIUS = 0.06  # [m] capsule radius of the Panda links
PANDA_READY = np.array([0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398])  # [rad]
DT = 0.01  # [s] planner step the joint limits look ahead
TARGET_MS = 0.2  # [ms] median target of the stage


def _panda_arm() -> pin.Model:
    robot = erd.load("panda")
    lock = [robot.model.getJointId(n) for n in ("panda_finger_joint1", "panda_finger_joint2")]
    return pin.buildReducedModel(robot.model, lock, robot.q0)


def _prefixed(model: pin.Model, prefix: str) -> pin.Model:
    renamed = pin.Model(model)
    for i in range(1, renamed.njoints):
        renamed.names[i] = prefix + renamed.names[i]
    for i in range(1, renamed.nframes):
        renamed.frames[i].name = prefix + renamed.frames[i].name  # slices are copies
    return renamed


def _link_capsules(model: pin.Model, geometry: pin.GeometryModel, prefix: str) -> list[str]:
    """Capsules joining each joint's origin to the next one's (joint 7: to the tool)."""
    names = []
    for k in range(1, 8):
        joint = model.getJointId(f"{prefix}panda_joint{k}")
        if k < 7:
            end = model.jointPlacements[model.getJointId(f"{prefix}panda_joint{k + 1}")].translation
        else:
            end = model.frames[model.getFrameId(f"{prefix}panda_hand_tcp")].placement.translation
        length = float(np.linalg.norm(end))
        if length < 1e-6:
            continue
        rotation = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), end / length)
        placement = pin.SE3(rotation.matrix(), end / 2)
        name = f"{prefix}link{k}"
        geometry.addGeometryObject(
            pin.GeometryObject(name, joint, placement, coal.Capsule(LINK_RADIUS, length))
        )
        names.append(name)
    return names


def build_system() -> dict:
    """The three-Panda system, its collision pairs and a configuration in contact.

    Returns:
        ``model``, ``geometry_model``, ``q`` (contacts closed, |Phi| < 1e-12),
        ``tips``, ``contacts`` and ``normals`` (one per arm).
    """
    arm = _panda_arm()
    model = pin.Model()
    for k in range(N_ARMS):
        angle = 2 * np.pi * k / N_ARMS
        base = pin.SE3(
            pin.utils.rotate("z", angle + np.pi),
            ARM_RADIUS * np.array([np.cos(angle), np.sin(angle), 0.0]),
        )  # facing the object
        model = pin.appendModel(model, _prefixed(arm, f"arm{k}/"), 0, base)
    joint = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "object")
    model.appendBodyToJoint(
        joint, pin.Inertia.FromCylinder(2.0, OBJECT_RADIUS, OBJECT_HEIGHT), pin.SE3.Identity()
    )
    body = model.addBodyFrame("object", joint, pin.SE3.Identity(), model.addJointFrame(joint, 0))
    tips, contacts, normals = [], [], []
    for k in range(N_ARMS):
        angle = 2 * np.pi * k / N_ARMS
        outward = np.array([np.cos(angle), np.sin(angle), 0.0])
        placement = pin.SE3(
            pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), outward).matrix(),
            outward * OBJECT_RADIUS,
        )  # on the cylinder's side, z along the outward normal
        model.addFrame(pin.Frame(f"object/contact{k}", joint, body, placement,
                                 pin.FrameType.OP_FRAME))
        tips.append(f"arm{k}/panda_hand_tcp")
        contacts.append(f"object/contact{k}")
        normals.append(np.array([0.0, 0.0, 1.0]))

    geometry = pin.GeometryModel()
    links = [_link_capsules(model, geometry, f"arm{k}/") for k in range(N_ARMS)]
    box = geometry.addGeometryObject(
        pin.GeometryObject("object", joint, pin.SE3.Identity(),
                           coal.Cylinder(OBJECT_RADIUS, OBJECT_HEIGHT))
    )
    obstacle = geometry.addGeometryObject(
        pin.GeometryObject("obstacle0", 0, pin.SE3(np.eye(3), np.array([0.0, 0.0, 1.1])),
                           coal.Box(0.4, 0.4, 0.1))
    )
    ids = {g.name: i for i, g in enumerate(geometry.geometryObjects)}
    pairs = []
    for k in range(N_ARMS):
        pairs += [(ids[name], obstacle) for name in links[k]]  # 5 links each
        pairs += [(ids[f"arm{k}/link{i}"], box) for i in (3, 4)]
        for other in range(k + 1, N_ARMS):
            pairs += [(ids[f"arm{k}/link{i}"], ids[f"arm{other}/link{j}"])
                      for i in (4, 7) for j in (4, 7)]
    for first, second in pairs:
        geometry.addCollisionPair(pin.CollisionPair(first, second))

    q = pin.neutral(model)
    for k in range(N_ARMS):
        start = model.idx_qs[model.getJointId(f"arm{k}/panda_joint1")]
        q[start:start + 7] = PANDA_READY
    q[model.idx_qs[joint]:model.idx_qs[joint] + 3] = OBJECT_CENTRE
    q = _close_contacts(model, q, tips, contacts, normals)
    return {"model": model, "geometry_model": geometry, "q": q, "tips": tips,
            "contacts": contacts, "normals": normals}


def _close_contacts(model, q, tips, contacts, normals) -> np.ndarray:
    """Gauss-Newton on the point contacts: the tips on the cylinder's side."""
    configuration = hqp.Configuration(model, q)
    tasks = [hqp.ContactTask(model, tip, contact, kind="point", normal=normal)
             for tip, contact, normal in zip(tips, contacts, normals, strict=True)]
    for _ in range(50):
        phi = np.concatenate([task.compute_error(configuration) for task in tasks])
        if np.abs(phi).max() < 1e-12:
            return q
        jacobian = np.vstack([task.compute_jacobian(configuration) for task in tasks])
        q = pin.integrate(model, q, -np.linalg.pinv(jacobian) @ phi)
        configuration.update(q)
    raise RuntimeError(f"contacts did not close: |Phi| = {np.abs(phi).max()}")


def build_levels(system: dict, influence_distance: float = 0.2) -> list:
    """The paper's 4 levels for the three-Panda system (contacts, limits, collisions, goal)."""
    model = system["model"]
    contacts = [
        hqp.ContactTask(model, tip, contact, kind="frictionless", normal=normal, gain=50.0)
        for tip, contact, normal in zip(system["tips"], system["contacts"], system["normals"],
                                        strict=True)
    ]
    limits = hqp.JointLimits(model, dt=DT)
    collisions = hqp.CollisionAvoidance(model, system["geometry_model"], safety_distance=0.02,
                                        influence_distance=influence_distance, damper_gain=0.2)
    goal = hqp.FrameTask(model, "object",
                         target=pin.SE3(pin.utils.rotate("z", 0.3), OBJECT_CENTRE + [0.1, 0, 0.1]))
    return [contacts, [limits], [collisions], [goal]]


@dataclass
class Case:
    """A system at a start configuration with its four levels of tasks."""

    description: str
    model: pin.Model
    geometry_model: pin.GeometryModel
    q: np.ndarray
    levels: list


def three_pa10_case(all_pairs_active: bool = False, collision_rows: int | None = 20) -> Case:
    """``coop.scenarios.three_pa10()`` with the scenario's own settings.

    ``collision_rows`` rows for the nearest pairs within the influence distance, as the
    planner builds its stack (``coop.PlannerSettings.collision_rows``); ``None``
    for one row per pair.
    """
    from coop.scenarios import three_pa10  # benchmarks may use coop; hqp never does

    scenario = three_pa10()
    system = scenario.system
    model = system.model
    levels = [
        list(system.contact_tasks),
        [hqp.JointLimits(model, dt=scenario.dt)],
        [hqp.CollisionAvoidance(
            model, system.collision_model, safety_distance=scenario.safety_distance,
            influence_distance=10.0 if all_pairs_active else scenario.influence_distance,
            max_rows=collision_rows,
        )],
        [hqp.FrameTask(model, "object", target=scenario.object_goal)],
    ]
    rows = "one row per pair" if collision_rows is None else f"{collision_rows} nearest-pair rows"
    return Case(f"coop.scenarios.three_pa10(): 3 PA10-7C + box + shelf, point contacts, {rows}",
                model, system.collision_model, scenario.q0, levels)


def three_panda_case(all_pairs_active: bool = False) -> Case:
    """The three-Panda system of :func:`build_system`, influence distance 0.2 m."""
    system = build_system()
    return Case("3 example_robot_data Pandas + free-flying cylinder, frictionless contacts",
                system["model"], system["geometry_model"], system["q"],
                build_levels(system, influence_distance=10.0 if all_pairs_active else 0.2))


SYSTEMS = {
    "three_pa10": three_pa10_case,
    "three_pa10_all_rows": lambda all_pairs_active=False: three_pa10_case(all_pairs_active, None),
    "three_panda": three_panda_case,
}
"""The benchmark's systems, by name."""


def _stats(samples_ns: list[int]) -> tuple[float, float]:
    samples = np.array(samples_ns) * 1e-6
    return float(np.median(samples)), float(np.percentile(samples, 95))


def measure_stack_build(
    repeats: int = 1000, system: str = "three_pa10", all_pairs_active: bool = False
) -> dict:
    """Time ``configuration.update(q)`` + ``hqp.build_stack`` on a 27-dof system.

    Args:
        repeats: Number of timed steps (after 50 untimed warm-up steps).
        system: ``"three_pa10"`` or ``"three_panda"`` (see the module docstring).
        all_pairs_active: Use an influence distance of 10 m, so that every
            collision pair gets a Jacobian row (the worst case).

    Returns:
        A dict with ``median_ms`` and ``p95_ms`` (update + build),
        ``update_median_ms``/``update_p95_ms`` and ``build_median_ms``/
        ``build_p95_ms`` (each part timed alone), ``nv``, ``collision_pairs``,
        ``active_pairs`` (median over the steps), ``rows_per_level``,
        ``level_names``, ``repeats``, ``target_ms`` and ``system``.
    """
    case = SYSTEMS[system](all_pairs_active)
    model = case.model
    configuration = hqp.Configuration(model, case.q, geometry_model=case.geometry_model)
    collisions = case.levels[2][0]
    rng = np.random.default_rng(0)
    tangent = rng.uniform(-1.0, 1.0, model.nv)
    trajectory = [pin.integrate(model, case.q, 1e-3 * np.sin(0.01 * i) * tangent)
                  for i in range(repeats + 50)]  # a slow back-and-forth motion
    total, update, build, active = [], [], [], []
    for i, q in enumerate(trajectory):
        t0 = time.perf_counter_ns()
        configuration.update(q)
        t1 = time.perf_counter_ns()
        stack = hqp.build_stack(configuration, case.levels)
        t2 = time.perf_counter_ns()
        if i >= 50:
            total.append(t2 - t0)
            update.append(t1 - t0)
            build.append(t2 - t1)
            active.append(int(np.isfinite(stack.levels[2].lower).sum()))
    median, p95 = _stats(total)
    update_median, update_p95 = _stats(update)
    build_median, build_p95 = _stats(build)
    return {
        "median_ms": median,
        "p95_ms": p95,
        "update_median_ms": update_median,
        "update_p95_ms": update_p95,
        "build_median_ms": build_median,
        "build_p95_ms": build_p95,
        "nv": model.nv,
        "collision_pairs": len(collisions.pairs),
        "active_pairs": int(np.median(active)),
        "rows_per_level": [level.A.shape[0] + level.C.shape[0] for level in stack.levels],
        "level_names": ["contacts", "joint_limits", "collision_avoidance", "object_goal"],
        "repeats": repeats,
        "target_ms": TARGET_MS,
        "system": case.description,
    }


def measure_collision_rows(repeats: int = 1000, system: str = "three_pa10") -> dict:
    """Distance-Jacobian rows of every pair: the task's products vs a per-pair loop.

    The loop is the naive reference of pinocchio-api.md section 4: one
    ``getFrameJacobian`` per witness point.

    Args:
        repeats: Number of timed calls of each.
        system: ``"three_pa10"`` or ``"three_panda"``.

    Returns:
        ``pairs``, ``vectorised_us`` and ``loop_us`` (medians) and ``max_difference``.
    """
    case = SYSTEMS[system]()
    model, geometry = case.model, case.geometry_model
    configuration = hqp.Configuration(model, case.q, geometry_model=geometry)
    task = hqp.CollisionAvoidance(model, geometry, influence_distance=10.0)
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    data = configuration.data
    joints = [
        (geometry.geometryObjects[p.first].parentJoint,
         geometry.geometryObjects[p.second].parentJoint)
        for p in geometry.collisionPairs
    ]

    def point_jacobian(joint: int, point: np.ndarray) -> np.ndarray:
        if joint == 0:
            return np.zeros((3, model.nv))
        placement = pin.SE3(np.eye(3), data.oMi[joint].actInv(point))
        return pin.getFrameJacobian(model, data, joint, placement, lwa)[:3]

    def loop() -> np.ndarray:
        return np.array([
            r.normal @ (point_jacobian(j2, r.getNearestPoint2())
                        - point_jacobian(j1, r.getNearestPoint1()))
            for (j1, j2), r in zip(joints, configuration.distance_results, strict=True)
        ])

    timings: dict = {"pairs": len(joints)}
    for label, function in (("vectorised_us", lambda: task.compute_jacobian(configuration)),
                            ("loop_us", loop)):
        samples = []
        for _ in range(repeats):
            t0 = time.perf_counter_ns()
            function()
            samples.append(time.perf_counter_ns() - t0)
        timings[label] = float(np.median(samples)) * 1e-3
    timings["max_difference"] = float(np.abs(task.compute_jacobian(configuration) - loop()).max())
    return timings


def main(argv: Sequence[str] | None = None) -> dict:
    """Print the stage's table (and write ``--json PATH``); the results."""
    parser = Parser(prog="stack_build_speed", description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1000)
    parser.add_argument("--json", type=output_file, help="write the results to this file")
    arguments = parser.parse_args(argv)
    results, rows = {}, {}
    for system in SYSTEMS:
        results[system] = measure_stack_build(arguments.repeats, system)
        results[f"{system}, all pairs active"] = measure_stack_build(
            arguments.repeats, system, all_pairs_active=True
        )
        rows[system] = measure_collision_rows(arguments.repeats, system)
    print("stack build = configuration.update(q) + hqp.build_stack, 4 levels "
          "(contacts, joint limits, collision avoidance, object goal)")
    header = (f"{'case':<32}{'nv':>4}{'rows per level':>18}{'active':>8}"
              f"{'update+build [ms]':>20}{'update [ms]':>16}{'build [ms]':>16}")
    print(header)
    print(f"{'':<32}{'':>4}{'':>18}{'pairs':>8}{'median / p95':>20}"
          f"{'median / p95':>16}{'median / p95':>16}")
    for case, r in results.items():
        print(f"{case:<32}{r['nv']:>4}{str(r['rows_per_level']):>18}{r['active_pairs']:>8}"
              f"{r['median_ms']:>11.3f} / {r['p95_ms']:.3f}"
              f"{r['update_median_ms']:>8.3f} / {r['update_p95_ms']:.3f}"
              f"{r['build_median_ms']:>8.3f} / {r['build_p95_ms']:.3f}")
    for system, r in rows.items():
        print(f"{system}: collision Jacobian rows of {r['pairs']} pairs: "
              f"{r['vectorised_us']:.1f} us vectorised vs {r['loop_us']:.1f} us per-pair "
              f"pinocchio loop (max difference {r['max_difference']:.1e})")
    for system in SYSTEMS:
        median = results[system]["median_ms"]
        verdict = "met" if median <= TARGET_MS else "NOT met"
        print(f"target median <= {TARGET_MS} ms, {system}: {median:.3f} ms, {verdict}")
    report = {"stack_build": results, "collision_rows": rows}
    if arguments.json:
        text = json.dumps(report, indent=2)
        if not write_outputs(parser.prog, [("--json", lambda: write_text(arguments.json, text))]):
            raise SystemExit(2)
    return report


if __name__ == "__main__":
    sys.exit(run_main("stack_build_speed", main, sys.argv[1:]))
