"""``python -m benchmarks.campaign.identity``: are the rows bit-identical across engines?

Runs one short campaign on the ``local`` engine and on a dask ``LocalCluster`` (each with
``--workers`` processes), then every task again alone (:func:`run_isolated`), and prints,
row by row, ``identical`` or the values that differ (timings aside). Exits with 1 if any
differ. The check of issue 10's claim on any machine, e.g.::

    python -m benchmarks.campaign.identity --variants 3 --seed 5 --max-iterations 150
    python -m benchmarks.campaign.identity --plant mujoco --contacts friction
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from benchmarks.campaign.campaign import CONTACTS, PLANTS, run_campaign
from benchmarks.campaign.engines import DaskEngine, LocalEngine
from benchmarks.campaign.runs import CampaignConfig
from benchmarks.campaign.worker import run_isolated


def _leaves(value: object, path: str = "") -> dict[str, object]:
    """Every scalar of a row by its path (``.metrics.iterations``)."""
    if isinstance(value, dict):
        items = [(f"{path}.{key}", value[key]) for key in sorted(value)]
    elif isinstance(value, list):
        items = [(f"{path}[{i}]", item) for i, item in enumerate(value)]
    else:
        return {path: value}
    leaves: dict[str, object] = {}
    for where, item in items:
        leaves.update(_leaves(item, where))
    return leaves


def differences(row: dict, reference: dict) -> list[str]:
    """The values of ``row`` that are not bit-identical to ``reference`` (timings aside)."""
    a = _leaves({k: v for k, v in row.items() if k != "timing"})
    b = _leaves({k: v for k, v in reference.items() if k != "timing"})
    out = []
    for path in sorted(set(a) | set(b)):
        x, y = a.get(path), b.get(path)
        same = type(x) is type(y) and (x.hex() == y.hex() if isinstance(x, float) else x == y)
        if not same:
            out.append(f"{path}: {x!r} != {y!r}")
    return out


def _rows(directory: Path) -> dict[tuple[int, str], dict]:
    rows = [json.loads(line) for line in (directory / "results.jsonl").read_text().splitlines()]
    return {(row["index"], row["method"]): row for row in rows}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="three_pa10")
    parser.add_argument("--variants", type=int, default=3)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--max-iterations", type=int, default=150)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--plant", default="own", choices=PLANTS)
    parser.add_argument("--contacts", default="bilateral", choices=CONTACTS)
    args = parser.parse_args(argv)
    config = CampaignConfig(scenario=args.scenario, variants=args.variants, seed=args.seed,
                            max_iterations=args.max_iterations, plant=args.plant,
                            contacts=args.contacts)
    base = Path(tempfile.mkdtemp(prefix="identity-"))
    run_campaign(config, base / "local", LocalEngine(args.workers), report=False)
    run_campaign(config, base / "dask", DaskEngine(args.workers), report=False)
    local, dask = _rows(base / "local"), _rows(base / "dask")
    alone = {key: run_isolated(config, *key, timeout=config.run_time_budget + 60) for key in local}
    differing = 0
    for name, rows in (("dask", dask), ("alone", alone)):
        for key in sorted(local):
            found = differences(rows[key], local[key])
            differing += bool(found)
            print(f"{name:5s} {key[0]:3d} {key[1]:9s} against local: "
                  + ("identical" if not found else "; ".join(found[:4])))
    print(f"{2 * len(local) - differing} of {2 * len(local)} rows bit-identical ({base})")
    return 1 if differing else 0


if __name__ == "__main__":
    sys.exit(main())
