"""Which geometry pairs of a cooperative system can ever come close: reach bounds.

Every pair between two arms, or between an arm and a static obstacle, is a candidate; a pair
is dropped only when it provably stays farther apart than a margin for every configuration.
The proof is a reach bound: a point fixed on the link after joint ``j`` is at most
``sum(|joint placement translation|)`` along the chain from the arm's root origin, because
revolute joints only rotate about their own origin. Chains with another kind of joint get an
infinite reach and are never pruned.
"""

from __future__ import annotations

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

Array = npt.NDArray[np.float64]

_ROTATIONAL = {
    "JointModelRX",
    "JointModelRY",
    "JointModelRZ",
    "JointModelRevoluteUnaligned",
    "JointModelRUBX",
    "JointModelRUBY",
    "JointModelRUBZ",
    "JointModelRevoluteUnboundedUnaligned",
    "JointModelSpherical",
    "JointModelSphericalZYX",
}


def bounding_sphere(shape: coal.CollisionGeometry, placement: pin.SE3) -> tuple[Array, float]:
    """Sphere enclosing ``shape`` placed at ``placement``.

    Args:
        shape: A coal geometry, in its own frame.
        placement: Its placement in the parent frame.

    Returns:
        ``(centre, radius)``: centre in the parent frame, shape (3,) [m], radius [m].
    """
    shape.computeLocalAABB()
    centre = placement.act(np.asarray(shape.aabb_center, dtype=float))
    return centre, float(shape.aabb_radius)


def joint_reach(model: pin.Model) -> Array:
    """Upper bound of each joint origin's distance from the root origin, over all ``q``.

    Args:
        model: A fixed-base model.

    Returns:
        Reach per joint [m], shape (njoints,); ``inf`` below a non-rotational joint.
    """
    reach = np.zeros(model.njoints)
    for j in range(1, model.njoints):
        parent = model.parents[j]
        # A non-rotational joint (prismatic, free-flyer...) moves its children unboundedly.
        own = 0.0 if model.joints[parent].shortname() in _ROTATIONAL or parent == 0 else np.inf
        reach[j] = reach[parent] + own + float(np.linalg.norm(model.jointPlacements[j].translation))
    return reach


def geometry_reach(model: pin.Model, collision_model: pin.GeometryModel) -> Array:
    """Upper bound of the distance of any point of each geometry from the root origin.

    Args:
        model: A fixed-base model.
        collision_model: Its geometries.

    Returns:
        Reach per geometry [m], shape (ngeoms,).
    """
    reach = joint_reach(model)
    out = np.empty(collision_model.ngeoms)
    for g, obj in enumerate(collision_model.geometryObjects):
        centre, radius = bounding_sphere(obj.geometry, obj.placement)
        joint = obj.parentJoint
        own = np.inf if joint and model.joints[joint].shortname() not in _ROTATIONAL else 0.0
        out[g] = reach[joint] + own + float(np.linalg.norm(centre)) + radius
    return out


def can_come_close(
    centre_a: npt.ArrayLike, reach_a: float, centre_b: npt.ArrayLike, reach_b: float, margin: float
) -> bool:
    """Whether two bodies bounded by balls around fixed centres may come within ``margin``.

    Args:
        centre_a: Centre of the first ball (an arm's root, or a static body's centre) [m].
        reach_a: Its radius [m] (``inf`` allowed).
        centre_b: Centre of the second ball [m].
        reach_b: Its radius [m].
        margin: Distance [m] under which the pair matters.

    Returns:
        ``False`` only when the balls, grown by ``margin``, are disjoint.
    """
    gap = float(np.linalg.norm(np.asarray(centre_a) - np.asarray(centre_b)))
    return gap <= reach_a + reach_b + margin
