"""``DIR/report.html`` and its PNG plots (matplotlib), and ``--animate INDEX``."""

from __future__ import annotations

import html
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from benchmarks.campaign.runs import FAILURE_CAUSES, METHODS, CampaignConfig  # noqa: E402

PLOTTED = (
    ("final_position_error_m", "final position error [mm]", 1e3),
    ("min_obstacle_distance_m", "min distance to an obstacle [mm]", 1e3),
    ("force_rms_error_N", "RMS contact-force error [N]", 1.0),
    ("max_closure_error_m", "max closure error [mm]", 1e3),
)


def animation_path(directory: Path, index: int) -> Path:
    """Where ``--animate INDEX`` writes the animation of a variant."""
    return Path(directory) / "animations" / f"variant_{index:04d}.html"


def write_plots(directory: Path, rows: list[dict], summary: dict) -> list[Path]:
    """The three figures: success rates with intervals, failure causes, metric spreads."""
    directory = Path(directory)
    written = []
    methods = summary["methods"]

    figure, axes = plt.subplots(figsize=(5, 3.5))
    rates = [methods[m]["success_rate"] or 0.0 for m in METHODS]
    low = [rate - methods[m]["wilson_95"][0] for m, rate in zip(METHODS, rates, strict=True)]
    high = [methods[m]["wilson_95"][1] - rate for m, rate in zip(METHODS, rates, strict=True)]
    axes.bar(METHODS, rates, yerr=[low, high], capsize=8, color=["tab:blue", "tab:orange"])
    axes.set_ylim(0, 1)
    axes.set_ylabel("success rate (95% Wilson interval)")
    axes.set_title(f"{summary['methods']['iterative']['trials']} valid variants")
    path = directory / "success_rates.png"
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
    written.append(path)

    figure, axes = plt.subplots(figsize=(7, 3.5))
    width = 0.38
    for k, method in enumerate(METHODS):
        counts = [methods[method]["failures_by_cause"][c] for c in FAILURE_CAUSES]
        axes.bar([i + (k - 0.5) * width for i in range(len(FAILURE_CAUSES))], counts, width,
                 label=method)
    axes.set_xticks(range(len(FAILURE_CAUSES)), FAILURE_CAUSES, rotation=20)
    axes.set_ylabel("runs")
    axes.set_title("failures by cause")
    axes.legend()
    path = directory / "failure_causes.png"
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
    written.append(path)

    figure, grid = plt.subplots(1, len(PLOTTED), figsize=(4 * len(PLOTTED), 3.5))
    for axes, (name, label, scale) in zip(grid, PLOTTED, strict=True):
        data = []
        for method in METHODS:
            values = [r["metrics"][name] * scale for r in rows
                      if r["method"] == method and r["metrics"] is not None
                      and r["metrics"][name] is not None]
            data.append(values)
        if any(data):
            axes.boxplot([d if d else [float("nan")] for d in data], tick_labels=METHODS)
        axes.set_title(label, fontsize=9)
    path = directory / "metrics.png"
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
    written.append(path)
    return written


def write_report(directory: Path, config: CampaignConfig, rows: list[dict], summary: dict) -> Path:
    """``DIR/report.html``: the summary, the plots, a link per failing variant."""
    directory = Path(directory)
    images = write_plots(directory, rows, summary)
    methods = summary["methods"]
    lines = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>campaign {html.escape(config.scenario)} seed {config.seed}</title>",
        "<style>body{font-family:sans-serif;margin:2em}td,th{padding:2px 8px;"
        "border-bottom:1px solid #ddd}</style></head><body>",
        f"<h1>Campaign: {html.escape(config.scenario)}, {config.variants} variants, "
        f"seed {config.seed}, plant {config.plant}, contacts {config.contacts}</h1>",
        f"<p>{summary['runs']} runs of {2 * config.variants}; invalid variants: "
        f"{len(summary['invalid_variants'])}.</p>",
        "<table><tr><th>method</th><th>trials</th><th>successes</th><th>rate</th>"
        "<th>95% Wilson</th>" + "".join(f"<th>{c}</th>" for c in FAILURE_CAUSES) + "</tr>",
    ]
    for method in METHODS:
        m = methods[method]
        rate = "-" if m["success_rate"] is None else f"{m['success_rate']:.3f}"
        low, high = m["wilson_95"]
        lines.append(
            f"<tr><td>{method}</td><td>{m['trials']}</td><td>{m['successes']}</td>"
            f"<td>{rate}</td><td>[{low:.3f}, {high:.3f}]</td>"
            + "".join(f"<td>{m['failures_by_cause'][c]}</td>" for c in FAILURE_CAUSES)
            + "</tr>"
        )
    lines.append("</table>")
    paired = summary["paired"]
    lines.append(
        f"<p>Paired, over {paired['pairs']} variants: both succeed {paired['both']}, neither "
        f"{paired['neither']}, only iterative {paired['only_iterative']}, only two-stage "
        f"{paired['only_two_stage']} (exact McNemar p = {paired['mcnemar_exact_p']}).</p>"
    )
    for image in images:
        lines.append(f"<p><img src='{image.name}' alt='{image.stem}'></p>")
    lines.append("<h2>Failing runs</h2><p>Each link opens the variant's animation (both "
                 "methods); make it first with <code>python -m benchmarks.campaign --out "
                 f"{html.escape(str(directory))} --animate INDEX</code>.</p><table>"
                 "<tr><th>variant</th><th>method</th><th>cause</th><th>reason</th></tr>")
    for row in rows:
        if row["success"] or row["failure_cause"] == "invalid":
            continue
        link = animation_path(Path("."), row["index"]).as_posix()
        made = animation_path(directory, row["index"]).exists()
        lines.append(
            f"<tr><td><a href='{link}'>{row['index']}</a>{'' if made else ' (not made yet)'}"
            f"</td><td>{row['method']}</td><td>{row['failure_cause']}</td>"
            f"<td>{html.escape(str(row.get('reason') or ''))[:200]}</td></tr>"
        )
    lines.append("</table><h2>Invalid variants</h2><table>")
    for row in rows:
        if row["failure_cause"] == "invalid" and row["method"] == METHODS[0]:
            lines.append(f"<tr><td>{row['index']}</td><td>{html.escape(row['reason'])}</td></tr>")
    lines.append("</table><h2>summary.json</h2><pre>"
                 + html.escape(json.dumps(summary, indent=1)) + "</pre></body></html>")
    path = directory / "report.html"
    path.write_text("\n".join(lines))
    return path


def animate(directory: Path, config: CampaignConfig, index: int) -> Path:
    """Run both methods of variant ``index`` again and write their HTML animation."""
    from benchmarks.campaign.runs import run_trajectory
    from coop import write_html_animation

    trajectories = {}
    scenario = None
    for method in METHODS:
        scenario, trajectories[method] = run_trajectory(config, index, method)
    return write_html_animation(scenario, trajectories, animation_path(directory, index))
