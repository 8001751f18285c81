"""Whether a contact point is within its arm's reach: :func:`find_unreachable_contact`.

A cheap necessary condition, checked before any search (the initial configuration) and on
every goal and via point of a scenario: a contact point farther from its arm's first joint
than the chain's length can never be touched.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from coop.model.collision_pairs import joint_reach
from coop.model.system import ContactInfo, CooperativeSystem


class Unreachable(NamedTuple):
    """A contact point beyond its arm's reach bound.

    Attributes:
        contact: The contact.
        distance: Distance of its point (of its plane, for a frictionless contact) from the
            arm's first joint [m].
        reach: The arm's reach bound [m].
    """

    contact: ContactInfo
    distance: float
    reach: float


def find_unreachable_contact(
    system: CooperativeSystem, object_placement: pin.SE3 | None = None
) -> Unreachable | None:
    """The first contact whose point no configuration of its arm can touch, if any.

    The bound is the chain's: the tip is at most the sum of the link lengths (the joint
    placements' translations, then the tip frame's) from the arm's first joint, whose
    origin is fixed in the world; revolute joints only rotate about their own origin. A
    chain with another kind of joint has no bound. Passing the bound is necessary, not
    sufficient: joint limits and collisions may still forbid the grasp.

    Args:
        system: The system.
        object_placement: Pose of the object in the world (its initial placement if
            ``None``); contacts on obstacles are where they are.

    Returns:
        The first contact out of reach, with its distance and the bound, or ``None``.
    """
    model = system.model
    reach = joint_reach(model)
    if system.object is not None and object_placement is None:
        object_placement = system.object.placement
    for contact in system.contacts:
        arm = system.arms[contact.arm]
        first = arm.joint_ids[0]
        tip = model.frames[arm.tip_frame_id].placement.translation
        bound = reach[arm.tip_joint_id] - reach[first] + float(np.linalg.norm(tip))
        if model.parents[first] != 0 or not np.isfinite(bound):
            continue  # no bound: the arm's root moves, or a joint is not revolute
        if contact.surface == "object":
            surface = object_placement
        else:
            surface = next(o.placement for o in system.obstacles if o.name == contact.surface)
        offset = surface.act(np.asarray(contact.point, dtype=float))
        offset = offset - model.jointPlacements[first].translation
        if contact.kind == "frictionless":  # the tip may touch the plane anywhere
            distance = abs(float((surface.rotation @ contact.normal) @ offset))
        else:
            distance = float(np.linalg.norm(offset))
        if distance > bound:
            return Unreachable(contact, distance, float(bound))
    return None
