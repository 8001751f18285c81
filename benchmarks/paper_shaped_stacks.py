"""Slowly varying sequences of stacks shaped like the paper's (Section IV.A).

Levels, in decreasing priority: contact equalities (3 rows per arm), joint-limit
inequalities (unit rows on the actuated joints, both sides finite), collision
inequalities (one-sided velocity-damper rows, part of them inactive with
``+inf``), object-goal equalities (6 rows). Matrices and bounds drift smoothly
from one problem to the next, as they do along a planner's trajectory, and
the bounds are set so that, as near the obstacle in the paper's experiment, a
few joint-limit and collision rows bind at a time (about 5 at the goal level's
optimum).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

import hqp


def level_sizes(n: int) -> dict[str, int]:
    """Rows per level for ``n`` variables (``n = 27``: 9, 21, 20, 6)."""
    arms = max(2, round((n - 6) / 7))
    return {
        "contacts": 3 * arms,
        "joint_limits": n - 6,
        "collisions": int(np.ceil(20 * n / 27)),
        "goal": 6,
    }


def paper_shaped_stacks(n: int = 27, count: int = 1000, seed: int = 0) -> Iterator[hqp.Stack]:
    """Yield ``count`` slowly varying 4-level stacks with ``n`` variables.

    Args:
        n: Number of variables (the system's nv; the last 6 are the object's).
        count: Number of stacks.
        seed: Random seed (the sequence is deterministic for a seed).

    Yields:
        ``hqp.Stack`` objects, one per planner step.
    """
    rng = np.random.default_rng(seed)
    sizes = level_sizes(n)
    m_c, m_j, m_d, m_g = (sizes[k] for k in ("contacts", "joint_limits", "collisions", "goal"))

    def drifting(shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return rng.standard_normal(shape), rng.standard_normal(shape), rng.standard_normal(shape)

    contact = drifting((m_c, n))
    goal = drifting((m_g, n))
    collision = drifting((m_d, n))
    joint_rows = np.eye(n)[: n - 6]  # actuated joints come first, the object last
    q_phase = rng.uniform(0, 2 * np.pi, m_j)
    d_phase = rng.uniform(0, 2 * np.pi, m_d)
    goal_target = rng.standard_normal(m_g)
    contact_target = rng.standard_normal(m_c)

    for step in range(count):
        t = 2e-3 * step  # slow: the matrices turn by a few percent over 1000 steps
        s, c = np.sin(t), np.cos(t)

        def at(parts: tuple[np.ndarray, ...], s: float = s, c: float = c) -> np.ndarray:
            return parts[0] + 0.2 * s * parts[1] + 0.2 * (1 - c) * parts[2]

        # Joint-limit velocity bounds (k (q_lim - q)/dt, capped by the velocity
        # limit): most joints are far from their limits; the distance of a few
        # oscillates down to almost zero, so they bind now and then.
        near = 0.02 + 0.5 * (1 + np.sin(q_phase + 5 * t))
        margin = np.where(np.arange(m_j) % 7 == 3, near, 2.0)
        lower_j, upper_j = -margin, margin
        # Collision rows: C qdot <= xi (d - d_s)/(d_i - d_s) within the influence
        # distance d_i, +inf beyond: about a quarter of the pairs are within it.
        distance = 0.5 * (1 + np.sin(d_phase + 3 * t))  # in units of d_i
        upper_d = np.where(distance < 0.25, 2.0 * distance, np.inf)
        yield hqp.Stack(
            [
                hqp.Level([hqp.Equality(at(contact), 0.01 * s * contact_target, "contacts")]),
                hqp.Level([hqp.Inequality(joint_rows, lower_j, upper_j, "joint_limits")]),
                hqp.Level(
                    [hqp.Inequality(at(collision), np.full(m_d, -np.inf), upper_d, "collisions")]
                ),
                hqp.Level([hqp.Equality(at(goal), (1 + 0.3 * c) * goal_target, "goal")]),
            ]
        )
