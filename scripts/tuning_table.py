"""The README's tuning table, from the searches' ``best.json`` files under docs/results/tuning/
(written by ``scripts/tune_searches.py``; it only reads them).

One row per env and method searched (``tldr-gym tune``): trials, the tuned model's median
validation steady RMSE, its unadapted prior's, the current preset's, nominal and the oracle on the
same episodes, whether adapting helps, and the search's wall time. Bold: the better of tuned and
preset, the one the benchmark trains (``training_spec`` takes the tuned config when it is better).

    python scripts/tuning_table.py                 # prints the markdown table
    python scripts/tuning_table.py --root docs/results/tuning
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ENVS = ("Pendulum-v0", "TwoLinkArm-v0", "Acrobot-v0")
METHODS = ("maml", "anil", "coda", "tldr", "tldr-rb")


def rows(root: Path) -> list[dict]:
    out = []
    for env in ENVS:
        for method in METHODS:
            path = root / env / method / "best.json"
            if not path.is_file():
                continue
            best = json.loads(path.read_text())
            if "score" not in best:  # a search with no completed trial
                continue
            out.append(
                {
                    "env": env,
                    "method": method,
                    "trials": best["trials"]["finished"] if isinstance(best["trials"], dict) else best["trials"],
                    "tuned": best["score"],
                    "prior": best["prior_score"],
                    "preset": best["preset"]["score"],
                    "nominal": best["baselines"]["nominal"],
                    "oracle": best["baselines"]["oracle"],
                    "helps": bool(best["adapting_helps"]),
                    "seconds": best["wall_time"]["total"],
                }
            )
    return out


def table(found: list[dict]) -> str:
    header = (
        "| env / method | trials | tuned | its unadapted prior | current preset | nominal | oracle | adapting helps "
    )
    lines = [
        header + "| search time |",
        "|---|---:|---:|---:|---:|---:|---:|:---:|---:|",
    ]
    for r in found:
        tuned, preset = f"{r['tuned']:.1e}", f"{r['preset']:.1e}"
        if r["tuned"] < r["preset"]:
            tuned = f"**{tuned}**"
        else:
            preset = f"**{preset}**"
        lines.append(
            f"| {r['env']} / {r['method']} | {r['trials']} | {tuned} | {r['prior']:.1e} | {preset} | "
            f"{r['nominal']:.1e} | {r['oracle']:.1e} | {'yes' if r['helps'] else 'no'} | {r['seconds']:.0f} s |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", type=Path, default=Path("docs/results/tuning"))
    args = parser.parse_args()
    found = rows(args.root)
    if not found:
        parser.error(f"no best.json under {args.root}")
    print(table(found))


if __name__ == "__main__":
    main()
