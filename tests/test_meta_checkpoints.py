"""Checkpoints: safetensors + JSON round trips, and clear errors for broken files."""

import json

import numpy as np
import pytest

from tldr_gym.meta import METHODS, load, make_learner
from tldr_gym.meta.data import grid_tasks
from tldr_gym.meta.tldr import TLDR

TINY = {
    "tldr": {"steps": 30},
    "maml": {"steps": 3, "inner_steps": 1, "adapt_steps": 3},
    "anil": {"steps": 3, "inner_steps": 1, "adapt_steps": 3},
    "coda": {"steps": 30, "adapt_steps": 3},
}


def edit_config(saved, path, value):
    """Set one field of a saved checkpoint's config.json (``path``: the keys down to it)."""
    cfg = json.loads((saved / "config.json").read_text())
    node = cfg
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    (saved / "config.json").write_text(json.dumps(cfg))


@pytest.fixture(scope="module")
def tasks():
    return grid_tasks("dipole", "train", n_points=49)


@pytest.mark.parametrize("method", METHODS)
def test_round_trip(tmp_path, tasks, method):
    learner = make_learner(method, 2, 1, 2, **TINY[method]).meta_train(tasks)
    path = learner.save(tmp_path / method)
    assert (path / "model.safetensors").is_file() and (path / "config.json").is_file()
    loaded = load(path)
    assert type(loaded) is type(learner)
    x, y = tasks[0].x, tasks[0].y
    np.testing.assert_allclose(loaded.prior().predict(x), learner.prior().predict(x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(loaded.adapt(x[:5], y[:5]).predict(x), learner.adapt(x[:5], y[:5]).predict(x),
                               rtol=1e-6, atol=1e-8)
    assert type(learner).load(path).name == method
    cfg = json.loads((path / "config.json").read_text())
    assert cfg["method"] == method and "config" in cfg


def test_tldr_round_trip_keeps_weights_and_noise(tmp_path, tasks):
    learner = make_learner("tldr", 2, 1, 2, **TINY["tldr"]).meta_train(tasks)
    loaded = load(learner.save(tmp_path / "t"))
    np.testing.assert_array_equal(loaded.train_weights, learner.train_weights)
    assert loaded.noise_var == learner.noise_var and loaded.rank == 2


@pytest.fixture()
def saved(tmp_path, tasks):
    return make_learner("tldr", 2, 1, 2, **TINY["tldr"]).meta_train(tasks).save(tmp_path / "ck")


def test_missing_files(tmp_path):
    with pytest.raises(ValueError, match="missing"):
        load(tmp_path / "nothing")


def test_truncated_tensor_file(saved):
    f = saved / "model.safetensors"
    f.write_bytes(f.read_bytes()[:100])
    with pytest.raises(ValueError, match="malformed or truncated"):
        load(saved)


def test_garbage_config(saved):
    (saved / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="malformed checkpoint config"):
        load(saved)


def test_wrong_format_tag(saved):
    edit_config(saved, ["format"], "pickle")
    with pytest.raises(ValueError, match="unknown checkpoint format"):
        load(saved)


def test_shape_mismatch_with_config(saved):
    edit_config(saved, ["config", "hidden"], [16, 8])
    with pytest.raises(ValueError, match="implies"):
        load(saved)


def test_tensor_table_mismatch(saved):
    edit_config(saved, ["tensors", "input_mean"], [3])
    with pytest.raises(ValueError, match="input_mean"):
        load(saved)


def test_unknown_method_and_wrong_class(saved):
    with pytest.raises(ValueError, match="not 'maml'"):
        from tldr_gym.meta.maml import MAML

        MAML.load(saved)
    edit_config(saved, ["method"], "reptile")
    with pytest.raises(ValueError, match="valid methods"):
        load(saved)


def test_unknown_config_field(saved):
    edit_config(saved, ["config", "bogus"], 1)
    with pytest.raises(ValueError, match="bogus"):
        TLDR.load(saved)


def test_no_pickle_in_checkpoint(saved):
    data = (saved / "model.safetensors").read_bytes()
    assert b"\x80\x04" not in data[:16]  # no pickle protocol header
    header_len = int.from_bytes(data[:8], "little")
    json.loads(data[8 : 8 + header_len])
