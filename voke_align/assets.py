"""Static files of the web app (help text, screenshots).

Edited in the repository's top-level ``web_assets/`` folder; a wheel ships them as package data
``voke_align/web_assets/`` (see ``setup.py``). :func:`read_text` reads either.
"""

from __future__ import annotations

from pathlib import Path

from voke.builtin import data_dir


def assets_dir() -> Path:
    """The folder of the web assets: packaged, or the source checkout's ``web_assets/``."""
    return data_dir("voke_align", "web_assets")


def read_text(name: str) -> str:
    """The text of asset ``name`` (for example ``help.md``).

    Raises:
        FileNotFoundError: there is no such asset.
    """
    path = assets_dir() / name
    if not path.is_file():
        raise FileNotFoundError(f"web asset {name!r} not found in {assets_dir()}")
    return path.read_text(encoding="utf-8")
