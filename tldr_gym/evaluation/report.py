"""Summaries, the Markdown table and the plots of a benchmark run.

Every plot draws a method in the same colour (:func:`method_colour`): a fixed, documented one
for each of the benchmark's methods, a deterministic one for any other name. The plots are built
on :class:`matplotlib.figure.Figure` (no pyplot, no global backend switch); each ``plot_*``
writes a PNG and each ``*_figure`` returns the figure for inspection.
"""

from __future__ import annotations

import colorsys
import hashlib
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: The colour of each known method, in legend order. Black and grey for the references (the true
#: model, the nominal model), earthy brown for the model-free PD law, blue for the classical
#: adaptive regressor, red for TLDR (the most salient, and drawn thickest and on top), and
#: well-separated hues for the other learners and the RL baselines.
METHOD_COLOURS: dict[str, str] = {
    "oracle": "#000000",  # black
    "nominal": "#a0a0a0",  # grey
    "pd": "#8c564b",  # brown
    "regressor": "#1f77b4",  # blue
    "tldr": "#d62728",  # red
    "maml": "#2ca02c",  # green
    "anil": "#7b2fbf",  # purple
    "coda": "#ff7f0e",  # orange
    "sac": "#17becf",  # cyan
    "ppo": "#e377c2",  # pink
}
SALIENT_METHOD = "tldr"
_LINE_WIDTH, _SALIENT_LINE_WIDTH = 1.1, 2.2


def summarise(results: Sequence[dict[str, Any]], methods: Sequence[str]) -> list[dict[str, Any]]:
    """Per method: median and 90th-percentile RMSE, median RMSE after adaptation, and more."""
    by_method: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in results:
        by_method[r["method"]].append(r)
    rows = []
    for m in methods:
        rs = by_method.get(m, [])
        if not rs:
            continue
        rmse = np.array([r["rmse"] for r in rs])
        after = np.array([r["rmse_after_adaptation"] for r in rs])
        row = {
            "method": m,
            "median_rmse": float(np.median(rmse)),
            "p90_rmse": float(np.percentile(rmse, 90)),
            "median_rmse_after_adaptation": float(np.median(after)),
            "median_effort": float(np.median([r["effort"] for r in rs])),
            "episodes": len(rs),
            "fallbacks": int(sum(r.get("fallbacks", 0) for r in rs)),
            "warnings": int(sum(r.get("warnings", 0) for r in rs)),
            "diverged": int(sum(bool(r.get("diverged")) for r in rs)),
        }
        if any("rmse_after_change" in r for r in rs):
            row["median_rmse_after_change"] = float(np.median([r["rmse_after_change"] for r in rs]))
        rows.append(row)
    return rows


def markdown_table(summary: Sequence[dict[str, Any]], title: str | None = None) -> str:
    change = any("median_rmse_after_change" in s for s in summary)
    head = "| method | episodes | median RMSE (rad) | p90 RMSE (rad) | median RMSE after adaptation (rad) |"
    sep = "|---|---:|---:|---:|---:|"
    if change:
        head += " median RMSE after payload (rad) |"
        sep += "---:|"
    head += " median effort (N m) | fallbacks | diverged |"
    sep += "---:|---:|---:|"
    lines = ([f"**{title}**", ""] if title else []) + [head, sep]
    for s in summary:
        line = (
            f"| {s['method']} | {s['episodes']} | {s['median_rmse']:.2e} | {s['p90_rmse']:.2e} | "
            f"{s['median_rmse_after_adaptation']:.2e} |"
        )
        if change:
            line += f" {s.get('median_rmse_after_change', float('nan')):.2e} |"
        line += f" {s['median_effort']:.2f} | {s['fallbacks']} | {s['diverged']} |"
        lines.append(line)
    return "\n".join(lines)


def method_colour(name: str) -> str:
    """The colour (``#rrggbb``) every plot uses for method ``name``.

    Known methods get their entry of :data:`METHOD_COLOURS`; any other name a colour derived
    from its SHA-256 (the same in every run and process), a muted hue that keeps clear of the
    saturated fixed colours."""
    if name in METHOD_COLOURS:
        return METHOD_COLOURS[name]
    digest = hashlib.sha256(name.encode("utf-8")).digest()
    hue = int.from_bytes(digest[:4], "big") / 2**32
    r, g, b = colorsys.hsv_to_rgb(hue, 0.45, 0.55)
    return "#{:02x}{:02x}{:02x}".format(*(round(255 * c) for c in (r, g, b)))


def method_order(names: Sequence[str]) -> list[str]:
    """``names`` deduplicated, the known methods first in :data:`METHOD_COLOURS` order, the
    others after them alphabetically (the legends' order)."""
    known = list(METHOD_COLOURS)
    unique = list(dict.fromkeys(names))
    return sorted(unique, key=lambda m: (known.index(m), "") if m in known else (len(known), m))


def _line_style(name: str) -> dict[str, Any]:
    salient = name == SALIENT_METHOD
    return {
        "color": method_colour(name),
        "lw": _SALIENT_LINE_WIDTH if salient else _LINE_WIDTH,
        "zorder": 3 if salient else 2,
    }


def _new_figure(figsize: tuple[float, float]) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=figsize)


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=120, bbox_inches="tight")
    return path


