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
    "tldr-rb": "#bcbd22",  # olive
    "sac": "#17becf",  # cyan
    "sac-residual": "#393b79",  # navy
    "ppo": "#e377c2",  # pink
    "ppo-residual": "#f7b6d2",  # light pink
}
SALIENT_METHOD = "tldr"
_LINE_WIDTH, _SALIENT_LINE_WIDTH = 1.1, 2.2


#: resamples of the bootstrap intervals (seeded: the same results give the same intervals)
BOOTSTRAP_RESAMPLES = 2000


def bootstrap_ci(
    values: Sequence[float] | np.ndarray,
    level: float = 0.95,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = 0,
    groups: Sequence[Any] | None = None,
) -> list[float]:
    """The percentile bootstrap interval of the median of ``values`` (``[lo, hi]``).

    With ``groups`` (one label per value, e.g. the training seed of each episode) and more than one
    group, the bootstrap is hierarchical: each resample draws the groups with replacement, then
    the values within each drawn group, so the interval carries the spread between training seeds
    as well as between episodes."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return [float("nan"), float("nan")]
    rng = np.random.default_rng(seed)
    labels = list(dict.fromkeys(groups)) if groups is not None else []
    if len(labels) > 1:
        assert groups is not None and len(groups) == v.size
        members = [v[[g == label for g in groups]] for label in labels]
        medians = np.empty(resamples)
        for i in range(resamples):
            drawn = [members[j] for j in rng.integers(0, len(members), size=len(members))]
            medians[i] = np.median(np.concatenate([m[rng.integers(0, m.size, size=m.size)] for m in drawn]))
    else:
        medians = np.median(v[rng.integers(0, v.size, size=(resamples, v.size))], axis=1)
    tail = 100 * (1 - level) / 2
    return [float(np.percentile(medians, tail)), float(np.percentile(medians, 100 - tail))]


def _finite(rs: Sequence[dict[str, Any]], key: str) -> list[dict[str, Any]]:
    """The results of ``rs`` whose ``key`` is a finite number (the ones a cell of ``key`` uses)."""
    return [
        r for r in rs if isinstance(r.get(key), (int, float)) and not isinstance(r[key], bool) and np.isfinite(r[key])
    ]


def _median(rs: Sequence[dict[str, Any]], key: str) -> float | None:
    v = [r[key] for r in _finite(rs, key)]
    return float(np.median(v)) if v else None


#: the summary cells that are medians of one episode metric (``median_<metric>``)
_CELL_METRICS = (
    "steady_rmse",
    "rmse",
    "rmse_after_adaptation",
    "transient_rmse",
    "max_error",
    "torque_error",
    "effort",
    "rmse_after_change",
)


def summarise(results: Sequence[dict[str, Any]], methods: Sequence[str]) -> list[dict[str, Any]]:
    """Per method: medians of the episode metrics, the 95% bootstrap intervals of the median
    steady and whole-episode RMSE, the 90th-percentile RMSE, and the counters. Episodes of several
    training seeds (``r["training_seed"]``) are pooled, their intervals resampling seeds, then
    episodes (:func:`bootstrap_ci`)."""
    by_method: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in results:
        by_method[r["method"]].append(r)
    rows = []
    for m in methods:
        rs = by_method.get(m, [])
        if not rs:
            continue
        with_rmse = _finite(rs, "rmse")
        if not with_rmse:
            continue
        rmse = np.array([r["rmse"] for r in with_rmse])
        seeds = [r.get("training_seed") for r in with_rmse]
        with_steady = _finite(rs, "steady_rmse")
        steady = [r["steady_rmse"] for r in with_steady]
        steady_seeds = [r.get("training_seed") for r in with_steady]
        row: dict[str, Any] = {
            "method": m,
            "median_steady_rmse": float(np.median(steady)) if steady else None,
            "steady_rmse_ci95": bootstrap_ci(steady, groups=steady_seeds) if steady else None,
            "median_rmse": float(np.median(rmse)),
            "rmse_ci95": bootstrap_ci(rmse, groups=seeds),
            "seeds": len(set(seeds)),
            "p90_rmse": float(np.percentile(rmse, 90)),
            "median_rmse_after_adaptation": _median(rs, "rmse_after_adaptation"),
            "median_transient_rmse": _median(rs, "transient_rmse"),
            "median_max_error": _median(rs, "max_error"),
            "median_torque_error": _median(rs, "torque_error"),
            "median_effort": _median(rs, "effort"),
            "episodes": len(rs),
            "fallbacks": int(sum(r.get("fallbacks", 0) for r in rs)),
            "warnings": int(sum(r.get("warnings", 0) for r in rs)),
            "diverged": int(sum(bool(r.get("diverged")) for r in rs)),
        }
        if any("rmse_after_change" in r for r in rs):
            row["median_rmse_after_change"] = _median(rs, "rmse_after_change")
        # the cells that use fewer episodes than the row's (a metric missing or not finite in some):
        # how many each used, which the table states (a metric no episode has, torque_error of a
        # model-free method, is a blank cell, not a count)
        used = {k: len(_finite(rs, k)) for k in _CELL_METRICS if any(k in r for r in rs)}
        short = {k: n for k, n in used.items() if 0 < n < len(rs) or (n == 0 and any(r.get(k) is not None for r in rs))}
        if short:
            row["episodes_used"] = short
        rows.append(row)
    return rows


def below_the_oracle(summary: Sequence[dict[str, Any]]) -> list[str]:
    """Methods whose steady error lies below the oracle's beyond both intervals: with ideal
    sensing the true model is the floor, so each such line points at a bug."""
    rows = {s["method"]: s for s in summary}
    oracle = rows.get("oracle")
    if oracle is None or not oracle.get("steady_rmse_ci95"):
        return []
    lo = oracle["steady_rmse_ci95"][0]
    return [
        f"{m} steady RMSE {s['median_steady_rmse']:.2e} (95% CI up to {s['steady_rmse_ci95'][1]:.2e}) lies below "
        f"the oracle's {oracle['median_steady_rmse']:.2e} (95% CI from {lo:.2e}): the true model should be the floor"
        for m, s in rows.items()
        if m != "oracle" and s.get("steady_rmse_ci95") and s["steady_rmse_ci95"][1] < lo
    ]


def _e(value: float | None, used: int | None = None) -> str:
    cell = "" if value is None or not np.isfinite(value) else f"{value:.2e}"
    return cell if used is None else f"{cell} (n={used})"


def markdown_table(summary: Sequence[dict[str, Any]], title: str | None = None) -> str:
    """One row per method: the steady RMSE (the headline, with its 95% interval; the best in bold)
    first, then the whole-episode, transient and worst errors, the closed-loop torque error of
    the model, effort and counters."""
    change = any("median_rmse_after_change" in s for s in summary)
    steady = [s["median_steady_rmse"] for s in summary if s.get("median_steady_rmse") is not None]
    best = min(steady) if steady else None
    head = (
        "| method | episodes | median steady RMSE (rad) [95% CI] | median RMSE (rad) | p90 RMSE (rad) |"
        " median RMSE after adaptation (rad) | median transient RMSE (rad) | median max error (rad) |"
        " median torque error |"
    )
    sep = "|---|---:|---:|---:|---:|---:|---:|---:|---:|"
    if change:
        head += " median RMSE after payload (rad) |"
        sep += "---:|"
    head += " median effort (N m) | fallbacks | diverged |"
    sep += "---:|---:|---:|"
    lines = ([f"**{title}**", ""] if title else []) + [head, sep]
    # a cell over fewer episodes than its row's (a metric missing or not finite) says how many: (n=7)
    for s in summary:
        used = s.get("episodes_used") or {}
        med = s.get("median_steady_rmse")
        cell = ""
        if med is not None:
            lo, hi = s["steady_rmse_ci95"]
            cell = f"{med:.2e} [{lo:.2e}, {hi:.2e}]"
            if med == best:
                cell = f"**{cell}**"
        if "steady_rmse" in used:
            cell += f" (n={used['steady_rmse']})"

        def e(key: str, s: dict[str, Any] = s, used: dict[str, int] = used) -> str:
            return _e(s.get(f"median_{key}"), used.get(key))

        line = (
            f"| {s['method']} | {s['episodes']} | {cell} | {e('rmse')} | {_e(s['p90_rmse'], used.get('rmse'))} | "
            f"{e('rmse_after_adaptation')} | {e('transient_rmse')} | {e('max_error')} | {e('torque_error')} |"
        )
        if change:
            line += f" {e('rmse_after_change')} |"
        effort = s.get("median_effort")
        n_effort = f" (n={used['effort']})" if "effort" in used else ""
        line += f" {effort:.2f}{n_effort} | {s['fallbacks']} | {s['diverged']} |" if effort is not None else " | | |"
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
    from tldr_gym.outputs import save_figure

    return save_figure(fig, path, dpi=120, bbox_inches="tight")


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


def families_figure(rows: Sequence[dict[str, Any]], title: str = "") -> Figure:
    """Median steady RMSE with its 95% interval per method and reference family (log scale):
    one panel per env and split (``summary.json``'s rows of one sensing mode, no scenario), the
    families along the x axis, the methods side by side within each family."""
    cases = list(dict.fromkeys((r["env"], r["split"]) for r in rows))
    families = list(dict.fromkeys(r["reference"] for r in rows))
    methods = method_order([r["method"] for r in rows])
    cols = min(2, max(1, len(cases)))
    n_rows = max(1, -(-len(cases) // cols))
    fig = _new_figure((6.5 * cols, 3.6 * n_rows))
    axes = np.atleast_1d(fig.subplots(n_rows, cols, squeeze=False)).ravel()
    width = 0.8 / max(1, len(methods))
    for ax, (env, split) in zip(axes, cases):
        for j, m in enumerate(methods):
            xs, ys, lo, hi = [], [], [], []
            for i, fam in enumerate(families):
                row = next(
                    (r for r in rows if (r["env"], r["split"], r["reference"], r["method"]) == (env, split, fam, m)),
                    None,
                )
                if row is None or row.get("median_steady_rmse") is None:
                    continue
                ci = row.get("steady_rmse_ci95") or [row["median_steady_rmse"]] * 2
                xs.append(i - 0.4 + (j + 0.5) * width)
                ys.append(row["median_steady_rmse"])
                lo.append(row["median_steady_rmse"] - ci[0])
                hi.append(ci[1] - row["median_steady_rmse"])
            if xs:
                style = _line_style(m)
                ax.errorbar(
                    xs, ys, yerr=[lo, hi], fmt="o", ms=4, color=style["color"], lw=style["lw"], label=m, capsize=2
                )
        ax.set_yscale("log")
        ax.set_xticks(range(len(families)), families)
        ax.set_title(f"{env.split('/')[-1]}, {split}")
        ax.set_ylabel("median steady RMSE (rad)")
        ax.grid(True, which="both", axis="y", alpha=0.3)
    for ax in axes[len(cases) :]:
        ax.set_visible(False)
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="upper center", ncol=min(len(labels), 8), fontsize=8, bbox_to_anchor=(0.5, 1.0))
    if title:
        fig.suptitle(title, y=1.04)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return fig


def plot_families(path: Path, rows: Sequence[dict[str, Any]], title: str = "") -> Path:
    """Write :func:`families_figure` to ``path`` (a PNG)."""
    return _save(families_figure(rows, title), path)
