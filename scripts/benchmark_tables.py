"""Compact Markdown table of a control benchmark run (``tldr-gym benchmark`` / ``make benchmark``).

    python scripts/benchmark_tables.py runs/benchmark > docs/results/control/tables.md

One row per method, one column per env and split: the median tracking RMSE (rad) over the
episodes, with the median RMSE after adaptation in brackets for the adaptive methods; then one
table per shots sweep (the adaptive methods' median RMSE after adaptation against K). The best
method of each column is in bold, whichever it is.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from tldr_gym.evaluation.methods import adaptive_methods


def main(run: Path) -> None:
    summaries = json.loads((run / "summary.json").read_text())["summaries"]
    columns = list(summaries)
    methods = list(dict.fromkeys(row["method"] for rows in summaries.values() for row in rows))
    adaptive = set(adaptive_methods())
    best = {c: min(r["median_rmse"] for r in summaries[c]) for c in columns}
    print("| method | " + " | ".join(columns) + " |")
    print("|---|" + "---:|" * len(columns))
    for method in methods:
        cells = []
        for column in columns:
            row = next((r for r in summaries[column] if r["method"] == method), None)
            if row is None:
                cells.append("")
                continue
            cell = f"{row['median_rmse']:.2e}"
            if method in adaptive:
                cell += f" ({row['median_rmse_after_adaptation']:.2e})"
            cells.append(f"**{cell}**" if row["median_rmse"] == best[column] else cell)
        print(f"| {method} | " + " | ".join(cells) + " |")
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