def traces_figure(results: Sequence[dict[str, Any]], dt: float, title: str) -> Figure | None:
    """Tracking error over time per method on the first episode that has traces (None if no
    result has a trace)."""
    traced = [r for r in results if "trace" in r]
    if not traced:
        return None
    episode = min(r["episode"] for r in traced)
    by_method = {r["method"]: r for r in traced if r["episode"] == episode}
    fig = _new_figure((8, 4.5))
    ax = fig.subplots()
    for m in method_order(list(by_method)):
        e = np.maximum(np.asarray(by_method[m]["trace"]), 1e-8)
        ax.semilogy(np.arange(1, len(e) + 1) * dt, e, label=m, **_line_style(m))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tracking error (rad, RMS over tracked joints;\nfloored at 1e-8 for the log scale)")
    ax.set_title(f"{title}: episode {episode}")
    ax.legend(ncol=3, fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    return fig


def plot_traces(path: Path, results: Sequence[dict[str, Any]], dt: float, title: str) -> Path | None:
    """Write :func:`traces_figure` to ``path`` (a PNG); None if no result has a trace."""
    fig = traces_figure(results, dt, title)
    return None if fig is None else _save(fig, path)


def distribution_figure(results: Sequence[dict[str, Any]], methods: Sequence[str], title: str) -> Figure:
    """Box plot of the per-episode RMSE per method (log scale), one colour per method, in the
    order of ``methods``; the legend says what the box, the line, the whiskers and the points are."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    data, labels = [], []
    for m in dict.fromkeys(methods):
        v = [r["rmse"] for r in results if r["method"] == m]
        if v:
            data.append(v)
            labels.append(m)
    fig = _new_figure((max(5, 0.9 * len(labels) + 2), 4.5))
    ax = fig.subplots()
    if data:
        boxes = ax.boxplot(
            data,
            whis=(10, 90),
            patch_artist=True,
            medianprops={"color": "black", "lw": 1.6},
            flierprops={"marker": "o", "markersize": 3, "markerfacecolor": "none"},
        )
        for i, m in enumerate(labels):
            colour = method_colour(m)
            boxes["boxes"][i].set(facecolor=colour, alpha=0.45, edgecolor=colour)
            for artist in boxes["whiskers"][2 * i : 2 * i + 2] + boxes["caps"][2 * i : 2 * i + 2]:
                artist.set(color=colour, lw=_SALIENT_LINE_WIDTH if m == SALIENT_METHOD else _LINE_WIDTH)
            boxes["fliers"][i].set(markeredgecolor=colour)
        ax.set_xticks(range(1, len(labels) + 1), labels)
        for tick, m in zip(ax.get_xticklabels(), labels):
            tick.set_color(method_colour(m))
        ax.set_yscale("log")
    grey = "#555555"
    ax.legend(
        handles=[
            Patch(facecolor=grey, alpha=0.45, edgecolor=grey, label="box: 25th to 75th percentile"),
            Line2D([], [], color="black", lw=1.6, label="line: median"),
            Line2D([], [], color=grey, lw=_LINE_WIDTH, label="whiskers: 10th to 90th percentile"),
            Line2D(
                [],
                [],
                color=grey,
                marker="o",
                markersize=3,
                markerfacecolor="none",
                ls="none",
                label="points: episodes beyond the whiskers",
            ),
        ],
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize=8,
        title="per method",
        title_fontsize=8,
    )
    ax.set_ylabel("episode RMSE (rad)")
    ax.set_title(title)
    ax.grid(True, which="both", axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


def plot_distribution(path: Path, results: Sequence[dict[str, Any]], methods: Sequence[str], title: str) -> Path:
    """Write :func:`distribution_figure` to ``path`` (a PNG)."""
    return _save(distribution_figure(results, methods, title), path)


def sweep_summary(results: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Median RMSE after adaptation per (method, shots)."""
    groups: dict[tuple[str, int], list[float]] = defaultdict(list)
    for r in results:
        groups[(r["method"], int(r["shots"]))].append(r["rmse_after_adaptation"])
    return [
        {"method": m, "shots": k, "median_rmse_after_adaptation": float(np.median(v)), "episodes": len(v)}
        for (m, k), v in sorted(groups.items())
    ]


def sweep_figure(sweep: Sequence[dict[str, Any]], title: str) -> Figure:
    """Median RMSE after adaptation against the shots K per method (log-log), the K axis
    ticked at the swept K values and labelled with them as integers."""
    from matplotlib.ticker import NullLocator

    fig = _new_figure((6, 4.5))
    ax = fig.subplots()
    for m in method_order([s["method"] for s in sweep]):
        pts = sorted((int(s["shots"]), s["median_rmse_after_adaptation"]) for s in sweep if s["method"] == m)
        ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o-", label=m, markersize=4, **_line_style(m))
    shots = sorted({int(s["shots"]) for s in sweep})
    if shots:
        ax.set_xticks(shots, [str(k) for k in shots])
        ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xlabel("shots K")
    ax.set_ylabel("median RMSE after adaptation (rad)")
    ax.set_title(title)
    if sweep:
        ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    return fig


def plot_sweep(path: Path, sweep: Sequence[dict[str, Any]], title: str) -> Path:
    """Write :func:`sweep_figure` to ``path`` (a PNG)."""
    return _save(sweep_figure(sweep, title), path)
