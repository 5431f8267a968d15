"""Names of a package that load their modules on first use (PEP 562)."""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable


def attributes(package: str, table: dict[str, tuple[str, str]]) -> tuple[Callable[[str], object], Callable[[], list]]:
    """The module ``__getattr__`` and ``__dir__`` of ``package`` for the lazy names of ``table``
    (public name -> (submodule, attribute)); any submodule loads the same way on first use."""
    namespace = importlib.import_module(package).__dict__

    def getattr_(name: str) -> object:
        if name in table:
            module, attribute = table[name]
            value = getattr(importlib.import_module(f".{module}", package), attribute)
        elif not name.startswith("_") and importlib.util.find_spec(f".{name}", package) is not None:
            value = importlib.import_module(f".{name}", package)
        else:
            raise AttributeError(f"module '{package}' has no attribute '{name}'")
        namespace[name] = value
        return value

    def dir_() -> list[str]:
        return sorted({*namespace, *table})

    return getattr_, dir_


class Module:
    """A module imported on its first attribute access: ``meshio = Module("meshio")`` at the top of
    a file costs nothing until a writer uses it."""

    def __init__(self, name: str) -> None:
        self._name = name

    def __getattr__(self, attribute: str) -> object:
        return getattr(importlib.import_module(self._name), attribute)
