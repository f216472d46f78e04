"""The boundaries ARCHITECTURE.md promises, kept by reading every import in the two packages.

Nodes of the import graph are the packages' folders (``voke.live``, ``voke_align.app``...) and
their top-level modules (``voke.config``, ``voke_align.realign``...). Imports inside functions
count: a lazy import is still a dependency.
"""

from __future__ import annotations

import ast
import graphlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("voke", "voke_align")


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _import_statements(path: Path) -> list[tuple[str, list[str] | None]]:
    """Each import of ``path`` as (absolute module, names taken from it): ``import a.b`` gives
    ("a.b", None), ``from .b import c`` in package a gives ("a.b", ["c"])."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    statements: list[tuple[str, list[str] | None]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            statements += [(alias.name, None) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package[: len(package) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            statements.append((base, [alias.name for alias in node.names]))
    return statements


def _imported_modules(path: Path) -> list[str]:
    """Every absolute module name that ``path`` imports (``from a.b import c`` gives a.b, a.b.c)."""
    names = []
    for base, taken in _import_statements(path):
        names.append(base)
        names += [f"{base}.{name}" for name in taken or ()]
    return names


def _node(module: str) -> str | None:
    """The graph node of a module of ours: its folder below the package, or the module itself."""
    parts = module.split(".")
    if parts[0] not in PACKAGES or len(parts) == 1:
        return parts[0] if parts[0] in PACKAGES else None
    folder = ROOT / parts[0] / parts[1]
    if folder.is_dir() or folder.with_suffix(".py").is_file():
        return f"{parts[0]}.{parts[1]}"
    return None  # a name imported from the package's __init__, not a module


def _sources() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def _folder_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in _sources():
        source = _node(_module_name(path))
        targets = graph.setdefault(source, set())
        for name in _imported_modules(path):
            target = _node(name)
            if target is not None and target != source and target not in PACKAGES:
                targets.add(target)
    return graph


def test_no_folder_level_import_cycle():
    graph = _folder_graph()
    assert len(graph) > 20  # the walk found the packages' folders and modules
    try:
        list(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as cycle:
        pytest.fail(f"import cycle between folders: {' -> '.join(reversed(cycle.args[1]))}")


def test_voke_never_imports_voke_align():
    offenders = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in (ROOT / "voke").rglob("*.py")
        for name in _imported_modules(path)
        if name.split(".")[0] == "voke_align"
    ]
    assert offenders == []


def test_only_the_web_app_imports_viser():
    app = ROOT / "voke_align" / "app"
    importers = {
        path.relative_to(ROOT).as_posix()
        for path in _sources()
        if any(name.split(".")[0] == "viser" for name in _imported_modules(path))
    }
    assert importers  # the app does import it: the test reads what it claims to read
    outside = sorted(p for p in importers if not (ROOT / p).is_relative_to(app))
    assert outside == []


def test_code_cites_only_this_repository():
    architecture = (ROOT / "ARCHITECTURE.md").read_text(encoding="utf-8")
    headings = set(re.findall(r"^##+ (.+)$", architecture, flags=re.MULTILINE))
    numbered = {h.split(".")[0] for h in headings if re.match(r"\d+\.", h)}
    for path in [*_sources(), ROOT / "README.md", ROOT / "Makefile"]:
        text = path.read_text(encoding="utf-8")
        assert "DESIGN.md" not in text, (
            f"{path.relative_to(ROOT)} cites a file outside the repository"
        )
        for section in re.findall(r"ARCHITECTURE\.md,? section (\d+)", text):
            assert section in numbered, f"{path.relative_to(ROOT)}: no section {section}"


@pytest.mark.parametrize("package", ["voke.live", "voke_align"])
def test_public_faces_export_their_names_and_import_light(package):
    code = (
        "import importlib, sys\n"
        f"pkg = importlib.import_module({package!r})\n"
        "heavy = sorted(m for m in ('torch', 'cv2', 'viser', 'mujoco') if m in sys.modules)\n"
        "assert heavy == [], heavy\n"
        "missing = [n for n in pkg.__all__ if getattr(pkg, n, None) is None]\n"
        "assert missing == [], missing\n"
        "print(len(pkg.__all__))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300
    )
    assert result.returncode == 0, result.stderr
    assert int(result.stdout) >= 10


def test_the_sources_package_exports_what_users_call():
    import voke.sources as sources

    for name in ("FrameSource", "StereoFrame", "SimSource", "DatasetSource", "open_source"):
        assert name in sources.__all__ and hasattr(sources, name)
    assert callable(sources.source_spec)


def test_the_lint_rules_hold_docstring_rules_included():
    """``ruff check`` with the project's rules (pyproject.toml: Google-style docstrings on
    public functions among them) passes on the whole repository."""
    result = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "--output-format", "concise", "."],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout[-3000:]


def _layers() -> dict[str, int]:
    """Each node of section 3's layer lists and its height: higher layers may import lower ones.

    The lists are the two code blocks of ARCHITECTURE.md section 3, ``voke``'s first; one line a
    layer, names separated by commas, a comment in parentheses. Every layer of ``voke_align``
    stands above every layer of ``voke``.
    """
    text = (ROOT / "ARCHITECTURE.md").read_text(encoding="utf-8")
    section = text.split("## 3. Boundaries", 1)[1].split("\n## 4.", 1)[0]
    blocks = re.findall(r"```\n(.*?)```", section, flags=re.DOTALL)
    assert len(blocks) == 2, "section 3 lists voke's layers, then voke_align's"
    heights: dict[str, int] = {}
    height = 0
    for package, block in zip(PACKAGES, blocks, strict=True):
        for line in block.splitlines():
            names = line.split("(", 1)[0].strip()
            if not names:
                continue
            height += 1
            for name in names.split(","):
                heights[f"{package}.{name.strip()}"] = height
    return heights


def test_every_module_imports_only_from_its_layer_or_below():
    heights = _layers()
    graph = _folder_graph()
    nodes = {n for n in graph if n not in PACKAGES and not n.endswith(".__main__")}
    unlisted = sorted(nodes - heights.keys())
    assert unlisted == [], f"not in ARCHITECTURE.md section 3's layer lists: {unlisted}"
    stale = sorted(heights.keys() - nodes)
    assert stale == [], f"ARCHITECTURE.md section 3 lists what does not exist: {stale}"
    upward = sorted(
        f"{source} (layer {heights[source]}) imports {target} (layer {heights[target]})"
        for source in nodes
        for target in graph[source]
        if target in heights and heights[target] > heights[source]
    )
    assert upward == []


def _file_of(module: str) -> Path | None:
    """The file that defines ``module`` when it is one of ours (a module or a package's init)."""
    path = ROOT.joinpath(*module.split("."))
    if path.with_suffix(".py").is_file():
        return path.with_suffix(".py")
    if (path / "__init__.py").is_file():
        return path / "__init__.py"
    return None


def _file_dependencies(path: Path) -> set[Path]:
    """The files of ours that ``path`` imports, lazy imports counted: ``from a.b import c``
    depends on ``a/b/c.py`` when that is a module, else on ``a.b``'s own file."""
    modules: list[str] = []
    for base, taken in _import_statements(path):
        if taken is None:
            modules.append(base)
        for name in taken or ():
            full = f"{base}.{name}"
            modules.append(full if _file_of(full) else base)
    files = {_file_of(m) for m in modules if m.split(".")[0] in PACKAGES}
    return {f for f in files if f is not None and f != path}


def test_no_file_level_import_cycle():
    """Module by module: a package's init re-exporting its modules is no cycle with them; a
    module importing a sibling that imports it back is."""
    graph = {path: _file_dependencies(path) for path in _sources()}
    assert sum(len(targets) for targets in graph.values()) > 200
    try:
        list(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as cycle:
        files = [p.relative_to(ROOT).as_posix() for p in reversed(cycle.args[1])]
        pytest.fail(f"import cycle between files: {' -> '.join(files)}")


@pytest.mark.parametrize("cli", ["voke.cli", "voke_align.cli"])
def test_building_a_command_line_imports_nothing_heavy(cli):
    """ARCHITECTURE.md section 3: `voke --help` and `voke-align --help` build every parser without
    importing torch, OpenCV, MuJoCo, viser, numba, matplotlib or scipy."""
    code = (
        "import importlib, sys\n"
        f"importlib.import_module({cli!r}).build_parser()\n"
        "heavy = ('torch', 'cv2', 'mujoco', 'viser', 'numba', 'matplotlib', 'scipy')\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"
