"""Backends behind one interface: ``make_solver(name).solve(stack)``.

Names:

* ``"proxsuite"``: cascade of proxsuite dense QPs, one warm-started workspace
  per level (:class:`~hqp.solvers.proxsuite_backend.ProxsuiteBackend`).
* ``"qpsolvers:<backend>"``: the same cascade, each level through qpsolvers,
  for every qpsolvers backend installed.
* ``"daqp-hierarchical"``: DAQP's native hierarchy in one call.
* ``"pinv"`` / ``"dls"``: the paper's Algorithm 1, exact or damped: equalities
  only by default, inequality levels through an active set with
  ``inequalities="active_set"``
  (:class:`~hqp.solvers.pseudoinverse.PseudoinverseSolver`).

Every solver says whether it takes inequality levels
(``supports_inequalities``), so that callers need not know the names.
"""

from __future__ import annotations

from typing import Any, Protocol

import qpsolvers

from hqp.exceptions import SolverOptionError
from hqp.solution import Solution
from hqp.solvers.cascade import CascadeOptions, CascadeSolver
from hqp.solvers.daqp_hierarchy import DAQP_SETTINGS, DaqpHierarchicalSolver
from hqp.solvers.proxsuite_backend import ProxsuiteBackend
from hqp.solvers.pseudoinverse import PseudoinverseSolver
from hqp.solvers.qpsolvers_backend import QpsolversBackend
from hqp.stack import Stack

QPSOLVERS_PREFIX = "qpsolvers:"


class HierarchicalSolver(Protocol):
    """What :func:`make_solver` returns.

    Attributes:
        name: The name it was made with.
        supports_inequalities: Whether :meth:`solve` takes inequality levels.
    """

    name: str
    supports_inequalities: bool

    def solve(self, stack: Stack) -> Solution:
        """Solve ``stack`` with strict priorities."""
        ...

    def reset(self) -> None:
        """Drop every workspace kept between calls."""
        ...


def available_solvers() -> list[str]:
    """Names accepted by :func:`make_solver` on this machine."""
    return [
        "proxsuite",
        "daqp-hierarchical",
        "pinv",
        "dls",
        *(QPSOLVERS_PREFIX + name for name in sorted(qpsolvers.available_solvers)),
    ]


_CASCADE_FIELDS = set(CascadeOptions.__dataclass_fields__)


def _split_cascade_options(options: dict[str, Any]) -> tuple[CascadeOptions, dict[str, Any]]:
    cascade = {k: options.pop(k) for k in list(options) if k in _CASCADE_FIELDS}
    return CascadeOptions(**cascade), options


def make_solver(name: str, **options: Any) -> HierarchicalSolver:
    """Create a (possibly stateful) solver.

    Args:
        name: One of :func:`available_solvers`.
        **options: Cascade settings (fields of
            :class:`~hqp.solvers.cascade.CascadeOptions`) and backend settings
            (``eps_abs``, ``max_iter`` for proxsuite; solver keywords for
            qpsolvers backends; DAQP settings; ``rcond``, ``inequalities``
            (``"reject"``, the default, or ``"active_set"``) for pinv and dls,
            and ``bias``, ``error_gain`` for dls).

    Returns:
        An object with ``solve(stack) -> Solution`` and ``reset()``.

    Raises:
        SolverOptionError: Unknown name (the message lists the available ones),
            an option the backend does not take, or a value out of its range.
    """
    options = dict(options)
    if name == "proxsuite":
        cascade, rest = _split_cascade_options(options)
        _reject_unknown(name, rest, {"eps_abs", "max_iter"})
        return CascadeSolver(name, ProxsuiteBackend(**rest), cascade)
    if name.startswith(QPSOLVERS_PREFIX) and name[len(QPSOLVERS_PREFIX) :] in (
        qpsolvers.available_solvers
    ):
        cascade, rest = _split_cascade_options(options)
        backend = QpsolversBackend(name[len(QPSOLVERS_PREFIX) :], **rest)
        return CascadeSolver(name, backend, cascade)
    if name == "daqp-hierarchical":
        _reject_unknown(
            name, options, {"residual_tolerance", "damping", "rank_tolerance", *DAQP_SETTINGS}
        )
        return DaqpHierarchicalSolver(**options)
    if name in ("pinv", "dls"):
        allowed = {"rcond", "residual_tolerance", "inequalities", "damping"}
        if name == "dls":
            allowed |= {"bias", "error_gain"}
        _reject_unknown(name, options, allowed)
        return PseudoinverseSolver(damped=name == "dls", **options)
    raise SolverOptionError(
        f"unknown solver {name!r}; available on this machine: {', '.join(available_solvers())}"
    )


def _reject_unknown(name: str, options: dict[str, Any], allowed: set[str]) -> None:
    unknown = set(options) - allowed
    if unknown:
        raise SolverOptionError(
            f"solver {name!r} does not take option(s) {sorted(unknown)}; "
            f"it takes {sorted(allowed | (_CASCADE_FIELDS if name == 'proxsuite' else set()))}"
        )


def solve(stack: Stack, solver: str = "proxsuite", **options: Any) -> Solution:
    """Solve ``stack`` once with a fresh solver (no warm start kept).

    Args:
        stack: The prioritised stack.
        solver: One of :func:`available_solvers`.
        **options: See :func:`make_solver`.

    Returns:
        The lexicographic optimum.
    """
    return make_solver(solver, **options).solve(stack)


__all__ = [
    "CascadeOptions",
    "CascadeSolver",
    "DaqpHierarchicalSolver",
    "HierarchicalSolver",
    "ProxsuiteBackend",
    "PseudoinverseSolver",
    "QpsolversBackend",
    "available_solvers",
    "make_solver",
    "solve",
]
