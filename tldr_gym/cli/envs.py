"""``tldr-gym envs``: the registered envs and their physical parameter ranges per split."""

from __future__ import annotations

import argparse


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("envs", help="list the registered env ids with their parameters and ranges per split")
    p.add_argument("--markdown", action="store_true", help="print Markdown tables instead of plain text")
    p.set_defaults(func=list_envs)


def list_envs(args: argparse.Namespace) -> int:
    from tldr_gym.envs import ENV_IDS, SWINGUP_ENVS, env_class

    tasks = [(e, env_class(e), f"tracks joints {list(env_class(e).tracked_joints)}") for e in ENV_IDS]
    tasks += [(s.id, s.env_cls, "swing-up and balance, from hanging") for s in SWINGUP_ENVS.values()]
    for env_id, cls, task in tasks:
        dist = cls.make_system(9.81).distribution
        limits = ", ".join(f"{t:g}" for t in cls.torque_limits)
        print(f"{env_id}  ({cls.__name__}; torque limits [{limits}] N m; {task})")
        if args.markdown:
            print(dist.table())
        else:
            width = max(len("parameter"), *(len(n) for n in dist.ranges))
            print(f"  {'parameter':<{width}}  {'unit':<10} {'train / test':<16} ood")
            for name, r in dist.ranges.items():
                print(f"  {name:<{width}}  {r.unit:<10} {r.describe('train'):<16} {r.describe('ood')}")
        print()
    return 0
