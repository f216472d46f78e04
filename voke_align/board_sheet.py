"""The printable tag board: a PDF, SVG or PNG page at exact scale (A4 or Letter).

The page shows the board as its file describes it: the base origin at the page centre, base x to
the right and base y up, each tag's cells drawn as vector squares at their exact place and size,
each tag's id beside it, the board area's outline, an L-shaped scale bar (50 mm each way) to
check the print, and a note with the board's name, family and tag size. Print at 100 % ("actual
size"), then measure both bars.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from voke.board import T_base_tag, is_planar, tag_black_cells, tag_image
from voke.config import BoardConfig
from voke.io import save_figure

#: Paper sizes (width, height) in portrait, millimetres.
PAPER_MM = {"a4": (210.0, 297.0), "letter": (215.9, 279.4)}

#: Unprinted margin most printers need, millimetres.
PRINTER_MARGIN_MM = 5.0

#: Keep-out around each tag's black square (the white quiet zone), in tag cells.
QUIET_CELLS = 1.0

FORMATS = (".pdf", ".svg", ".png")


@dataclass(frozen=True)
class Box:
    """An axis-aligned rectangle in board millimetres (base x right, base y up)."""

    x0: float
    y0: float
    x1: float
    y1: float

    def overlaps(self, other: Box) -> bool:
        return (
            self.x0 < other.x1 and other.x0 < self.x1 and self.y0 < other.y1 and other.y0 < self.y1
        )

    def inside(self, other: Box) -> bool:
        return (
            self.x0 >= other.x0
            and self.x1 <= other.x1
            and self.y0 >= other.y0
            and self.y1 <= other.y1
        )


@dataclass(frozen=True)
class SheetLayout:
    """Where everything goes on the page (millimetres).

    Attributes:
        paper: ``a4`` or ``letter``.
        page_mm: (width, height) of the page as printed (after orientation).
        landscape: the page is turned.
        board_box: the board area, board millimetres.
        tag_boxes: ``{id: Box}`` each tag with its quiet zone, board millimetres.
        scale_origin_mm: (x, y) corner of the L-shaped scale bar, board millimetres.
        scale_length_mm: length of each arm of the bar.
        scale_dirs: (sx, sy) the directions (+1/-1) of the horizontal and vertical arms.
        note_box: where the text note goes, board millimetres.
    """

    paper: str
    page_mm: tuple[float, float]
    landscape: bool
    board_box: Box
    tag_boxes: dict[int, Box]
    scale_origin_mm: tuple[float, float]
    scale_length_mm: float
    scale_dirs: tuple[int, int]
    note_box: Box


def tag_polygons_mm(board: BoardConfig, tag_id: int) -> list[np.ndarray]:
    """The tag's black cells as squares (4, 2) in board millimetres (base x right, y up)."""
    cells = tag_image(board.family, tag_id, pixels_per_cell=1, white_border_cells=0)
    n = cells.shape[0]
    cell_mm = board.tag_size_m * 1000 / n
    T = T_base_tag(board, tag_id)
    R2, t2 = T[:2, :2], T[:2, 3] * 1000
    squares = []
    for row, col in zip(*np.nonzero(cells < 128)):
        x0 = (col - n / 2) * cell_mm
        y1 = (n / 2 - row) * cell_mm  # image rows go down, tag y goes up
        corners = np.array(
            [[x0, y1 - cell_mm], [x0 + cell_mm, y1 - cell_mm], [x0 + cell_mm, y1], [x0, y1]]
        )
        squares.append(corners @ R2.T + t2)
    return squares


def _tag_box(board: BoardConfig, tag_id: int) -> Box:
    n = tag_black_cells(board.family)
    half = board.tag_size_m * 1000 * (n / 2 + QUIET_CELLS) / n
    corners = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    T = T_base_tag(board, tag_id)
    pts = corners @ T[:2, :2].T + T[:2, 3] * 1000
    return Box(*pts.min(axis=0), *pts.max(axis=0))


def _place_in_corner(
    board_box: Box, size: tuple[float, float], corner: tuple[int, int], inset: float
) -> Box:
    w, h = size
    x0 = board_box.x0 + inset if corner[0] < 0 else board_box.x1 - inset - w
    y0 = board_box.y0 + inset if corner[1] < 0 else board_box.y1 - inset - h
    return Box(x0, y0, x0 + w, y0 + h)


