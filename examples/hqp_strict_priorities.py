# /// script
# dependencies = ["coop-hqp"]
# ///
"""Strict priorities with inequalities at any level, on every backend of this machine."""

from __future__ import annotations

import argparse

import numpy as np

import hqp


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "--headless", action="store_true",
        help="accepted as by every example (tests/test_examples.py); this one only prints",
    )
    parser.parse_args()
    stack = hqp.Stack(
        [
            # Top priority: x1 + x2 + x3 = 1 and x1 <= 0.2.
            hqp.Level(
                [
                    hqp.Equality([[1.0, 1.0, 1.0]], [1.0], "sum"),
                    hqp.Inequality([[1.0, 0.0, 0.0]], [-np.inf], [0.2], "cap"),
                ],
                "hard",
            ),
            # Then keep x2 between 0.5 and 0.6 (a band, as a joint limit would be).
            hqp.Level([hqp.Inequality([[0.0, 1.0, 0.0]], [0.5], [0.6], "band")], "band"),
            # Lowest: a wish the levels above do not let it meet.
            hqp.Level([hqp.Equality(np.eye(3), [1.0, 1.0, 1.0], "ones")], "wish"),
        ],
        lb=-np.ones(3),  # hard bounds hold at every level  [same units as x]
        ub=np.ones(3),
    )
    for name in hqp.available_solvers():
        try:
            solution = hqp.solve(stack, solver=name)
        except hqp.UnsupportedTask as error:  # pinv / dls take equalities only
            print(f"{name:24s} {error}")
            continue
        residuals = ", ".join(f"{level.residual:.4f}" for level in solution.levels)
        print(f"{name:24s} x = {np.round(solution.x, 4)}  residuals [{residuals}]  "
              f"{1e3 * solution.solve_time:.3f} ms")


if __name__ == "__main__":
    main()
