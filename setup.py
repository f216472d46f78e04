"""The build step that ships the repository's data folders inside the packages.

``configs/`` (robots, rigs, boards, marker rings, training and live configs) and ``web_assets/``
(the web app's help text and screenshots) are edited at the top of the repository and copied
into the wheel as ``voke/configs/`` and ``voke_align/web_assets/``; ``voke.builtin.data_dir``
finds either place. Everything else is in ``pyproject.toml``.
"""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent

#: (folder at the top of the repository, package whose data it becomes)
SHIPPED_FOLDERS = (("configs", "voke"), ("web_assets", "voke_align"))


def shipped_files(folder: str) -> list[Path]:
    """The files of a data folder, relative to it (no caches)."""
    base = ROOT / folder
    return sorted(
        p.relative_to(base)
        for p in base.rglob("*")
        if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc"
    )


class BuildPyWithData(build_py):
    """``build_py`` that also copies :data:`SHIPPED_FOLDERS` into the built packages.

    An editable install reads the top-level folders directly and copies nothing.
    """

    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return
        for folder, package in SHIPPED_FOLDERS:
            for rel in shipped_files(folder):
                dest = Path(self.build_lib, package, folder, rel)
                self.mkpath(str(dest.parent))
                self.copy_file(str(ROOT / folder / rel), str(dest))


setup(cmdclass={"build_py": BuildPyWithData})
