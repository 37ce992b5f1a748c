"""Summaries, the Markdown table and the plots of a benchmark run."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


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
        line = (f"| {s['method']} | {s['episodes']} | {s['median_rmse']:.2e} | {s['p90_rmse']:.2e} | "
                f"{s['median_rmse_after_adaptation']:.2e} |")
        if change:
            line += f" {s.get('median_rmse_after_change', float('nan')):.2e} |"
        line += f" {s['median_effort']:.2f} | {s['fallbacks']} | {s['diverged']} |"
        lines.append(line)
    return "\n".join(lines)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_traces(path: Path, results: Sequence[dict[str, Any]], dt: float, title: str) -> Path | None:
    """Tracking error over time per method on the first episode that has traces."""
    traced = [r for r in results if "trace" in r]
    if not traced:
        return None
    episode = min(r["episode"] for r in traced)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for r in sorted((r for r in traced if r["episode"] == episode), key=lambda r: r["method"]):
        e = np.maximum(np.asarray(r["trace"]), 1e-8)
        ax.semilogy(np.arange(1, len(e) + 1) * dt, e, label=r["method"], lw=1)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tracking error (rad, RMS over tracked joints)")
    ax.set_title(f"{title}: episode {episode}")
    ax.legend(ncol=3, fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_distribution(path: Path, results: Sequence[dict[str, Any]], methods: Sequence[str], title: str) -> Path:
    """Box plot of the per-episode RMSE per method (log scale)."""
    plt = _pyplot()
    data, labels = [], []
    for m in methods:
        v = [r["rmse"] for r in results if r["method"] == m]
        if v:
            data.append(v)
            labels.append(m)
    fig, ax = plt.subplots(figsize=(max(5, 0.9 * len(labels) + 2), 4.5))
    ax.boxplot(data, whis=(10, 90))
    ax.set_xticks(range(1, len(labels) + 1), labels)
    ax.set_yscale("log")
    ax.set_ylabel("episode RMSE (rad)")
    ax.set_title(title)
    ax.grid(True, which="both", axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def sweep_summary(results: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Median RMSE after adaptation per (method, shots)."""
    groups: dict[tuple[str, int], list[float]] = defaultdict(list)
    for r in results:
        groups[(r["method"], int(r["shots"]))].append(r["rmse_after_adaptation"])
    return [
        {"method": m, "shots": k, "median_rmse_after_adaptation": float(np.median(v)), "episodes": len(v)}
        for (m, k), v in sorted(groups.items())
    ]


def plot_sweep(path: Path, sweep: Sequence[dict[str, Any]], title: str) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for m in sorted({s["method"] for s in sweep}):
        pts = sorted((s["shots"], s["median_rmse_after_adaptation"]) for s in sweep if s["method"] == m)
        ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o-", label=m)
    ax.set_xlabel("shots K")
    ax.set_ylabel("median RMSE after adaptation (rad)")
    ax.set_title(title)
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
