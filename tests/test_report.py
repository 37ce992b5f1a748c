"""The benchmark plots: one distinguishable colour per method, PNGs written, integer shot ticks."""

import itertools

import numpy as np
import pytest
from matplotlib.colors import to_rgb

from tldr_gym.evaluation import report

# the benchmark's methods (the classical laws, the meta-learners, the RL baselines)
KNOWN = (
    "oracle",
    "nominal",
    "pd",
    "regressor",
    "tldr",
    "maml",
    "anil",
    "coda",
    "tldr-rb",
    "sac",
    "sac-residual",
    "ppo",
    "ppo-residual",
)


def results(methods, episodes=6, steps=50, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for episode, m in itertools.product(range(episodes), methods):
        rmse = float(rng.lognormal(-4, 1))
        row = {"method": m, "episode": episode, "rmse": rmse, "rmse_after_adaptation": rmse, "effort": 1.0}
        if episode == 0:
            row["trace"] = list(rng.lognormal(-5, 1, steps))
        out.append(row)
    return out


def sweep(methods, shots=(1, 2, 4, 8, 16)):
    rows = [{"method": m, "shots": k, "rmse_after_adaptation": 1e-2 / k} for m in methods for k in shots]
    return report.sweep_summary(rows)


def cielab(colour):
    """sRGB (D65) to CIE L*a*b*: distances there approximate perceived differences."""
    rgb = np.array(to_rgb(colour))
    linear = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    xyz = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]]) @ linear
    xyz = xyz / [0.95047, 1.0, 1.08883]
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def test_known_methods_have_fixed_distinct_colours():
    assert tuple(report.METHOD_COLOURS) == KNOWN
    assert report.method_colour("oracle") == "#000000"
    lab = {m: cielab(report.method_colour(m)) for m in KNOWN}
    for a, b in itertools.combinations(KNOWN, 2):
        # CIE76 delta E: about 2 is just noticeable, beyond 25 clearly different colours
        assert np.linalg.norm(lab[a] - lab[b]) > 25, (a, b)


def test_unknown_method_colour_is_deterministic_and_not_a_known_one():
    first = report.method_colour("my-new-learner")
    assert first == report.method_colour("my-new-learner")
    assert first not in report.METHOD_COLOURS.values()
    assert report.method_colour("another") != first
    to_rgb(first)  # a valid colour


def test_every_plot_colours_by_method(tmp_path):
    methods = list(KNOWN) + ["newcomer"]
    rs = results(methods)
    fig = report.traces_figure(rs, 0.01, "t")
    lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
    for m in methods:
        assert lines[m].get_color() == report.method_colour(m)
    assert lines["tldr"].get_linewidth() > lines["oracle"].get_linewidth()

    fig = report.distribution_figure(rs, methods, "t")
    ax = fig.axes[0]
    faces = [p.get_facecolor()[:3] for p in ax.patches]
    expected = [to_rgb(report.method_colour(m)) for m in methods]
    np.testing.assert_allclose(faces, expected, atol=1e-6)
    assert [t.get_text() for t in ax.get_xticklabels()] == methods
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("10th to 90th" in t for t in legend) and any("median" in t for t in legend)

    fig = report.sweep_figure(sweep(methods), "t")
    for line in fig.axes[0].get_lines():
        assert line.get_color() == report.method_colour(line.get_label())


def test_plots_write_non_empty_pngs(tmp_path):
    rs = results(KNOWN)
    written = [
        report.plot_traces(tmp_path / "traces.png", rs, 0.01, "Acrobot-v0"),
        report.plot_distribution(tmp_path / "dist.png", rs, KNOWN, "Acrobot-v0"),
        report.plot_sweep(tmp_path / "sweep.png", sweep(KNOWN), "Acrobot-v0"),
    ]
    for path in written:
        data = path.read_bytes()
        assert len(data) > 1000 and data[:8] == b"\x89PNG\r\n\x1a\n"
    assert report.plot_traces(tmp_path / "none.png", [{"method": "pd", "episode": 0, "rmse": 1.0}], 0.01, "t") is None


@pytest.mark.parametrize("shots", [(1, 2, 4, 8, 16), (3, 6, 12), (5,)])
def test_sweep_axis_is_ticked_at_the_integer_shots(shots):
    fig = report.sweep_figure(sweep(["tldr", "maml"], shots), "t")
    ax = fig.axes[0]
    fig.canvas.draw()
    np.testing.assert_array_equal(ax.get_xticks(), shots)
    assert [t.get_text() for t in ax.get_xticklabels()] == [str(k) for k in shots]
    assert len(ax.xaxis.get_minor_ticks()) == 0 or all(not t.label1.get_text() for t in ax.xaxis.get_minor_ticks())


def test_the_families_figure_draws_one_panel_per_case_with_an_interval_per_method(tmp_path):
    from tldr_gym.evaluation.report import families_figure, plot_families

    rows = [
        {
            "env": env,
            "split": "test",
            "reference": fam,
            "method": m,
            "median_steady_rmse": v,
            "steady_rmse_ci95": [0.5 * v, 2 * v],
        }
        for env in ("tldr_gym/Pendulum-v0", "tldr_gym/TwoLinkArm-v0")
        for fam, scale in (("sinusoids", 1.0), ("chirp", 10.0))
        for m, v in (("oracle", 1e-5 * scale), ("tldr", 1e-3 * scale))
    ]
    fig = families_figure(rows, "demo")
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in panels] == ["Pendulum-v0, test", "TwoLinkArm-v0, test"]
    assert [t.get_text() for t in panels[0].get_xticklabels()] == ["sinusoids", "chirp"]
    assert len(panels[0].containers) == 2  # one errorbar series per method
    assert plot_families(tmp_path / "f.png", rows).stat().st_size > 0
