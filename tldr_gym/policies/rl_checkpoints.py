"""The RL baselines' checkpoint format: plain data, never a pickle.

``DIR/policy.safetensors`` holds a stable-baselines3 policy's weights and ``DIR/config.json`` the
method, the algorithm, the env, the :class:`~tldr_gym.policies.rl.RLInterface`, the policy's
spaces and constructor arguments, the training config and the checksum of the weights. Loading
rebuilds the policy from them and loads the weights, so a crafted file cannot run code; a
stable-baselines3 ``.zip`` (which unpickles on load) is refused here
(:func:`tldr_gym.training.rl.import_sb3_zip` converts one a user trusts). Training writes these
files: :mod:`tldr_gym.training.rl`.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from tldr_gym.policies.rl import RLInterface

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.sac.policies import SACPolicy

RL_ALGOS = ("sac", "ppo")
#: the benchmark methods of the RL baselines: algorithm, then "-residual" for the residual policy
RL_METHODS = ("sac", "sac-residual", "ppo", "ppo-residual")
RL_FORMAT = "tldr-gym-rl/2"
WEIGHTS_FILE = "policy.safetensors"
CONFIG_FILE = "config.json"


def method_name(algo: str, residual: bool) -> str:
    return f"{algo}-residual" if residual else algo


def split_method(method: str) -> tuple[str, bool]:
    """``(algo, residual)`` of an RL method's name."""
    if method not in RL_METHODS:
        raise ValueError(f"unknown RL method {method!r}; valid RL methods are {', '.join(RL_METHODS)}")
    algo, _, rest = method.partition("-")
    return algo, rest == "residual"


def _space_json(space: Any) -> dict[str, Any]:
    low, high = np.asarray(space.low, dtype=np.float64), np.asarray(space.high, dtype=np.float64)
    return {
        "shape": list(space.shape),
        "dtype": str(np.dtype(space.dtype)),
        "low": [None if not np.isfinite(v) else float(v) for v in low.ravel()],
        "high": [None if not np.isfinite(v) else float(v) for v in high.ravel()],
    }


def save_policy(
    model: Any, directory: Path, env_id: str, method: str, interface: RLInterface, info: dict[str, Any]
) -> Path:
    """``DIR/policy.safetensors`` (the policy's weights) and ``DIR/config.json``, written into a new
    folder beside ``DIR`` and swapped in as a whole (:func:`tldr_gym.outputs.replace_folder`): a
    failed write leaves the previous policy there."""
    from safetensors.torch import save

    from tldr_gym.outputs import replace_folder

    algo, residual = split_method(method)
    if residual != interface.residual:
        raise ValueError(f"method {method!r} and interface residual = {interface.residual} disagree")
    directory = Path(directory)
    kwargs = dict(model.policy_kwargs)
    try:
        json.dumps(kwargs)
    except TypeError:
        raise ValueError(f"policy_kwargs {kwargs!r} are not plain data; a checkpoint cannot hold them") from None
    tensors = {k: v.detach().cpu().contiguous().clone() for k, v in model.policy.state_dict().items()}
    weights = save(tensors, metadata={"format": RL_FORMAT})
    header = {
        "format": RL_FORMAT,
        "method": method,
        "algo": algo,
        "env_id": env_id,
        "interface": interface.to_json(),
        "observation_space": _space_json(model.policy.observation_space),
        "action_space": _space_json(model.policy.action_space),
        "policy_kwargs": kwargs,
        "weights_sha256": hashlib.sha256(weights).hexdigest(),
        "training": info,
    }
    text = json.dumps(header, indent=1, sort_keys=True) + "\n"

    def fill(folder: Path) -> None:
        (folder / WEIGHTS_FILE).write_bytes(weights)
        (folder / CONFIG_FILE).write_text(text)

    replace_folder(directory, fill)
    return directory


def _file_layers(path: Path) -> dict[str, tuple[int, ...]]:
    """The shapes of the weights file's tensors from its header alone (no tensor read)."""
    from tldr_gym.meta.checkpoints import safetensors_shapes

    try:
        return safetensors_shapes(path / WEIGHTS_FILE)
    except ValueError as exc:
        raise ValueError(f"RL checkpoint {path}: malformed {WEIGHTS_FILE} ({exc})") from None


#: per algorithm, the two MLPs of ``net_arch`` (its ``pi`` and the other key) and the prefixes
#: of their layers in the policy's state dict
_NET_ARCH_LAYERS = {
    "ppo": {"pi": "mlp_extractor.policy_net.", "vf": "mlp_extractor.value_net."},
    "sac": {"pi": "actor.latent_pi.", "qf": "critic.qf0."},
}
#: the networks whose listed layers end in their output layer (SAC's Q-network: width 1), not a hidden one
_WITH_OUTPUT_LAYER = {("sac", "qf")}


