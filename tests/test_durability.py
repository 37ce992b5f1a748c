"""Durability (issue 25): checkpoints and caches survive failed writes, edited configs are refused
before they load or allocate, and huge inputs do not turn into silent NaN."""

import errno
import json
import resource
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from tldr_gym import pretrained
from tldr_gym.meta import load, make_learner
from tldr_gym.meta.tasks import grid_tasks

ENV = "tldr_gym/Pendulum-v0"


@pytest.fixture(scope="module")
def tasks():
    return grid_tasks("dipole", "train", n_points=49)


def _dead_pid() -> int:
    """The id of a process that has exited (a real one: what a crashed run leaves in its names)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _edit(ck: Path, path: list[str], value, reseal: bool = False) -> None:
    cfg = json.loads((ck / "config.json").read_text())
    node = cfg
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    if reseal:
        from tldr_gym.meta.checkpoints import seal

        cfg = seal(cfg)
    (ck / "config.json").write_text(json.dumps(cfg))


# -- item 2: a failed save keeps the previous checkpoint -------------------------------------------
def test_failed_save_keeps_the_previous_checkpoint(tmp_path, tasks, monkeypatch):
    old = make_learner("tldr", 2, 1, 2, steps=20).meta_train(tasks)
    new = make_learner("tldr", 2, 1, 2, steps=20, seed=1).meta_train(tasks)
    ck = old.save(tmp_path / "ck", metadata={"system": "dipole"})
    (ck / "notes.txt").write_text("kept")  # another file of the folder survives a swap
    x = tasks[0].x
    before = old.prior().predict(x)
    # A full disk cannot be mounted here (a 64 KiB tmpfs needs root): the low-level write of the
    # config, written after the tensors, raises ENOSPC after half its text, as write(2) does when
    # the disk fills up; the tensors of the new model are then already written.
    real = Path.write_text

    def full_disk(self, data, *args, **kwargs):
        real(self, data[: len(data) // 2])
        raise OSError(errno.ENOSPC, "No space left on device", str(self))

    monkeypatch.setattr(Path, "write_text", full_disk)
    with pytest.raises(OSError, match="No space left"):
        new.save(ck, metadata={"system": "dipole"})
    monkeypatch.undo()
    np.testing.assert_array_equal(load(ck, method="tldr").prior().predict(x), before)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck"]  # no half folder left beside it
    new.save(ck, metadata={"system": "dipole"})
    np.testing.assert_array_equal(load(ck, method="tldr").prior().predict(x), new.prior().predict(x))
    assert (ck / "notes.txt").read_text() == "kept"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck"]


def test_a_swap_cut_by_a_crash_is_undone_by_the_next_run(tmp_path, tasks):
    from tldr_gym.meta.checkpoints import checkpoint_identity, claim_checkpoint, read_header

    learner = make_learner("tldr", 2, 1, 2, steps=20).meta_train(tasks)
    ck = learner.save(tmp_path / "ck", metadata={"system": "dipole"})
    wanted = checkpoint_identity(read_header(ck))
    pid = _dead_pid()
    # the crash came between the swap's two renames: the old folder aside, the new one not in place
    ck.rename(tmp_path / f".ck.old{pid}")
    (tmp_path / f".ck.new{pid}").mkdir()
    (tmp_path / f".ck.new{pid}" / "config.json").write_text("{")
    (tmp_path / f".stray.json.tmp{pid}").write_text("half")  # a file write cut short
    assert claim_checkpoint(ck, wanted) is True  # the next run finds the old checkpoint and reuses it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck"]
    np.testing.assert_array_equal(
        load(ck, method="tldr").prior().predict(tasks[0].x), learner.prior().predict(tasks[0].x)
    )


# -- item 3: the checksum covers the config ---------------------------------------------------------
CASES = [
    ("tldr", ["output_scale"], 2.5),
    ("tldr", ["config", "activation"], "relu"),
    ("tldr", ["config", "prior_scale"], 3.0),
    ("tldr", ["noise_var"], 0.5),
    ("tldr", ["metadata", "env_id"], "tldr_gym/Acrobot-v0"),
    ("maml", ["config", "inner_lr"], 0.5),
    ("maml", ["config", "adapt_steps"], 7),
    ("coda", ["config", "adapt_lr"], 0.5),
]
TINY = {
    "tldr": {"steps": 20},
    "maml": {"steps": 2, "inner_steps": 1, "adapt_steps": 3},
    "coda": {"steps": 20, "adapt_steps": 3},
}


@pytest.mark.parametrize(
    ("method", "field", "value"), CASES, ids=lambda v: ".".join(v) if isinstance(v, list) else None
)
def test_an_edited_config_is_refused_naming_the_field(tmp_path, tasks, method, field, value):
    learner = make_learner(method, 2, 1, 2, **TINY[method]).meta_train(tasks)
    ck = learner.save(tmp_path / method, metadata={"system": "dipole", "env_id": ENV})
    _edit(ck, field, value)
    with pytest.raises(ValueError, match=rf"header_sha256.*\['{'.'.join(field)}'\]"):
        load(ck, method=method)


def test_a_tensors_only_checkpoint_is_refused_then_rehashed(tmp_path):
    from tldr_gym.meta.checkpoints import rehash

    ck = tmp_path / "ck"
    shutil.copytree(pretrained.path("Pendulum-v0", "tldr"), ck)
    cfg = json.loads((ck / "config.json").read_text())
    for k in ("header_sha256", "field_sha256"):
        cfg.pop(k)
    cfg["format"] = "tldr-gym-meta/2"  # what earlier versions wrote
    (ck / "config.json").write_text(json.dumps(cfg))
    tensors = (ck / "model.safetensors").read_bytes()
    with pytest.raises(ValueError, match=r"tldr-gym-meta/2.*python -m tldr_gym.meta.rehash"):
        load(ck, method="tldr")
    rehash(ck)
    assert (ck / "model.safetensors").read_bytes() == tensors
    x = np.zeros((3, 4))
    np.testing.assert_array_equal(
        load(ck, method="tldr").prior().predict(x), pretrained.load("Pendulum-v0", "tldr").prior().predict(x)
    )


# -- item 4: declared shapes checked before allocating -----------------------------------------------
def test_a_huge_declared_network_is_refused_before_allocation(tmp_path, tasks):
    learner = make_learner("tldr", 2, 1, 2, steps=20).meta_train(tasks)
    ck = learner.save(tmp_path / "ck", metadata={"system": "dipole"})
    _edit(ck, ["config", "hidden"], [20000, 20000], reseal=True)  # crafted: its checksum made to match
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    with pytest.raises(ValueError, match=r"field 'config' \(hidden = \[20000, 20000\].*before allocating"):
        load(ck, method="tldr")
    # the network of that config holds 20000 x 20000 float32 (1.6 GB): none of it was allocated
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak < 200_000


def test_a_ppo_net_arch_edit_is_refused_before_building_the_policy(tmp_path):
    import gymnasium as gym

    from tldr_gym.policies.rl_checkpoints import load_policy

    ck = tmp_path / "ppo"
    shutil.copytree(pretrained.path("Pendulum-v0", "ppo"), ck)
    _edit(ck, ["policy_kwargs", "net_arch"], [8000, 8000])
    env = gym.make(ENV)
    try:
        with pytest.raises(ValueError, match=r"policy_kwargs.net_arch' = \[8000, 8000\]"):
            load_policy(ck, env)
    finally:
        env.close()


# -- item 11: tldr-rb and huge finite inputs -----------------------------------------------------
def test_tldr_rb_refuses_inputs_that_overflow_its_features():
    prior = pretrained.load("Pendulum-v0", "tldr-rb").prior()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # numpy's overflow warning before the refusal
        with pytest.raises(ValueError, match=r"tldr-rb: inputs x with velocities/accelerations up to 1e\+300"):
            prior.predict(np.full((2, 4), 1e300))
    assert np.all(np.isfinite(prior.predict(np.full((2, 4), 1e30))))  # large but representable: finite


# -- item 12: a corrupted training-data cache is set aside and recollected ------------------------
def test_a_corrupted_data_cache_is_set_aside_and_recollected(tmp_path):
    from tldr_gym.training.learners import training_spec
    from tldr_gym.training.transitions import collect_training_data, load_training_data

    spec = training_spec(ENV, "tldr", quick=True)["data"]
    path = tmp_path / "data.npz"
    collect_training_data(spec, str(path))
    good = load_training_data(path)
    for damage in (lambda b: b[: len(b) // 2], lambda b: b[:100] + bytes(len(b) - 100)):
        path.write_bytes(damage(path.read_bytes()))
        with pytest.warns(RuntimeWarning, match=rf"cache {path} is unreadable.*set aside as {path}.corrupt"):
            collect_training_data(spec, str(path))
        assert (tmp_path / "data.npz.corrupt").is_file()
        again = load_training_data(path)
        # the same seeded collection (same code path and inputs): bitwise equal
        assert all(np.array_equal(a.x, b.x) and np.array_equal(a.y, b.y) for a, b in zip(again, good))
    path.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=rf"cache {path} is unreadable"):
        load_training_data(path)
