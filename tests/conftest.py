"""Shared fixtures: every hqp backend, with tolerances per solver family; the scenarios."""

from __future__ import annotations

import pytest

import coop
import hqp

ALL_SOLVERS = hqp.available_solvers()
QP_SOLVERS = [name for name in ALL_SOLVERS if hqp.make_solver(name).supports_inequalities]
EQUALITY_ONLY = [name for name in ALL_SOLVERS if name not in QP_SOLVERS]
# First-order methods stop at looser accuracies by nature.
FIRST_ORDER = {"qpsolvers:osqp", "qpsolvers:scs"}


def solver_tolerance(name: str) -> float:
    """Agreement expected of a backend against an exact reference."""
    return 1e-3 if name in FIRST_ORDER else 1e-6


@pytest.fixture(params=QP_SOLVERS)
def qp_solver(request: pytest.FixtureRequest) -> str:
    """Every backend that takes inequalities."""
    return request.param


@pytest.fixture(params=EQUALITY_ONLY)
def equality_only_solver(request: pytest.FixtureRequest) -> str:
    """Every backend that takes equalities only (unless asked for an active set)."""
    return request.param


@pytest.fixture(params=[name for name in ALL_SOLVERS if name != "dls"])
def exact_solver(request: pytest.FixtureRequest) -> str:
    """Every backend that computes the exact lexicographic optimum (dls is damped)."""
    return request.param


# The scenarios, one per test module (module scope: a module's tests share it, modules do not).
@pytest.fixture(scope="module")
def three_pa10() -> coop.Scenario:
    return coop.three_pa10()


@pytest.fixture(scope="module")
def two_panda() -> coop.Scenario:
    return coop.two_panda()


@pytest.fixture(scope="module")
def wall() -> coop.Scenario:
    return coop.pa10_wall()
