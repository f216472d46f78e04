"""Static files of the VOKE web app (help text, screenshots), packaged with the wheel.

Read them with :func:`read_text`, which works from a source checkout and an installed wheel.
"""

from __future__ import annotations

from importlib import resources


def read_text(name: str) -> str:
    """The text of asset ``name`` (for example ``help.md``).

    Raises:
        FileNotFoundError: there is no such asset.
    """
    path = resources.files(__name__) / name
    if not path.is_file():
        raise FileNotFoundError(f"web asset {name!r} not found in {resources.files(__name__)}")
    return path.read_text(encoding="utf-8")
