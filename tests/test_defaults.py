"""One source of defaults: the library, the CLI, the harness and the suite agree with tldr_gym.defaults."""

import dataclasses
import inspect

import gymnasium as gym
import pytest

from tldr_gym.benchmark.suite import SuiteConfig
from tldr_gym.cli import build_parser
from tldr_gym.controllers import TrackingController, adaptive_controller
from tldr_gym.controllers.baselines import classical_controller, make_controller
from tldr_gym.controllers.learned import gradient_model, online_model, tldr_model
from tldr_gym.defaults import DEFAULTS, default_shots
from tldr_gym.envs import ENVS, TrackingEnv
from tldr_gym.evaluation.episode import EpisodeJob
from tldr_gym.evaluation.harness import EvaluateConfig, main_shots
from tldr_gym.policies.methods import MethodContext, make_policy


def default_of(fn, name):
    return inspect.signature(fn).parameters[name].default


def field_default(cls, name):
    return {f.name: f.default for f in dataclasses.fields(cls)}[name]


def parsed(argv):
    return build_parser().parse_args(argv)


@pytest.mark.parametrize("fn", [make_controller, classical_controller, adaptive_controller, make_policy])
def test_bandwidth_default_everywhere(fn):
    assert default_of(TrackingController.__init__, "bandwidth") == DEFAULTS.bandwidth
    assert default_of(fn, "bandwidth") is None  # the env's sensing mode's (default_bandwidth)


@pytest.mark.parametrize("sensing", ["ideal", "realistic"])
def test_a_controller_for_an_env_takes_its_sensing_modes_bandwidth(sensing):
    from tldr_gym.controllers.gains import design_gains
    from tldr_gym.defaults import default_bandwidth

    env = gym.make("tldr_gym/TwoLinkArm-v0", sensing=sensing)
    expected = design_gains(2, DEFAULTS.bandwidth if sensing == "ideal" else DEFAULTS.realistic_bandwidth)
    assert default_bandwidth(sensing) == (5.0 if sensing == "ideal" else 30.0)
    for ctrl in (make_policy("regressor", env).controller, classical_controller("oracle", env)):
        assert ctrl.gains.kp.tolist() == expected.kp.tolist() and ctrl.gains.kd.tolist() == expected.kd.tolist()
    # an explicit bandwidth wins in either mode
    assert make_policy("regressor", env, bandwidth=8.0).controller.gains.kp.tolist() == design_gains(2, 8.0).kp.tolist()


@pytest.mark.parametrize("fn", [classical_controller, adaptive_controller, make_policy, tldr_model, online_model])
def test_forgetting_default_everywhere(fn):
    assert default_of(fn, "forgetting") == DEFAULTS.forgetting


def test_config_and_cli_defaults_agree():
    for cls in (EvaluateConfig, MethodContext, SuiteConfig):
        assert field_default(cls, "bandwidth") is None, cls  # resolved by the sensing mode
    assert field_default(EpisodeJob, "bandwidth") == DEFAULTS.bandwidth
    for cls in (EvaluateConfig, EpisodeJob, MethodContext):
        assert field_default(cls, "forgetting") == DEFAULTS.forgetting, cls
    assert field_default(SuiteConfig, "shots_per_rank") == DEFAULTS.shots_per_rank
    assert field_default(SuiteConfig, "seed") == DEFAULTS.seed
    assert default_of(gradient_model, "readapt_every") == DEFAULTS.readapt_every
    assert default_of(TrackingEnv.__init__, "gravity") == DEFAULTS.gravity
    ev = parsed(["evaluate", "--env", "tldr_gym/Pendulum-v0", "--methods", "oracle", "--out", "x"])
    assert ev.bandwidth is None and ev.forgetting == DEFAULTS.forgetting and ev.shots is None
    assert (
        parsed(
            ["evaluate", "--env", "tldr_gym/Pendulum-v0", "--methods", "oracle", "--out", "x", "--bandwidth", "8"]
        ).bandwidth
        == 8.0
    )
    ro = parsed(["rollout", "--env", "tldr_gym/Pendulum-v0"])
    assert ro.bandwidth is None and ro.shots is None
    bench = parsed(["benchmark"])
    assert bench.shots_per_rank == DEFAULTS.shots_per_rank and bench.episodes == field_default(SuiteConfig, "episodes")


@pytest.mark.parametrize("env_id", list(ENVS))
def test_shots_default_to_the_true_rank(env_id):
    r = ENVS[env_id].rank
    assert default_shots(r) == r  # K = r, the paper's "about r samples"
    env = gym.make(env_id)
    assert classical_controller("regressor", env).model.shots == r
    assert make_policy("regressor", env).controller.model.shots == r
    assert main_shots(EvaluateConfig(env_id, ["regressor"], "x")) == r
    assert round(SuiteConfig().shots_per_rank * r) == r
