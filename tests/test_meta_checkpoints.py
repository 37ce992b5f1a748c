"""Checkpoints: safetensors + JSON round trips, validated headers, checksums, identical bytes."""

import hashlib
import json
import math

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from tldr_gym.meta import checkpoint_info, learner_names, load, make_learner
from tldr_gym.meta.checkpoints import safetensors_bytes, seal
from tldr_gym.meta.maml import MAML
from tldr_gym.meta.tasks import grid_tasks
from tldr_gym.meta.tldr import TLDR

TINY = {
    "tldr": {"steps": 30},
    "maml": {"steps": 3, "inner_steps": 1, "adapt_steps": 3},
    "anil": {"steps": 3, "inner_steps": 1, "adapt_steps": 3},
    "coda": {"steps": 30, "adapt_steps": 3},
}
# tldr-rb reads a chain's (sin q, cos q, q', q''), not these toy inputs: tests/test_structured_tldr.py
METHODS = tuple(m for m in learner_names() if m != "tldr-rb")


def edit_config(saved, path, value, reseal=True):
    """Set one field of a saved checkpoint's config.json (``path``: the keys down to it), and by
    default re-seal its header checksum: a crafted checkpoint, so the field's own check is tested."""
    cfg = json.loads((saved / "config.json").read_text())
    node = cfg
    for key in path[:-1]:
        node = node[key]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    if reseal and isinstance(cfg, dict):
        cfg = seal(cfg)
    (saved / "config.json").write_text(json.dumps(cfg))


class _Delete:
    def __repr__(self):
        return "DELETE"  # a stable test id, the same in every xdist worker


DELETE = _Delete()


def rewrite_tensors(saved, edit):
    """Rewrite the tensor file through ``edit(tensors)``, with a matching checksum and table."""
    tensors = load_file(str(saved / "model.safetensors"))
    edit(tensors)
    data = safetensors_bytes(tensors, {"format": "tldr-gym-meta/2"})
    (saved / "model.safetensors").write_bytes(data)
    edit_config(saved, ["tensors_sha256"], hashlib.sha256(data).hexdigest())
    edit_config(saved, ["tensors"], {k: list(v.shape) for k, v in tensors.items()})


@pytest.fixture(scope="module")
def tasks():
    return grid_tasks("dipole", "train", n_points=49)


@pytest.mark.parametrize("method", METHODS)
def test_round_trip(tmp_path, tasks, method):
    learner = make_learner(method, 2, 1, 2, **TINY[method]).meta_train(tasks)
    path = learner.save(tmp_path / method, metadata={"system": "dipole"})
    assert (path / "model.safetensors").is_file() and (path / "config.json").is_file()
    loaded = load(path, method=method, system="dipole")
    assert type(loaded) is type(learner)
    x, y = tasks[0].x, tasks[0].y
    np.testing.assert_array_equal(loaded.prior().predict(x), learner.prior().predict(x))
    np.testing.assert_array_equal(loaded.adapt(x[:5], y[:5]).predict(x), learner.adapt(x[:5], y[:5]).predict(x))
    assert type(learner).load(path).name == method
    info = checkpoint_info(path)
    assert info["method"] == method and info["input_dim"] == 2 and info["n_outputs"] == 1
    assert info["rank"] == (None if method in ("maml", "anil") else 2)
    assert info["metadata"] == {"system": "dipole"} and info["history"] == learner.history
    assert info["output_scale"] == learner.output_scale and "config" in info


def test_tldr_round_trip_keeps_weights_and_noise(tmp_path, tasks):
    learner = make_learner("tldr", 2, 1, 2, **TINY["tldr"]).meta_train(tasks)
    loaded = load(learner.save(tmp_path / "t"))
    np.testing.assert_array_equal(loaded.train_weights, learner.train_weights)
    np.testing.assert_array_equal(loaded.singular_values, learner.singular_values)
    assert loaded.noise_var == learner.noise_var and loaded.rank == 2


