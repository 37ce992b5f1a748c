"""Compact Markdown table of a control benchmark run (``tldr-gym benchmark`` / ``make benchmark``).

    python scripts/benchmark_tables.py runs/benchmark > docs/results/control/tables.md

One row per method, one column per env and split: the median tracking RMSE (rad) over the
episodes, with the median RMSE after adaptation in brackets for the adaptive methods; then one
table per shots sweep (the adaptive methods' median RMSE after adaptation against K).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ADAPTIVE = {"regressor", "tldr", "maml", "anil", "coda"}


def main(run: Path) -> None:
    summaries = json.loads((run / "summary.json").read_text())["summaries"]
    columns = list(summaries)
    methods = list(dict.fromkeys(row["method"] for rows in summaries.values() for row in rows))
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
            if method in ADAPTIVE:
                cell += f" ({row['median_rmse_after_adaptation']:.2e})"
            cells.append(f"**{cell}**" if method == "tldr" else cell)
        print(f"| {method} | " + " | ".join(cells) + " |")
    sweeps = json.loads((run / "summary.json").read_text()).get("shots_sweeps", {})
    for column, rows in sweeps.items():
        shots = sorted({r["shots"] for r in rows})
        print(f"\n**Shots sweep, {column}**: median RMSE after adaptation (rad) against K\n")
        print("| method | " + " | ".join(f"K = {k}" for k in shots) + " |")
        print("|---|" + "---:|" * len(shots))
        for method in dict.fromkeys(r["method"] for r in rows):
            by_k = {r["shots"]: r["median_rmse_after_adaptation"] for r in rows if r["method"] == method}
            cells = [f"{by_k[k]:.2e}" if k in by_k else "" for k in shots]
            print(f"| {method} | " + " | ".join(f"**{c}**" if method == "tldr" and c else c for c in cells) + " |")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/benchmark"))
