"""``python -m benchmarks.campaign``: both methods over many randomised problems.

``python -m benchmarks.campaign --scenario three_pa10|two_panda --variants N --seed S
--plant own|mujoco --contacts bilateral|friction --engine local|dask [--workers K]
[--address ADDR] --out DIR [--ranges FILE.toml] [--max-iterations N]
[--run-time-budget S] [--load-filter-time SECONDS] [--animate INDEX]``

Writes ``DIR/results.jsonl`` (one line per run, as it ends; a rerun resumes),
``DIR/summary.json``, ``DIR/report.html`` and its PNG plots; ``--animate INDEX`` writes
``DIR/animations/variant_INDEX.html`` for a variant of the campaign in ``DIR``.
See docs/campaigns.md.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from benchmarks.campaign.campaign import (
    CONTACTS,
    PLANTS,
    CampaignConfigError,
    check_config,
    run_campaign,
)
from benchmarks.campaign.engines import make_engine
from benchmarks.campaign.ranges import RangesError, VariantRanges
from benchmarks.campaign.runs import CampaignConfig
from benchmarks.campaign.store import CampaignDirectoryError
from benchmarks.campaign.variants import SCENARIOS, InvalidVariant
from benchmarks.campaign.worker import config_from_identity


def _config_from_directory(directory: Path) -> CampaignConfig:
    path = directory / "campaign.json"
    if not path.exists():
        raise FileNotFoundError(f"--animate needs a campaign in --out: no {path}")
    return config_from_identity(json.loads(path.read_text()))


def main(argv: Sequence[str] | None = None) -> dict | None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="three_pa10", choices=sorted(SCENARIOS))
    parser.add_argument("--variants", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plant", default="own", choices=PLANTS)
    parser.add_argument("--contacts", default="bilateral", choices=CONTACTS)
    parser.add_argument("--engine", default="local", choices=("local", "dask"))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--address", help="a running dask scheduler, tcp://host:port")
    parser.add_argument("--out", required=True, help="the campaign's directory")
    parser.add_argument("--ranges", help="a TOML file of name = [min, max] over the defaults")
    parser.add_argument("--solver", default="proxsuite", help="hqp backend of the stacks")
    parser.add_argument("--max-iterations", type=int, help="iteration budget of both methods")
    parser.add_argument("--run-time-budget", type=float, default=900.0,
                        help="wall-time budget of one run [s]")
    parser.add_argument("--animate", type=int, metavar="INDEX",
                        help="write the HTML animation of variant INDEX of the campaign in --out")
    parser.add_argument("--no-report", action="store_true", help="skip report.html and plots")
    parser.add_argument("--load-filter-time", type=_positive_seconds, metavar="SECONDS",
                        help="the force reference learns the object's load from the measured "
                        "forces, filtered over SECONDS (PlannerSettings.load_filter_time)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    try:
        if args.animate is not None:
            from benchmarks.campaign.report import animate

            try:
                path = animate(out, _config_from_directory(out), args.animate)
            except InvalidVariant as error:
                parser.error(f"--animate {args.animate}: the variant is invalid: {error}")
            print(f"wrote {path}")
            return None
        ranges = VariantRanges.from_toml(args.ranges) if args.ranges else VariantRanges()
        config = CampaignConfig(
            scenario=args.scenario, variants=args.variants, seed=args.seed, plant=args.plant,
            contacts=args.contacts, ranges=ranges, solver=args.solver,
            max_iterations=args.max_iterations, run_time_budget=args.run_time_budget,
            load_filter_time=args.load_filter_time,
        )
        check_config(config)
        engine = make_engine(args.engine, args.workers, args.address)
    except (RangesError, CampaignConfigError, ValueError, FileNotFoundError) as error:
        parser.error(str(error))
    # A terminated campaign unwinds (its engine kills the worker processes it started).
    signal.signal(signal.SIGTERM, lambda number, frame: sys.exit(128 + number))
    start = time.monotonic()
    try:
        summary = run_campaign(config, out, engine, report=not args.no_report)
    except CampaignDirectoryError as error:
        parser.error(str(error))
    wall = time.monotonic() - start
    for method, m in summary["methods"].items():
        low, high = m["wilson_95"]
        rate = "-" if m["success_rate"] is None else f"{m['success_rate']:.3f}"
        causes = ", ".join(f"{c} {n}" for c, n in m["failures_by_cause"].items() if n)
        print(f"{method:10s} {m['successes']}/{m['trials']} succeeded, rate {rate} "
              f"[{low:.3f}, {high:.3f}] (95% Wilson); failures: {causes or 'none'}")
    paired = summary["paired"]
    print(f"paired over {paired['pairs']} variants: both {paired['both']}, neither "
          f"{paired['neither']}, only iterative {paired['only_iterative']}, only two-stage "
          f"{paired['only_two_stage']}")
    print(f"{summary['runs_this_session']} runs in {wall:.1f} s on {engine.name} with "
          f"{engine.workers} workers; wrote {out / 'summary.json'}")
    return summary


def _positive_seconds(text: str) -> float:
    """``--load-filter-time``'s value: a finite time > 0 [s]."""
    value = float(text)
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite time > 0 [s], got {text!r}")
    return value


if __name__ == "__main__":
    main(sys.argv[1:])