@pytest.mark.parametrize("method", METHODS)
def test_identical_training_gives_identical_bytes(tmp_path, tasks, method):
    """Two saves of one learner, and a second training with the same seed: the same bytes."""
    a = make_learner(method, 2, 1, 2, **TINY[method]).meta_train(tasks)
    b = make_learner(method, 2, 1, 2, **TINY[method]).meta_train(tasks)
    paths = [a.save(tmp_path / "a1"), a.save(tmp_path / "a2"), b.save(tmp_path / "b")]
    for name in ("model.safetensors", "config.json"):
        blobs = {(p / name).read_bytes() for p in paths}
        assert len(blobs) == 1, name
    data = (paths[0] / "model.safetensors").read_bytes()
    header = json.loads(data[8 : 8 + int.from_bytes(data[:8], "little")])
    assert list(header["__metadata__"]) == sorted(header["__metadata__"])
    assert json.loads((paths[0] / "config.json").read_text())["tensors_sha256"] == hashlib.sha256(data).hexdigest()


@pytest.fixture()
def saved(tmp_path, tasks):
    return make_learner("tldr", 2, 1, 2, **TINY["tldr"]).meta_train(tasks).save(tmp_path / "ck")


@pytest.fixture(scope="module")
def maml_saved(tmp_path_factory, tasks):
    path = tmp_path_factory.mktemp("maml") / "ck"
    return (
        make_learner("maml", 2, 1, None, **TINY["maml"])
        .meta_train(tasks)
        .save(path, metadata={"env_id": "tldr_gym/TwoLinkArm-v0", "rows": "both"})
    )


def test_missing_files(tmp_path):
    with pytest.raises(ValueError, match="missing"):
        load(tmp_path / "nothing")


def test_flipped_tensor_bytes_fail_the_checksum(saved):
    f = saved / "model.safetensors"
    data = bytearray(f.read_bytes())
    data[-3] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="tensors_sha256.*corrupted, truncated or was modified"):
        load(saved)
    assert checkpoint_info(saved)["method"] == "tldr"  # the header alone reads without the tensors


def test_truncated_tensor_file(saved):
    f = saved / "model.safetensors"
    f.write_bytes(f.read_bytes()[:100])
    with pytest.raises(ValueError, match="truncated"):
        load(saved)
    # a truncated file whose checksum was updated too is still refused by the parser
    edit_config(saved, ["tensors_sha256"], hashlib.sha256(f.read_bytes()).hexdigest())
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


def test_old_checkpoints_without_checksum_are_refused(saved):
    edit_config(saved, ["tensors_sha256"], DELETE)
    with pytest.raises(ValueError, match="tensors_sha256.*retrain"):
        load(saved)
    edit_config(saved, ["format"], "tldr-gym-meta/1")
    with pytest.raises(ValueError, match="old format.*retrain"):
        checkpoint_info(saved)


def test_shape_mismatch_with_config(saved):
    edit_config(saved, ["config", "hidden"], [16, 8])
    with pytest.raises(ValueError, match="implies"):
        load(saved)


def test_tensor_table_mismatch(saved):
    edit_config(saved, ["tensors", "input_mean"], [3])
    with pytest.raises(ValueError, match="input_mean"):
        load(saved)


def test_non_positive_input_std_is_refused(saved):
    rewrite_tensors(saved, lambda t: t.__setitem__("input_std", torch.zeros_like(t["input_std"])))
    with pytest.raises(ValueError, match="input_std.*positive"):
        load(saved)


def test_tensor_shape_inconsistent_with_config_is_refused(saved):
    rewrite_tensors(saved, lambda t: t.__setitem__("train_weights", torch.zeros(9, 3, dtype=torch.float64)))
    with pytest.raises(ValueError, match="train_weights.*implies"):
        load(saved)