def check_net_arch(path: Path, algo: str, kwargs: dict[str, Any]) -> None:
    """Refuse ``policy_kwargs.net_arch`` when its widths are not the hidden layers of the weights
    file (read from the file's header only), before a policy of that size is built."""
    arch = kwargs.get("net_arch")
    if arch is None or algo not in _NET_ARCH_LAYERS:
        return
    layers = _file_layers(path)
    for key, prefix in _NET_ARCH_LAYERS[algo].items():
        declared = arch.get(key) if isinstance(arch, dict) else arch
        held = [
            layers[k][0]
            for k in sorted(
                (k for k in layers if k.startswith(prefix) and k.endswith(".weight")),
                key=lambda k: int(k[len(prefix) :].split(".")[0]),
            )
        ]
        if (algo, key) in _WITH_OUTPUT_LAYER:
            held = held[:-1]
        if list(declared or []) != held:
            raise ValueError(
                f"RL checkpoint {path}: field 'policy_kwargs.net_arch' = {arch!r} is not the weights file's "
                f"network ({key} layers {held}); the config was edited or does not belong to these weights"
            )


def _header(path: Path) -> dict[str, Any]:
    if path.is_file() and path.suffix == ".zip":
        raise ValueError(
            f"{path} is a stable-baselines3 .zip: loading it unpickles its entries, which can run code; it is not "
            f"read. Convert a file you trust with tldr-gym import-rl --trust-pickle, or retrain with tldr-gym train-rl"
        )
    cfg = path / CONFIG_FILE
    try:
        header = json.loads(cfg.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"malformed RL checkpoint config {cfg}: {exc}") from None
    if not isinstance(header, dict) or header.get("format") != RL_FORMAT:
        raise ValueError(
            f"{cfg} is not a tldr-gym RL checkpoint (format {RL_FORMAT!r}); retrain with tldr-gym train-rl"
        )
    return header


def check_rl_checkpoint(path: str | Path, method: str, env_id: str) -> dict[str, Any]:
    """The checkpoint's header, validated: its method, its env, its interface and spaces against
    the env's, and the checksum of its weights."""
    import gymnasium as gym

    import tldr_gym  # noqa: F401

    path = Path(path)
    header = _header(path)
    if header.get("method") != method:
        raise ValueError(f"checkpoint {path} holds method {header.get('method')!r}, asked for {method!r}")
    if header.get("env_id") != env_id:
        raise ValueError(f"checkpoint {path} was trained on env {header.get('env_id')!r}, asked for {env_id!r}")
    interface = RLInterface.from_json(header.get("interface"))
    if interface.residual != split_method(method)[1]:
        raise ValueError(f"checkpoint {path}: its interface (residual = {interface.residual}) is not {method!r}'s")
    env = gym.make(env_id)
    try:
        obs_space, act_space = interface.spaces(env)
    finally:
        env.close()
    for name, space in (("observation_space", obs_space), ("action_space", act_space)):
        if header.get(name) != _space_json(space):
            raise ValueError(
                f"checkpoint {path}: its {name} {header.get(name)} is not what {env_id} gives with its interface "
                f"{interface} ({_space_json(space)})"
            )
    weights = path / WEIGHTS_FILE
    if not weights.is_file():
        raise ValueError(f"RL checkpoint {path}: {WEIGHTS_FILE} is missing")
    if hashlib.sha256(weights.read_bytes()).hexdigest() != header.get("weights_sha256"):
        raise ValueError(f"RL checkpoint {path}: {WEIGHTS_FILE} does not match the checksum in {CONFIG_FILE}")
    return header


def load_policy(path: str | Path, env: Any, method: str | None = None) -> tuple[Any, RLInterface]:
    """The stable-baselines3 policy saved in ``path`` rebuilt for ``env`` (no pickle), and its
    interface. Validated first (:func:`check_rl_checkpoint`) against ``method`` (default: the
    checkpoint's own) and ``env``'s id."""
    import stable_baselines3 as sb3
    from safetensors.torch import load_file

    from tldr_gym.envs import env_spec_of

    path = Path(path)
    header = _header(path)
    method = method if method is not None else str(header.get("method"))
    header = check_rl_checkpoint(path, method, env_spec_of(env).id)
    algo, _ = split_method(method)
    interface = RLInterface.from_json(header["interface"])
    obs_space, act_space = interface.spaces(env)
    algos: dict[str, type[BaseAlgorithm]] = {"sac": sb3.SAC, "ppo": sb3.PPO}
    # policy_aliases is typed type[BasePolicy]; MlpPolicy is SAC's or PPO's policy, built with an lr_schedule
    cls = cast("type[SACPolicy] | type[ActorCriticPolicy]", algos[algo].policy_aliases["MlpPolicy"])
    kwargs = header.get("policy_kwargs", {})
    if not isinstance(kwargs, dict) or not all(isinstance(k, str) for k in kwargs):
        raise ValueError(f"RL checkpoint {path}: policy_kwargs {kwargs!r} is not a mapping")
    check_net_arch(path, algo, kwargs)
    try:
        policy = cls(obs_space, act_space, lambda _: 0.0, **kwargs)
        policy.load_state_dict(load_file(str(path / WEIGHTS_FILE)))
    except (RuntimeError, OSError, ValueError, TypeError) as exc:
        raise ValueError(f"RL checkpoint {path}: the weights do not fit the policy ({exc})") from None
    policy.set_training_mode(False)
    return policy, interface
