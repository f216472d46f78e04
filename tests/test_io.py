"""voke.io: atomic writes leave the old file on failure and no temporary file behind."""

from __future__ import annotations

import os

import pytest

from voke.io import (
    atomic_open,
    atomic_torch_save,
    atomic_write_bytes,
    atomic_write_text,
    save_figure,
)


def _folder_names(folder) -> list[str]:
    return sorted(os.listdir(folder))


def test_text_and_bytes_are_written_and_parents_created(tmp_path):
    path = tmp_path / "a" / "b" / "note.txt"
    atomic_write_text(path, "grüße\n")
    assert path.read_text(encoding="utf-8") == "grüße\n"
    atomic_write_bytes(path, b"\x00\x01", sync=False)
    assert path.read_bytes() == b"\x00\x01"
    assert _folder_names(path.parent) == ["note.txt"]


@pytest.mark.parametrize("error", [RuntimeError("disk full"), KeyboardInterrupt()])
def test_an_interrupted_write_leaves_the_old_file(tmp_path, error):
    path = tmp_path / "report.json"
    path.write_text("old")
    with pytest.raises(type(error)), atomic_open(path) as fh:
        fh.write(b"half of the new")
        raise error
    assert path.read_text() == "old"
    assert _folder_names(tmp_path) == ["report.json"]


def test_an_interrupted_first_write_leaves_nothing(tmp_path):
    path = tmp_path / "new.bin"
    with pytest.raises(RuntimeError), atomic_open(path) as fh:
        fh.write(b"partial")
        raise RuntimeError("stop")
    assert _folder_names(tmp_path) == []


def test_the_replaced_file_keeps_its_mode(tmp_path):
    path = tmp_path / "shared.yaml"
    path.write_text("a: 1\n")
    path.chmod(0o640)
    atomic_write_text(path, "a: 2\n")
    assert path.stat().st_mode & 0o777 == 0o640


def test_torch_checkpoint_round_trip_and_failure(tmp_path):
    torch = pytest.importorskip("torch")
    path = tmp_path / "best.pt"
    atomic_torch_save({"epoch": 3, "w": torch.arange(4)}, path)
    loaded = torch.load(path, weights_only=True)
    assert loaded["epoch"] == 3 and loaded["w"].tolist() == [0, 1, 2, 3]

    class Unpicklable:
        def __reduce__(self):
            raise RuntimeError("cannot pickle")

    with pytest.raises(RuntimeError):
        atomic_torch_save({"bad": Unpicklable()}, path)
    assert torch.load(path, weights_only=True)["epoch"] == 3
    assert _folder_names(tmp_path) == ["best.pt"]


@pytest.mark.parametrize("suffix, magic", [(".png", b"\x89PNG"), (".pdf", b"%PDF")])
def test_save_figure_format_from_suffix(tmp_path, suffix, magic):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    path = tmp_path / f"plot{suffix}"
    save_figure(fig, path)
    assert path.read_bytes().startswith(magic)
    assert not plt.fignum_exists(fig.number)
    assert _folder_names(tmp_path) == [path.name]