def test_method_mismatch_names_both(maml_saved):
    with pytest.raises(ValueError, match=r"holds method 'maml', asked for 'tldr'"):
        load(maml_saved, method="tldr")
    with pytest.raises(ValueError, match=r"holds method 'maml', asked for 'tldr'"):
        TLDR.load(maml_saved)
    with pytest.raises(ValueError, match="valid methods"):
        load(maml_saved, method="reptile")


def test_env_mismatch_and_missing_env(maml_saved, saved):
    assert isinstance(load(maml_saved, method="maml", env_id="tldr_gym/TwoLinkArm-v0"), MAML)
    with pytest.raises(ValueError, match=r"env_id 'tldr_gym/TwoLinkArm-v0', asked for 'tldr_gym/Acrobot-v0'"):
        load(maml_saved, env_id="tldr_gym/Acrobot-v0")
    with pytest.raises(ValueError, match="records no env_id"):
        load(saved, env_id="tldr_gym/Acrobot-v0")
    with pytest.raises(ValueError, match="records no system"):
        load(maml_saved, system="dipole")


def test_unknown_method_and_wrong_class(saved):
    with pytest.raises(ValueError, match="holds method 'tldr', asked for 'maml'"):
        MAML.load(saved)
    edit_config(saved, ["method"], "reptile")
    with pytest.raises(ValueError, match="valid methods"):
        load(saved)


def test_unknown_config_field(saved):
    edit_config(saved, ["config", "bogus"], 1)
    with pytest.raises(ValueError, match="bogus"):
        TLDR.load(saved)


BAD_FIELDS = [
    (["input_dim"], "2"),
    (["input_dim"], 2.0),
    (["input_dim"], 0),
    (["input_dim"], True),
    (["input_dim"], DELETE),
    (["n_outputs"], "1"),
    (["n_outputs"], 1.5),
    (["n_outputs"], -1),
    (["rank"], "2"),
    (["rank"], 2.9),
    (["rank"], 0),
    (["rank"], None),
    (["rank"], 3),
    (["output_scale"], -1.0),
    (["output_scale"], 0),
    (["output_scale"], "1"),
    (["output_scale"], math.nan),
    (["output_scale"], math.inf),
    (["noise_var"], 0.0),
    (["noise_var"], -1e-3),
    (["noise_var"], math.nan),
    (["noise_var"], "small"),
    (["singular_values"], "big"),
    (["singular_values"], [math.nan]),
    (["singular_values"], [-1.0]),
    (["history"], "long"),
    (["history"], [1, 2]),
    (["history"], [{"step": "a"}]),
    (["history"], [{"step": math.inf}]),
    (["metadata"], []),
    (["config"], []),
    (["config", "hidden"], 16),
    (["config", "steps"], 3.5),
    (["config", "affine"], "yes"),
    (["tensors"], []),
    (["tensors_sha256"], "zz"),
]


@pytest.mark.parametrize(("path", "value"), BAD_FIELDS, ids=lambda v: repr(v))
def test_corrupted_header_field_is_refused_by_name(saved, path, value):
    edit_config(saved, path, value)
    field = path[-1] if path[0] != "rank" or value != 3 else "rank"
    with pytest.raises(ValueError) as err:
        load(saved)
    msg = str(err.value)
    assert repr(field) in msg or field in msg, msg
    assert str(saved) in msg, msg


def test_maml_checkpoint_refuses_a_rank(maml_saved, tmp_path):
    import shutil

    copy = tmp_path / "m"
    shutil.copytree(maml_saved, copy)
    edit_config(copy, ["rank"], 2)
    with pytest.raises(ValueError, match="'rank' = 2 is invalid; method 'maml' has no rank"):
        load(copy)


def test_no_pickle_in_checkpoint(saved):
    data = (saved / "model.safetensors").read_bytes()
    assert b"\x80\x04" not in data[:16]  # no pickle protocol header
    header_len = int.from_bytes(data[:8], "little")
    json.loads(data[8 : 8 + header_len])
    assert set(load_file(str(saved / "model.safetensors"))) == set(checkpoint_info(saved)["tensors"])
