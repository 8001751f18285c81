"""A campaign: every method on every variant, streamed to ``DIR``, resumable.

:func:`run_campaign` locks the directory, checks that a campaign already there has the same
definition (``campaign.json``), skips the rows ``results.jsonl`` already has, runs the rest
on an engine and appends each row as it comes, then writes ``summary.json`` (and the report,
see :mod:`benchmarks.campaign.report`).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from benchmarks.campaign.runs import METHODS, CampaignConfig
from benchmarks.campaign.store import (
    CampaignDirectoryError,
    DirectoryLock,
    ResultsFile,
    row_key,
)
from benchmarks.campaign.summary import summarise
from benchmarks.campaign.variants import SCENARIOS

PLANTS = ("own", "mujoco")
CONTACTS = ("bilateral", "friction")


class CampaignConfigError(ValueError):
    """The campaign's options are not valid together (the message says which)."""


def check_config(config: CampaignConfig) -> None:
    """Raise :class:`CampaignConfigError` before anything runs for options that cannot work."""
    if config.scenario not in SCENARIOS:
        raise CampaignConfigError(
            f"--scenario must be one of {sorted(SCENARIOS)}, got {config.scenario!r}"
        )
    if isinstance(config.variants, bool) or not isinstance(config.variants, int) or (
        config.variants < 1
    ):
        raise CampaignConfigError(f"--variants must be an integer >= 1, got {config.variants!r}")
    if isinstance(config.seed, bool) or not isinstance(config.seed, int) or config.seed < 0:
        raise CampaignConfigError(f"--seed must be an integer >= 0, got {config.seed!r}")
    if config.plant not in PLANTS:
        raise CampaignConfigError(f"--plant must be one of {PLANTS}, got {config.plant!r}")
    if config.contacts not in CONTACTS:
        raise CampaignConfigError(
            f"--contacts must be one of {CONTACTS}, got {config.contacts!r}"
        )
    if config.contacts == "friction" and config.plant != "mujoco":
        raise CampaignConfigError("--contacts friction needs --plant mujoco")
    if not (config.run_time_budget > 0):
        raise CampaignConfigError(
            f"--run-time-budget must be > 0 [s], got {config.run_time_budget!r}"
        )
    if config.max_iterations is not None and config.max_iterations < 1:
        raise CampaignConfigError(
            f"--max-iterations must be >= 1, got {config.max_iterations!r}"
        )


class ProgressBar:
    """``done/total`` and the ETA on one terminal line; silent when not on a terminal."""

    def __init__(self, total: int, done: int, stream=None) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.total, self.done, self._start_done = total, done, done
        self._start = time.monotonic()

    def update(self, done: int, note: str = "") -> None:
        """Redraw for ``done`` rows."""
        self.done = done
        if not self.enabled:
            return
        new = done - self._start_done
        elapsed = time.monotonic() - self._start
        eta = elapsed / new * (self.total - done) if new else float("nan")
        eta_text = f"{eta / 60:5.1f} min" if eta == eta else "   ?   "
        width = 30
        filled = int(width * done / max(1, self.total))
        self.stream.write(
            f"\r[{'#' * filled:<{width}s}] {done}/{self.total} runs  ETA {eta_text}  {note:30.30s}"
        )
        self.stream.flush()

    def close(self) -> None:
        """End the line."""
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


def _check_definition(directory: Path, config: CampaignConfig) -> None:
    """Write ``campaign.json``, or check that the one there defines the same campaign."""
    path = directory / "campaign.json"
    identity = config.identity()
    if path.exists():
        existing = json.loads(path.read_text())
        different = sorted(k for k in set(identity) | set(existing)
                           if identity.get(k) != existing.get(k))
        if different:
            raise CampaignDirectoryError(
                f"{directory} holds another campaign (it differs in {different}); "
                "resume it with the same options or choose another --out"
            )
        return
    _write_json(path, identity)


def _write_json(path: Path, value: object) -> None:
    """Write a JSON file atomically (a temporary file, then a rename)."""
    temporary = path.with_suffix(path.suffix + ".tmp")
    temporary.write_text(json.dumps(value, indent=2, allow_nan=False))
    os.replace(temporary, path)


def run_campaign(
    config: CampaignConfig,
    directory: str | Path,
    engine,
    *,
    report: bool = True,
    stream=None,
) -> dict:
    """Run the rows of ``config`` that ``directory`` does not have yet, then summarise.

    Args:
        config: The campaign.
        directory: Its output directory (created if missing).
        engine: A :class:`~benchmarks.campaign.engines.LocalEngine` or ``DaskEngine``.
        report: Also write ``report.html`` and the PNG plots.
        stream: Where the progress bar goes (stderr by default; only on a terminal).

    Returns:
        The summary (also written to ``DIR/summary.json``).

    Raises:
        CampaignConfigError: Options that cannot work (before anything runs).
        CampaignDirectoryError: The directory is locked, holds another campaign, or has an
            unreadable row.
    """
    check_config(config)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    with DirectoryLock(directory):
        _check_definition(directory, config)
        results = ResultsFile(directory / "results.jsonl")
        rows = results.load()
        if results.torn:
            print(f"campaign: cut off a torn last line ({len(results.torn)} bytes); its run "
                  "is done again", file=sys.stderr)
        wanted = [(i, m) for i in range(config.variants) for m in METHODS]
        tasks = [task for task in wanted if task not in rows]
        total = len(wanted)
        bar = ProgressBar(total, total - len(tasks), stream)
        bar.update(total - len(tasks))
        start = time.monotonic()
        ran = 0
        complete = False
        try:
            for task, row in engine.run(config, tasks):
                if row_key(row) in rows:  # cannot happen with one writer; never write twice
                    continue
                results.append(row)
                rows[row_key(row)] = row
                ran += 1
                bar.update(bar.done + 1, f"{task[0]} {task[1]}: {row['failure_cause'] or 'ok'}")
            complete = True
        finally:
            # Also when interrupted (Ctrl-C, SIGTERM): the summary of the rows so far.
            bar.close()
            ordered = [rows[task] for task in wanted if task in rows]
            summary = summarise(ordered, config.variants)
            summary.update(
                complete=complete and len(ordered) == total,
                engine=engine.name,
                workers=engine.workers,
                wall_time_s_this_session=time.monotonic() - start,
                runs_this_session=ran,
            )
            _write_json(directory / "summary.json", summary)
            if report and complete:
                from benchmarks.campaign.report import write_report

                write_report(directory, config, ordered, summary)
    return summary
