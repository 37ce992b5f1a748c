"""Compact Markdown tables of a control benchmark run (``tldr-gym benchmark`` / ``make benchmark``).

    python scripts/benchmark_tables.py runs/benchmark > docs/results/control/tables.md

One row per method, one column per env and split (and, in the first table, the arm's scenarios).
First the headline, ideal sensing on the training family of motions (sinusoids): the median
steady RMSE (rad, the second half of each episode, where the model's own error shows) with its
95% bootstrap interval (over episodes, and over training seeds when there are several); then the
same for every held-out reference family, then all of it under realistic sensing; then the
median closed-loop torque error of each model and the whole-episode RMSE (with the RMSE after
adaptation in brackets) on the training family; then the shots sweeps. The best method of each
column is in bold, whichever it is.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tldr_gym.benchmark.suite import Case, env_name
from tldr_gym.policies.methods import adaptive_methods

Column = tuple[str, dict[str, dict[str, Any]]]  # (header, method -> summary row)


def steady(r: dict[str, Any]) -> str:
    lo, hi = r["steady_rmse_ci95"]
    return f"{r['median_steady_rmse']:.2e} [{lo:.1e}, {hi:.1e}]"


def table(columns: list[Column], methods: list[str], key: str, fmt: Callable[[dict[str, Any]], str]) -> None:
    """One row per method, one column per case: ``fmt(row)`` of each, the lowest ``row[key]`` bold."""
    print("| method | " + " | ".join(h for h, _ in columns) + " |")
    print("|---|" + "---:|" * len(columns))
    best = {h: min((r[key] for r in rows.values() if r.get(key) is not None), default=None) for h, rows in columns}
    for method in methods:
        cells = []
        for header, rows in columns:
            row = rows.get(method)
            if row is None or row.get(key) is None:
                cells.append("")
                continue
            cell = fmt(row)
            cells.append(f"**{cell}**" if row[key] == best[header] else cell)
        if any(cells):
            print(f"| {method} | " + " | ".join(cells) + " |")


def main(run: Path) -> None:
    if not (run / "summary.json").is_file():
        sys.exit(
            f"benchmark_tables.py: error: {run / 'summary.json'} does not exist; run the benchmark first "
            f"(make benchmark, or tldr-gym benchmark --out {run}), then python scripts/benchmark_tables.py {run}"
        )
    doc = json.loads((run / "summary.json").read_text())
    summaries: dict[str, list[dict[str, Any]]] = doc["summaries"]
    cases: dict[Case, dict[str, dict[str, Any]]] = {}
    for r in doc["rows"]:
        case = Case(r["env"], r["split"], r["reference"], r["sensing"], r["scenario"])
        # the row of summary.json plus what only the case's summary holds (RMSE after adaptation)
        extra = next((s for s in summaries.get(case.label, []) if s["method"] == r["method"]), {})
        cases.setdefault(case, {})[r["method"]] = {**extra, **r}
    methods = list(dict.fromkeys(r["method"] for r in doc["rows"]))
    seeds = max((r.get("seeds", 1) for r in doc["rows"]), default=1)
    envs = list(dict.fromkeys(c.env_id for c in cases))
    splits = list(dict.fromkeys(c.split for c in cases))
    families = list(dict.fromkeys(c.reference for c in cases))
    modes = list(dict.fromkeys(c.sensing for c in cases))

    def columns(reference: str, sensing: str, scenarios: bool = False) -> list[Column]:
        out = [
            (f"{env_name(e)}/{s}", cases[c])
            for e in envs
            for s in splits
            if (c := Case(e, s, reference, sensing)) in cases
        ]
        if scenarios:
            out += [(c.label, rows) for c, rows in cases.items() if c.scenario != "none"]
        return out

    intervals = "over episodes" + (f" and {seeds} training seeds" if seeds > 1 else "")
    for sensing in modes:
        for i, family in enumerate(families):
            cols = columns(family, sensing, scenarios=(sensing == "ideal" and i == 0))
            if not cols:
                continue
            trained = "the training family" if i == 0 else "a family never trained on"
            print(
                f"**Median steady RMSE (rad), {sensing} sensing, {family} references ({trained}); "
                f"[95% bootstrap interval {intervals}]**\n"
            )
            table(cols, methods, "median_steady_rmse", steady)
            print()
    for e in envs:
        for s in splits[:1]:
            cols = [
                (f"{family}, {sensing}", cases[c])
                for sensing in modes
                for family in families
                if (c := Case(e, s, family, sensing)) in cases
            ]
            if len(cols) > 1:
                print(f"**{env_name(e)}/{s}: median steady RMSE (rad) per reference family and sensing mode**\n")
                table(cols, methods, "median_steady_rmse", lambda r: f"{r['median_steady_rmse']:.2e}")
                print()
    first = families[0] if families else "sinusoids"
    main_cols = columns(first, "ideal", scenarios=True)
    print(
        "**Median closed-loop torque error of the model**, ideal sensing (RMS of predicted minus applied joint "
        "torque over the RMS torque, after the K shots)\n"
    )
    table(
        main_cols,
        [m for m in methods if m not in ("pd", "sac", "ppo", "random")],
        "median_torque_error",
        lambda r: f"{r['median_torque_error']:.1e}",
    )
    adaptive = set(adaptive_methods())
    print("\n**Median RMSE (rad) over the whole episode**, ideal sensing (in brackets: after the K shots)\n")
    table(
        main_cols,
        methods,
        "median_rmse",
        lambda r: (
            f"{r['median_rmse']:.2e}"
            + (
                f" ({r['median_rmse_after_adaptation']:.2e})"
                if r["method"] in adaptive and r.get("median_rmse_after_adaptation") is not None
                else ""
            )
        ),
    )
    for column, rows in doc.get("shots_sweeps", {}).items():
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
