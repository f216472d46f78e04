"""Package faces whose names are imported on first use (PEP 562).

A package's ``__init__.py`` lists the names it exports and the module each comes from, and
gets its module-level ``__getattr__`` and ``__dir__`` from :func:`lazy_exports`, so that
importing the package loads none of the heavy modules behind it.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping


def lazy_exports(
    package: str, exports: Mapping[str, str], package_globals: Mapping[str, object]
) -> tuple[Callable[[str], object], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of a package that exports ``exports`` lazily.

    Args:
        package: the package's name, for the error of an unknown attribute.
        exports: ``{name: module it is imported from}``.
        package_globals: the package's ``globals()``, which ``__dir__`` lists too.

    Returns:
        (``__getattr__``, ``__dir__``) to assign at the package's module level.
    """

    def get_attribute(name: str) -> object:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(module), name)

    def list_names() -> list[str]:
        return sorted([*package_globals, *exports])

    return get_attribute, list_names
