"""Retrain the pretrained checkpoints shipped in ``tldr_gym/pretrained`` and measure them.

Each is exactly what ``tldr-gym train --env ID --method M`` trains (the env's data spec and the
learner's preset); only ``config.json`` and ``model.safetensors`` are copied into the package.
Then ``tldr-gym evaluate`` runs each on the first episodes of the test split at K = r and
``index.json`` records the median tracking RMSE it reached (what ``tests/test_pretrained.py``
checks against).

    .venv/bin/python scripts/make_pretrained.py [--envs ...] [--methods ...] [--work runs/pretrained]

``--rehash-only`` retrains nothing: it re-seals the shipped checkpoints' ``config.json``
(:func:`tldr_gym.meta.checkpoints.rehash`: the header checksum over the config as it is now and
the tensors, which are checked against their own checksum and left untouched).

``--rewrite-configs`` retrains nothing: it loads each shipped checkpoint and writes the
``config.json`` the current code writes for that learner (a config field added since it was
trained, at its default), the tensors checked unchanged byte for byte.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

from joblib import Parallel, delayed

import tldr_gym  # noqa: F401
from tldr_gym import pretrained
from tldr_gym.evaluation import EvaluateConfig, evaluate
from tldr_gym.meta import checkpoint_info, load
from tldr_gym.training.learners import data_file, train_for_env, trained_spec, training_spec
from tldr_gym.training.transitions import collect_training_data

ENVS = ("tldr_gym/Pendulum-v0", "tldr_gym/TwoLinkArm-v0", "tldr_gym/Acrobot-v0")
METHODS = ("tldr", "tldr-rb", "maml", "anil", "coda")
#: episodes of the test split each checkpoint is measured on (index.json; the slow test reruns them)
EPISODES = 3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", default=list(ENVS))
    parser.add_argument("--methods", nargs="+", default=list(METHODS))
    parser.add_argument("--work", default="runs/pretrained", help="training data and full checkpoints")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--rehash-only", action="store_true", help="re-seal the shipped configs; train nothing")
    parser.add_argument("--rewrite-configs", action="store_true", help="rewrite the shipped config.json only")
    args = parser.parse_args()
    if args.rewrite_configs:
        for env_id in args.envs:
            for method in args.methods:
                rewrite_config(env_id, method)
        return
    if args.rehash_only:
        from tldr_gym.meta.checkpoints import rehash

        for env_id in args.envs:
            for method in args.methods:
                rehash(pretrained.ROOT / env_id.split("/")[-1] / method)
                print(f"re-sealed {env_id.split('/')[-1]}/{method}", flush=True)
        return
    work = Path(args.work)
    t0 = time.perf_counter()
    specs = {(e, m): training_spec(e, m) for e in args.envs for m in args.methods}
    data = {e: work / "data" / f"{e.split('/')[-1]}.npz" for e in args.envs}
    Parallel(n_jobs=args.jobs)(
        delayed(collect_training_data)(
            specs[(e, args.methods[0])]["data"], str(data_file(data[e], specs[(e, args.methods[0])]["data"]))
        )
        for e in args.envs
    )
    todo = [(e, m) for (e, m), s in specs.items() if trained_spec(work / e.split("/")[-1] / m) != s]
    for r in Parallel(n_jobs=args.jobs, return_as="generator_unordered")(
        delayed(train_for_env)(specs[k], str(work / k[0].split("/")[-1] / k[1]), str(data[k[0]])) for k in todo
    ):
        print(f"trained {r['method']} for {r['env_id']} in {r['wall_time']:.0f} s", flush=True)
    index = pretrained.index_file()
    for env_id, method in specs:
        name = env_id.split("/")[-1]
        target = pretrained.ROOT / name / method
        target.mkdir(parents=True, exist_ok=True)
        for f in ("config.json", "model.safetensors"):
            shutil.copy2(work / name / method / f, target / f)
        doc = evaluate(
            EvaluateConfig(
                env_id,
                [method],
                str(work / "eval" / name / method),
                episodes=EPISODES,
                checkpoints=str(pretrained.ROOT / name),
                n_jobs=1,
                progress=False,
            ),
            checkpoints_may_change=True,  # retrained in place: their episodes rerun
        )
        row = doc["summary"][0]
        index[f"{name}/{method}"] = {
            "episodes": EPISODES,
            "split": "test",
            "shots": doc["shots"],
            "median_rmse": row["median_rmse"],
            "median_rmse_after_adaptation": row["median_rmse_after_adaptation"],
        }
        print(f"{name}/{method}: median RMSE {row['median_rmse']:.2e} rad over {EPISODES} test episodes", flush=True)
    pretrained.INDEX.write_text(json.dumps(dict(sorted(index.items())), indent=1) + "\n")
    print(f"done in {time.perf_counter() - t0:.0f} s")


def rewrite_config(env_id: str, method: str) -> None:
    """The shipped checkpoint's files as the current code writes them: ``config.json`` (a field
    added since, at its default; the seal) and the tensor file's header (its format string), the
    tensors' values checked unchanged, dtype and bit for bit."""
    from safetensors.numpy import load_file

    source = pretrained.path(env_id, method)
    learner = load(source, method=method, env_id=env_id)
    with tempfile.TemporaryDirectory(dir=source) as tmp:
        out = Path(learner.save(Path(tmp) / "ck", metadata=checkpoint_info(source)["metadata"]))
        old, new = load_file(source / "model.safetensors"), load_file(out / "model.safetensors")
        same = old.keys() == new.keys() and all(
            old[k].dtype == new[k].dtype and old[k].tobytes() == new[k].tobytes() for k in old
        )
        if not same:
            raise RuntimeError(f"{source}: re-saving changed the tensors; retrain instead")
        os.replace(out / "model.safetensors", source / "model.safetensors")
        os.replace(out / "config.json", source / "config.json")
    print(f"rewrote {source}", flush=True)


if __name__ == "__main__":
    main()
