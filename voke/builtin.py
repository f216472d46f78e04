"""Built-in configs and data files, found by name from any folder.

The repository's top-level ``configs/`` and ``web_assets/`` folders are where these files are
edited. A wheel ships copies of them inside the packages (``voke/configs/``,
``voke_align/web_assets/``; the build step is ``setup.py``); a source checkout reads the
top-level folders directly. :func:`data_dir` picks whichever exists, so code never depends on
the current folder.

Config arguments (``--robot``, ``--rig``, ``--board``, ``--markers``, ``--config``) take a path or
a built-in name: ``waxcast-stripes`` is ``configs/robots/waxcast-stripes.yaml``. An argument
is a name when it has no folder part, no ``.yaml`` suffix and is no existing file.
"""

from __future__ import annotations

import os
import shutil
from importlib import resources
from pathlib import Path

from voke.errors import ConfigError

#: The kinds of built-in config, each with its folder under ``configs/``.
CONFIG_FOLDERS = {
    "robot": "robots",
    "rig": "rigs",
    "board": "boards",
    "markers": "markers",
    "train": "train",
    "live": "live",
}

#: The config class each kind loads into (by class name, to keep this module import-light).
KIND_OF_CLASS = {
    "RobotConfig": "robot",
    "RigConfig": "rig",
    "BoardConfig": "board",
    "MarkerConfig": "markers",
    "TrainConfig": "train",
    "LiveConfig": "live",
}

CONFIG_SUFFIXES = (".yaml", ".yml")

#: The repository root of a source checkout (holds ``configs/`` and ``web_assets/`` there).
CHECKOUT_ROOT = Path(__file__).resolve().parents[1]


def data_dir(package: str, folder: str) -> Path:
    """Where ``folder`` (``configs`` or ``web_assets``) lies.

    Inside ``package`` when installed from a wheel, else at the top of the source checkout.
    """
    packaged = Path(str(resources.files(package))) / folder
    return packaged if packaged.is_dir() else CHECKOUT_ROOT / folder


def configs_dir() -> Path:
    """The folder of the built-in configs (``robots/``, ``rigs/``, ...)."""
    return data_dir("voke", "configs")


def builtin_names(kind: str) -> list[str]:
    """The names of the built-in configs of ``kind`` (``robot``, ``rig``, ...), sorted."""
    folder = configs_dir() / CONFIG_FOLDERS[kind]
    return sorted(p.stem for p in folder.glob("*.yaml"))


def is_name(text: str | os.PathLike) -> bool:
    """Whether a config argument is a built-in name rather than a path."""
    path = Path(text)
    return (
        len(path.parts) == 1
        and path.suffix not in CONFIG_SUFFIXES
        and not path.is_file()
        and str(text) not in ("", ".", "..")
    )


def config_path(kind: str, name_or_path: str | os.PathLike) -> Path:
    """The file of a config argument: a path as given, a name as its built-in file.

    Raises:
        ConfigError: a name that is no built-in config of ``kind`` (the message lists them).
    """
    if not is_name(name_or_path):
        return Path(name_or_path)
    name = str(name_or_path)
    path = configs_dir() / CONFIG_FOLDERS[kind] / f"{name}.yaml"
    if not path.is_file():
        known = ", ".join(builtin_names(kind))
        raise ConfigError(
            f"{name}: no such file and no built-in {kind} config of that name "
            f"(built-in: {known}; see 'voke configs list')"
        )
    return path


def config_path_for_class(cls_name: str, name_or_path: str | os.PathLike) -> Path:
    """:func:`config_path` for the kind that loads into the config class ``cls_name``.

    A class without built-in configs takes paths only.
    """
    kind = KIND_OF_CLASS.get(cls_name)
    return Path(name_or_path) if kind is None else config_path(kind, name_or_path)


def is_builtin(path: str | os.PathLike) -> bool:
    """Whether ``path`` is one of the built-in config files.

    Those are not for writing beside: a reference for the built-in rig goes to the current folder
    instead.
    """
    return Path(path).resolve().is_relative_to(configs_dir().resolve())


def all_builtin() -> list[tuple[str, str, Path]]:
    """Every built-in config as ``(kind, name, file)``, by kind then name."""
    return [
        (kind, name, configs_dir() / folder / f"{name}.yaml")
        for kind, folder in CONFIG_FOLDERS.items()
        for name in builtin_names(kind)
    ]


def find_builtin(name: str) -> Path:
    """The built-in file called ``name`` (``sim``) or ``FOLDER/NAME`` (``robots/segment-arm``).

    ``FOLDER/NAME`` is needed where two kinds share a name.

    Raises:
        ConfigError: no built-in config has that name, or several do.
    """
    folder, _, stem = name.rpartition("/")
    matches = [
        path
        for kind, cfg_name, path in all_builtin()
        if cfg_name == stem and folder in ("", CONFIG_FOLDERS[kind])
    ]
    if len(matches) == 1:
        return matches[0]
    if not matches:
        raise ConfigError(f"{name}: no built-in config of that name (see 'voke configs list')")
    choices = ", ".join(f"{p.parent.name}/{p.stem}" for p in matches)
    raise ConfigError(f"{name}: several built-in configs have that name; give one of {choices}")


def copy_builtin(name: str, dest_dir: str | os.PathLike) -> Path:
    """Copy the built-in config ``name`` (see :func:`find_builtin`) into ``dest_dir`` to edit it.

    An existing file there is kept.

    Raises:
        ConfigError: an unknown or ambiguous name.
        FileExistsError: ``dest_dir`` already holds a file of that name.
        OSError: ``dest_dir`` cannot be written.
    """
    source = find_builtin(name)
    dest = Path(dest_dir) / source.name
    if dest.exists():
        raise FileExistsError(f"{dest}: exists already (delete it or copy elsewhere)")
    Path(dest_dir).mkdir(parents=True, exist_ok=True)
    shutil.copyfile(source, dest)
    return dest


__all__ = [
    "CONFIG_FOLDERS",
    "all_builtin",
    "builtin_names",
    "config_path",
    "config_path_for_class",
    "configs_dir",
    "copy_builtin",
    "data_dir",
    "find_builtin",
    "is_builtin",
    "is_name",
]
