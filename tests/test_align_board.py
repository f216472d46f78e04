"""The printable board: exact scale (tags detected in the PNG where the file puts them), page
sizes of PDF and SVG, layout checks and bad input."""

from __future__ import annotations

import re
from dataclasses import replace

import cv2
import numpy as np
import pytest

from voke.config import TagConfig, dump_config
from voke_align.board_sheet import plan_sheet
from voke_align.cli import main
from voke_align.tags import DetectorSettings, detect_tags, refine_corners

MM_PER_INCH = 25.4


def test_png_sheet_is_at_exact_scale(board, tmp_path, capsys):
    dpi = 150
    out = tmp_path / "sheet.png"
    assert (
        main(["board", "--board", "configs/boards/base.yaml", "--out", str(out), "--dpi", str(dpi)])
        == 0
    )
    assert "A4 landscape" in capsys.readouterr().out
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    px_per_mm = dpi / MM_PER_INCH
    assert img.shape == (round(210 * px_per_mm), round(297 * px_per_mm))  # whole pixels
    found = refine_corners(img, detect_tags(img, settings=DetectorSettings(quad_decimate=2.0)))
    assert sorted(d.tag_id for d in found) == list(board.tag_ids)
    centre_px = np.array([(img.shape[1] - 1) / 2, (img.shape[0] - 1) / 2])
    for det in found:
        tag = next(t for t in board.tags if t.id == det.tag_id)
        expected = centre_px + np.array([tag.center_m[0], -tag.center_m[1]]) * 1000 * px_per_mm
        centre = det.corners_opencv_px.mean(axis=0)
        assert np.linalg.norm(centre - expected) < 0.1, f"tag {tag.id} is off"
        edges = np.linalg.norm(
            np.diff(det.corners_opencv_px, axis=0, append=det.corners_opencv_px[:1]), axis=1
        )
        assert edges == pytest.approx(board.tag_size_m * 1000 * px_per_mm, abs=0.2)
        # Printed upright: the detector's first corner is the tag's bottom-left.
        c = det.corners_opencv_px
        assert c[0, 0] < c[1, 0] and c[0, 1] > c[3, 1]


@pytest.mark.parametrize(
    ("paper", "points"), [("a4", (841.89, 595.28)), ("letter", (792.0, 612.0))]
)
def test_pdf_and_svg_pages_have_the_paper_size(tmp_path, paper, points):
    pdf, svg = tmp_path / "s.pdf", tmp_path / "s.svg"
    for out in (pdf, svg):
        assert (
            main(
                [
                    "board",
                    "--board",
                    "configs/boards/base.yaml",
                    "--out",
                    str(out),
                    "--paper",
                    paper,
                ]
            )
            == 0
        )
    box = re.search(rb"/MediaBox \[ *0 0 ([\d.]+) ([\d.]+) *\]", pdf.read_bytes())
    assert box, "no MediaBox in the PDF"
    assert float(box.group(1)) == pytest.approx(points[0], abs=0.05)
    assert float(box.group(2)) == pytest.approx(points[1], abs=0.05)
    head = svg.read_text()[:2000]
    w = float(re.search(r'width="([\d.]+)pt"', head).group(1))
    h = float(re.search(r'height="([\d.]+)pt"', head).group(1))
    assert (w, h) == (pytest.approx(points[0], abs=0.05), pytest.approx(points[1], abs=0.05))


def test_layout_keeps_the_scale_bar_and_note_off_the_tags(board):
    for paper in ("a4", "letter"):
        layout = plan_sheet(board, paper)
        ox, oy = layout.scale_origin_mm
        sx, sy = layout.scale_dirs
        L = layout.scale_length_mm
        assert L == 50
        bar = (
            min(ox, ox + sx * L),
            min(oy, oy + sy * L),
            max(ox, ox + sx * L),
            max(oy, oy + sy * L),
        )
        for box in layout.tag_boxes.values():
            assert not (bar[0] < box.x1 and box.x0 < bar[2] and bar[1] < box.y1 and box.y0 < bar[3])
            assert not layout.note_box.overlaps(box)
        assert layout.note_box.inside(layout.board_box)


def test_sheet_refuses_what_it_cannot_print(board, tmp_path, capsys):
    big = replace(
        board,
        board_size_m=(0.4, 0.3),
        tags=tuple(
            replace(t, center_m=(t.center_m[0] * 1.6, t.center_m[1] * 1.6, 0.0)) for t in board.tags
        ),
    )
    tilted = replace(
        board, tags=board.tags[:-1] + (TagConfig(9, (0.0, -0.06, 0.01), (0.3, 0.0, 0.0)),)
    )
    cramped = replace(board, board_size_m=(0.2, 0.15))
    cases = [
        (big, "needs 400.0 x 300.0 mm"),
        (tilted, "not planar"),
        (cramped, "reaches outside board_size_m"),
    ]
    for i, (cfg, message) in enumerate(cases):
        path = tmp_path / f"b{i}.yaml"
        dump_config(cfg, path)
        assert main(["board", "--board", str(path), "--out", str(tmp_path / "x.pdf")]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "x.pdf").exists()
    assert (
        main(["board", "--board", "configs/boards/base.yaml", "--out", str(tmp_path / "x.txt")])
        == 2
    )
    assert "unknown sheet format" in capsys.readouterr().err
    out = tmp_path / "keep.pdf"
    out.write_bytes(b"precious")
    assert main(["board", "--board", "configs/boards/base.yaml", "--out", str(out)]) == 2
    assert out.read_bytes() == b"precious"
    assert main(["board", "--board", "configs/boards/base.yaml", "--out", str(out), "--force"]) == 0
    assert out.read_bytes().startswith(b"%PDF")
