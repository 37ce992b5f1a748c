"""Command-line options generated from the config dataclasses: defaults and help live once, in
the dataclass (its field default and the docstring under the field)."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import textwrap
from typing import Any


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass (what CleanRL-style configs document)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body  # type: ignore[attr-defined]
        for node, nxt in zip(body, body[1:]):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def field_default(cls: type, name: str) -> Any:
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:
                return f.default_factory()
            return None  # a required field
    raise ValueError(f"{cls.__name__} has no field {name!r}")


def add_field(
    parser: argparse.ArgumentParser, cls: type, name: str, *flags: str, show_default: bool = True, **kwargs: Any
) -> argparse.Action:
    """``--name`` (or ``flags``) with the default and the help of ``cls.name``."""
    flags = flags or (f"--{name.replace('_', '-')}",)
    default = field_default(cls, name)
    doc = field_docs(cls).get(name, "")
    shown = f" (default {default})" if show_default and default not in (None, [], ()) else ""
    kwargs.setdefault("help", (doc + shown).replace("%", "%%"))
    kwargs.setdefault("dest", name)
    if kwargs.get("action") not in ("store_true", "store_false"):
        kwargs.setdefault("default", list(default) if isinstance(default, tuple) else default)
        if "type" not in kwargs and isinstance(default, (int, float)) and not isinstance(default, bool):
            kwargs["type"] = type(default)
    else:
        kwargs.setdefault("default", default)
    return parser.add_argument(*flags, **kwargs)


#: the fields that set up an episode, shared by ``evaluate`` and ``rollout`` (in this order)
EPISODE_FIELDS = ("scenario", "start_on_reference", "reference", "sensing", "bandwidth", "forgetting")


def add_episode_fields(parser: argparse.ArgumentParser, cls: type) -> None:
    """The options of :data:`EPISODE_FIELDS`, with the defaults and help of ``cls``."""
    for name in EPISODE_FIELDS:
        flag: dict[str, Any] = {"action": "store_true"} if name == "start_on_reference" else {}
        if name == "bandwidth":
            flag["type"] = float  # its default None means the sensing mode's
        add_field(parser, cls, name, **flag)


def optional_int(text: str) -> int | None:
    """An integer option whose config field may be None: ``none`` gives None (switched off)."""
    if text.strip().lower() == "none":
        return None
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer or 'none', got {text!r}") from None


def config_kwargs(args: argparse.Namespace, cls: type) -> dict[str, Any]:
    """The fields of ``cls`` that the parsed ``args`` hold (by destination name)."""
    names = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in vars(args).items() if k in names}