def plan_sheet(board: BoardConfig, paper: str = "a4", orientation: str = "auto") -> SheetLayout:
    """Lay out the sheet; ValueError when the board cannot be printed on one page.

    Args:
        board: a planar board (all tags flat in the base plane).
        paper: ``a4`` or ``letter``.
        orientation: ``auto`` (whichever fits, landscape for a wide board), ``portrait`` or
            ``landscape``.
    """
    if paper not in PAPER_MM:
        raise ValueError(f"unknown paper {paper!r}; expected one of {sorted(PAPER_MM)}")
    if orientation not in ("auto", "portrait", "landscape"):
        raise ValueError(
            f"unknown orientation {orientation!r}; expected auto, portrait or landscape"
        )
    if not is_planar(board):
        raise ValueError(
            f"board {board.name!r} is not planar (every tag at z = 0, lying flat): it cannot be "
            "printed on one sheet"
        )
    bw, bh = (v * 1000 for v in board.board_size_m)
    board_box = Box(-bw / 2, -bh / 2, bw / 2, bh / 2)
    tag_boxes = {t.id: _tag_box(board, t.id) for t in board.tags}
    for tag_id, box in tag_boxes.items():
        if not box.inside(board_box):
            raise ValueError(
                f"board {board.name!r}: tag {tag_id} with its white border reaches outside "
                f"board_size_m ({bw:.0f} x {bh:.0f} mm); enlarge board_size_m"
            )
    pw, ph = PAPER_MM[paper]
    choices = {"portrait": False, "landscape": True}
    options = [choices[orientation]] if orientation != "auto" else [bw > bh, bw <= bh]
    for landscape in options:
        page = (ph, pw) if landscape else (pw, ph)
        if bw <= page[0] - 2 * PRINTER_MARGIN_MM and bh <= page[1] - 2 * PRINTER_MARGIN_MM:
            break
    else:
        raise ValueError(
            f"board {board.name!r} needs {bw:.1f} x {bh:.1f} mm but {paper.upper()} "
            f"({pw:g} x {ph:g} mm) leaves at most {pw - 2 * PRINTER_MARGIN_MM:g} x "
            f"{ph - 2 * PRINTER_MARGIN_MM:g} mm inside the printer's margins"
            + ("" if orientation == "auto" else f" in {orientation}")
        )
    corners = [(-1, -1), (1, -1), (-1, 1), (1, 1)]
    scale = None
    for length in (50.0, 30.0, 20.0):
        for corner in corners:
            box = _place_in_corner(board_box, (length + 8, length + 8), corner, 3.0)
            if not any(box.overlaps(b) for b in tag_boxes.values()):
                scale = (box, length, corner)
                break
        if scale:
            break
    if scale is None:
        raise ValueError(
            f"board {board.name!r}: no free corner of the board area for a 20 mm scale bar; "
            "enlarge board_size_m"
        )
    scale_box, length, corner = scale
    note = None
    for size in ((60.0, 22.0), (45.0, 28.0)):
        for c in corners:
            if c == corner:
                continue
            box = _place_in_corner(board_box, size, c, 3.0)
            if not any(box.overlaps(b) for b in tag_boxes.values()) and not box.overlaps(scale_box):
                note = box
                break
        if note:
            break
    if note is None:
        raise ValueError(
            f"board {board.name!r}: no free corner of the board area for the sheet's note; "
            "enlarge board_size_m"
        )
    # The bar's corner point sits at the box's corner nearest the board corner, arms inward.
    sx, sy = -corner[0], -corner[1]
    ox = scale_box.x0 + 4 if corner[0] < 0 else scale_box.x1 - 4
    oy = scale_box.y0 + 4 if corner[1] < 0 else scale_box.y1 - 4
    return SheetLayout(
        paper=paper,
        page_mm=page,
        landscape=landscape,
        board_box=board_box,
        tag_boxes=tag_boxes,
        scale_origin_mm=(ox, oy),
        scale_length_mm=length,
        scale_dirs=(sx, sy),
        note_box=note,
    )


