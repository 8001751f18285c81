"""``DIR/summary.json``: success rates with Wilson intervals, causes, metric spreads, pairs."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable

import numpy as np
from scipy.stats import binomtest

from benchmarks.campaign.runs import FAILURE_CAUSES, METHODS

Z_95 = 1.959963984540054
"""The standard normal quantile of a two-sided 95% interval."""

SPREAD_METRICS = (
    "final_position_error_m",
    "final_orientation_error_rad",
    "min_obstacle_distance_m",
    "min_pair_distance_m",
    "collision_steps",
    "contact_loss_steps",
    "max_closure_error_m",
    "force_rms_error_N",
    "max_joint_limit_excess_rad",
    "torque_saturation_steps",
    "iterations",
    "separation_steps",
    "cone_violation_steps",
    "min_cone_margin_N",
    "max_slip_m",
    "slip_distance_m",
)
"""The metrics whose median and p95 the summary gives (over the runs that have metrics)."""


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95% by default).

    Args:
        successes: Successes, 0 <= successes <= trials.
        trials: Trials (0 gives ``(0, 1)``: nothing is known).
        z: The normal quantile.

    Returns:
        ``(low, high)`` within [0, 1].
    """
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


def _spread(values: list[float]) -> dict:
    finite = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if not finite.size:
        return {"n": 0, "median": None, "p95": None}
    return {
        "n": int(finite.size),
        "median": float(np.median(finite)),
        "p95": float(np.percentile(finite, 95)),
    }


def summarise(rows: Iterable[dict], variants: int) -> dict:
    """The summary of a campaign's rows.

    Success rates count every valid variant's run (an invalid variant is no trial of a
    method; its count is given apart). The paired comparison is over the variants where
    both methods ran.

    Args:
        rows: The result rows.
        variants: The campaign's number of variants (to say how many are done).

    Returns:
        JSON-ready: ``runs``, ``methods`` (per method: trials, successes, rate, Wilson 95%
        interval, failures by cause, metric medians and p95s, wall times), ``paired``.
    """
    rows = list(rows)
    by_method = {method: [r for r in rows if r["method"] == method] for method in METHODS}
    invalid = sorted({r["index"] for r in rows if r["failure_cause"] == "invalid"})
    methods = {}
    for method, runs in by_method.items():
        valid = [r for r in runs if r["failure_cause"] != "invalid"]
        successes = sum(bool(r["success"]) for r in valid)
        low, high = wilson_interval(successes, len(valid))
        causes = Counter(r["failure_cause"] for r in runs if not r["success"])
        measured = [r for r in valid if r["metrics"] is not None]
        methods[method] = {
            "runs": len(runs),
            "trials": len(valid),
            "successes": successes,
            "success_rate": successes / len(valid) if valid else None,
            "wilson_95": [low, high],
            "failures_by_cause": {cause: causes.get(cause, 0) for cause in FAILURE_CAUSES},
            "metrics": {
                name: _spread([r["metrics"].get(name) for r in measured])
                for name in SPREAD_METRICS
            },
            "run_wall_time_s": _spread(
                [r["timing"]["run_wall_time_s"] for r in measured if r["timing"]]
            ),
            "failing_variants": sorted(
                r["index"] for r in valid if not r["success"]
            ),
        }
    return {
        "variants": variants,
        "variants_done": len({r["index"] for r in rows}),
        "runs": len(rows),
        "invalid_variants": invalid,
        "methods": methods,
        "paired": paired_comparison(rows),
    }


def paired_comparison(rows: Iterable[dict]) -> dict:
    """On the variants both methods ran: who succeeded where the other failed.

    Returns:
        Counts ``both``, ``neither``, ``only_iterative``, ``only_two_stage``, the number of
        pairs, the variants of each discordant kind, and the exact two-sided binomial
        (McNemar) p-value of the discordant pairs.
    """
    outcome: dict[int, dict[str, bool]] = {}
    for row in rows:
        if row["failure_cause"] == "invalid":
            continue
        outcome.setdefault(row["index"], {})[row["method"]] = bool(row["success"])
    pairs = {i: o for i, o in outcome.items() if set(o) == set(METHODS)}
    only_iterative = sorted(i for i, o in pairs.items() if o["iterative"] and not o["two_stage"])
    only_two_stage = sorted(i for i, o in pairs.items() if o["two_stage"] and not o["iterative"])
    discordant = len(only_iterative) + len(only_two_stage)
    p_value = (
        float(binomtest(len(only_iterative), discordant, 0.5).pvalue) if discordant else None
    )
    return {
        "pairs": len(pairs),
        "both": sum(o["iterative"] and o["two_stage"] for o in pairs.values()),
        "neither": sum(not o["iterative"] and not o["two_stage"] for o in pairs.values()),
        "only_iterative": len(only_iterative),
        "only_two_stage": len(only_two_stage),
        "only_iterative_variants": only_iterative,
        "only_two_stage_variants": only_two_stage,
        "mcnemar_exact_p": p_value,
    }
