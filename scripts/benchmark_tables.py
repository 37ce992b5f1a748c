"""Compact Markdown table of a control benchmark run (``tldr-gym benchmark`` / ``make benchmark``).

    python scripts/benchmark_tables.py runs/benchmark > docs/results/control/tables.md

One row per method, one column per env and split. First the headline: the median steady RMSE
(rad, the second half of each episode, where the model's own error shows) with its 95%
bootstrap interval over episodes; then the median RMSE over the whole episode, with the median
RMSE after adaptation in brackets for the adaptive methods; then the median closed-loop torque
error of each model; then one table per shots sweep (the adaptive methods' median RMSE after
adaptation against K). The best method of each column is in bold, whichever it is.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from tldr_gym.evaluation.methods import adaptive_methods


def table(summaries: dict, methods: list[str], key: str, fmt) -> None:
    """One row per method, one column per case: ``fmt(row)`` of each, the lowest ``row[key]`` bold."""
    columns = list(summaries)
    best = {c: min((r[key] for r in summaries[c] if r.get(key) is not None), default=None) for c in columns}
    print("| method | " + " | ".join(columns) + " |")
    print("|---|" + "---:|" * len(columns))
    for method in methods:
        cells = []
        for column in columns:
            row = next((r for r in summaries[column] if r["method"] == method), None)
            if row is None or row.get(key) is None:
                cells.append("")
                continue
            cell = fmt(row)
            cells.append(f"**{cell}**" if row[key] == best[column] else cell)
        print(f"| {method} | " + " | ".join(cells) + " |")


def main(run: Path) -> None:
    summaries = json.loads((run / "summary.json").read_text())["summaries"]
    methods = list(dict.fromkeys(row["method"] for rows in summaries.values() for row in rows))
    adaptive = set(adaptive_methods())
    print("**Median steady RMSE (rad) over the second half of each episode, [95% bootstrap interval]**\n")
    table(
        summaries,
        methods,
        "median_steady_rmse",
        lambda r: f"{r['median_steady_rmse']:.2e} [{r['steady_rmse_ci95'][0]:.1e}, {r['steady_rmse_ci95'][1]:.1e}]",
    )
    print(
        "\n**Median closed-loop torque error of the model** (RMS of predicted minus applied joint torque over "
        "the RMS torque, after the K shots)\n"
    )
    table(
        summaries,
        [m for m in methods if m not in ("pd", "sac", "ppo", "random")],
        "median_torque_error",
        lambda r: f"{r['median_torque_error']:.1e}",
    )
    print("\n**Median RMSE (rad) over the whole episode** (in brackets: after the K shots)\n")
    table(
        summaries,
        methods,
        "median_rmse",
        lambda r: (
            f"{r['median_rmse']:.2e}"
            + (f" ({r['median_rmse_after_adaptation']:.2e})" if r["method"] in adaptive else "")
        ),
    )
    sweeps = json.loads((run / "summary.json").read_text()).get("shots_sweeps", {})
    for column, rows in sweeps.items():
        shots = sorted({r["shots"] for r in rows})
        print(f"\n**Shots sweep, {column}**: median RMSE after adaptation (rad) against K\n")
        print("| method | " + " | ".join(f"K = {k}" for k in shots) + " |")
        print("|---|" + "---:|" * len(shots))
        best_k = {k: min(r["median_rmse_after_adaptation"] for r in rows if r["shots"] == k) for k in shots}
        for method in dict.fromkeys(r["method"] for r in rows):
            by_k = {r["shots"]: r["median_rmse_after_adaptation"] for r in rows if r["method"] == method}
            cells = [
                ("**{:.2e}**" if by_k[k] == best_k[k] else "{:.2e}").format(by_k[k]) if k in by_k else "" for k in shots
            ]
            print(f"| {method} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/benchmark"))