def draw_sheet(board: BoardConfig, layout: SheetLayout, dpi: int | None = None):
    """A matplotlib figure of the sheet at exact scale (1 data unit = 1 mm on paper).

    Args:
        board: the board.
        layout: from :func:`plan_sheet`.
        dpi: for a raster image, round the page to whole pixels at this resolution so that one
            millimetre is exactly ``dpi / 25.4`` pixels (the page then differs from the paper
            by less than a pixel).
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure

    pw, ph = layout.page_mm
    if dpi is not None:
        pw, ph = (round(v / 25.4 * dpi) / dpi * 25.4 for v in (pw, ph))
    fig = Figure(figsize=(pw / 25.4, ph / 25.4))
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(-pw / 2, pw / 2)
    ax.set_ylim(-ph / 2, ph / 2)
    ax.set_axis_off()
    bb = layout.board_box
    ax.add_patch(
        matplotlib.patches.Rectangle(
            (bb.x0, bb.y0), bb.x1 - bb.x0, bb.y1 - bb.y0, fill=False, lw=0.3, ec="0.6", ls="--"
        )
    )
    squares = [sq for tag in board.tags for sq in tag_polygons_mm(board, tag.id)]
    # Black cells as vector squares; a hairline edge in the face colour closes seams in viewers,
    # and no snapping to the pixel grid keeps a raster image at exact scale.
    ax.add_collection(
        PolyCollection(squares, facecolors="black", edgecolors="black", linewidths=0.02, snap=False)
    )
    text_pt = 7
    for tag in board.tags:
        box = layout.tag_boxes[tag.id]
        centre = np.array([(box.x0 + box.x1) / 2, (box.y0 + box.y1) / 2])
        direction = (
            -centre / np.linalg.norm(centre)
            if np.linalg.norm(centre) > 1e-9
            else np.array([0, -1.0])
        )
        reach = 0.5 * max(box.x1 - box.x0, box.y1 - box.y0) + 3.5
        x, y = centre + direction * reach
        ax.text(x, y, f"id {tag.id}", ha="center", va="center", fontsize=text_pt, color="0.25")
    # Base origin and axes.
    ax.plot([-4, 4], [0, 0], color="0.4", lw=0.4)
    ax.plot([0, 0], [-4, 4], color="0.4", lw=0.4)
    ax.annotate(
        "", xy=(12, 0), xytext=(0, 0), arrowprops={"arrowstyle": "->", "lw": 0.5, "color": "0.4"}
    )
    ax.annotate(
        "", xy=(0, 12), xytext=(0, 0), arrowprops={"arrowstyle": "->", "lw": 0.5, "color": "0.4"}
    )
    ax.text(13.5, 0, "x", va="center", fontsize=6, color="0.4")
    ax.text(0, 13.5, "y", ha="center", fontsize=6, color="0.4")
    # L-shaped scale bar with 10 mm ticks.
    ox, oy = layout.scale_origin_mm
    sx, sy = layout.scale_dirs
    L = layout.scale_length_mm
    ax.plot([ox, ox + sx * L], [oy, oy], color="black", lw=0.6)
    ax.plot([ox, ox], [oy, oy + sy * L], color="black", lw=0.6)
    for k in range(int(L // 10) + 1):
        tick = 2.0 if k % 5 == 0 else 1.2
        ax.plot([ox + sx * 10 * k] * 2, [oy, oy + sy * tick], color="black", lw=0.4)
        ax.plot([ox, ox + sx * tick], [oy + sy * 10 * k] * 2, color="black", lw=0.4)
    ax.text(
        ox + sx * L / 2,
        oy - sy * 1.5,
        f"{L:g} mm",
        ha="center",
        va="top" if sy > 0 else "bottom",
        fontsize=6,
    )
    ax.text(
        ox - sx * 1.5,
        oy + sy * L / 2,
        f"{L:g} mm",
        ha="right" if sx > 0 else "left",
        va="center",
        rotation=90,
        fontsize=6,
    )
    nb = layout.note_box
    note = (
        f"VOKE tag board '{board.name}'\n"
        f"{board.family}, black square {board.tag_size_m * 1000:g} mm\n"
        f"{len(board.tags)} tags, ids {', '.join(str(i) for i in board.tag_ids)}\n"
        f"Print at 100 % (actual size) on {layout.paper.upper()};\n"
        f"both scale bars must measure {L:g} mm."
    )
    ax.text(nb.x0, nb.y1, note, ha="left", va="top", fontsize=6, linespacing=1.3, color="0.15")
    return fig


#: The resolutions a sheet may be drawn at, dots per inch.
SHEET_DPI = (72, 1200)


def write_board_sheet(
    board: BoardConfig,
    out: str | os.PathLike,
    paper: str = "a4",
    orientation: str = "auto",
    dpi: int = 600,
    overwrite: bool = False,
) -> SheetLayout:
    """Write the printable sheet (format from the suffix: .pdf, .svg or .png).

    Args:
        board: the board.
        out: output file.
        paper: ``a4`` or ``letter``.
        orientation: ``auto``, ``portrait`` or ``landscape``.
        dpi: resolution of a PNG (its file records it, so it prints at scale).
        overwrite: replace an existing file.

    Raises:
        ValueError: unknown format or paper, a resolution outside :data:`SHEET_DPI`, or a
            board that does not fit.
        FileExistsError: ``out`` exists and ``overwrite`` is False.
    """
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"{out}: unknown sheet format {suffix!r}; expected one of {FORMATS}")
    if not SHEET_DPI[0] <= dpi <= SHEET_DPI[1]:
        raise ValueError(
            f"dpi: expected {SHEET_DPI[0]}..{SHEET_DPI[1]} dots per inch, got {dpi} (an A4 "
            f"page at 1200 already takes half a gigabyte)"
        )
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; choose another --out or pass --force")
    layout = plan_sheet(board, paper, orientation)
    fig = draw_sheet(board, layout, dpi if suffix == ".png" else None)
    metadata = {"Title": f"VOKE tag board {board.name}"}
    save_figure(fig, out, dpi=dpi, bbox_inches=None, close=False, metadata=metadata)
    return layout
