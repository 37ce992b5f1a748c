"""A package's face that imports nothing until a name is used (PEP 562), so that ``import
tldr_gym.X`` and the CLI's ``--help`` stay cheap."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

from tldr_gym._moved import moved_name


def lazy_names(package: str, table: Mapping[str, str]) -> Callable[[str], Any]:
    """The ``__getattr__`` of ``package``: a name of ``table`` (name -> submodule, relative to the
    package) loads its submodule on first use; a name that moved out in 0.2 resolves with a
    ``DeprecationWarning``; any other raises ``AttributeError``."""

    def __getattr__(name: str) -> Any:
        if name in table:
            return getattr(importlib.import_module(f"{package}.{table[name]}"), name)
        return moved_name(package, name)

    return __getattr__
