"""Re-seal checkpoints whose checksum covers their tensors only (format ``tldr-gym-meta/2``).

This version seals the whole header (config and tensors, :mod:`tldr_gym.meta.checkpoints`) and
refuses a checkpoint of the older format. Re-sealing touches no tensor: it checks the tensor file
against the checksum the old header holds, then seals the header as it is. Run it only on
checkpoints whose ``config.json`` you trust (whatever it holds is sealed)::

    python -m tldr_gym.meta.rehash DIR [DIR ...]
"""

from __future__ import annotations

import argparse
import sys

from tldr_gym.meta.checkpoints import rehash


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tldr_gym.meta.rehash", description=__doc__.split("\n\n")[0])
    parser.add_argument("dirs", nargs="+", metavar="DIR", help="checkpoint folders (config.json + model.safetensors)")
    args = parser.parse_args(argv)
    failed = 0
    for d in args.dirs:
        try:
            rehash(d)
            print(f"re-sealed {d}")
        except ValueError as exc:
            print(f"python -m tldr_gym.meta.rehash: error: {exc}", file=sys.stderr)
            failed += 1
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
