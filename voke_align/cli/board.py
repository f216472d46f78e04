"""``voke-align detect``, ``board`` and ``calibrate``: the tags, the printed board, the intrinsics."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from voke.command import (
    EXIT_OK,
    EXIT_PROBLEMS,
    CommandError,
    add_board_argument,
    number_in,
    positive_float,
    print_warning,
)
from voke.config import load_board


def _cmd_detect(args: argparse.Namespace) -> int:
    from voke_align.tags import (
        DetectorSettings,
        detect_tags,
        detection_to_dict,
        format_detection,
        read_image_gray,
    )

    settings = DetectorSettings(
        quad_decimate=args.decimate,
        refine_edges=args.refine_edges,
        decode_sharpening=args.sharpening,
    )
    detections = detect_tags(
        read_image_gray(args.image), args.family, settings=settings, what=args.image
    )
    if args.json:
        print(
            json.dumps(
                {"image": args.image, "detections": [detection_to_dict(d) for d in detections]}
            )
        )
    else:
        for det in detections:
            print(format_detection(det))
        print(f"{len(detections)} {args.family} tag(s) in {args.image}", file=sys.stderr)
    return EXIT_OK if detections else EXIT_PROBLEMS


def add_detect(sub: argparse._SubParsersAction) -> None:
    """Add ``voke-align detect``."""
    p = sub.add_parser(
        "detect",
        help="detect AprilTags in an image",
        description=(
            "Detect AprilTags in an image and print, per tag, its id, the four corners (x y in "
            "pixels, in the detector's convention: the top-left pixel's centre is (0.5, 0.5), "
            "corner order as the AprilTag library gives it), the decision margin and the "
            "hamming distance. The default settings reproduce the AprilTag C library's own "
            "test (full resolution, no edge refinement, decode sharpening 0.25). Exit status 1 "
            "when no tag is found."
        ),
    )
    p.add_argument("image", help="image file (any format OpenCV reads)")
    p.add_argument("--family", default="tag36h11", help="tag family (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--decimate",
        type=number_in(1, 64),
        default=1.0,
        help="detect quads at 1/N resolution (2 is about 5x faster; default: %(default)s)",
    )
    p.add_argument("--refine-edges", action="store_true", help="snap edges to image gradients")
    p.add_argument(
        "--sharpening",
        type=number_in(0, 100),
        default=0.25,
        help="decode sharpening (the C library's default: %(default)s)",
    )
    p.set_defaults(handler=_cmd_detect)


def _cmd_board(args: argparse.Namespace) -> int:
    from voke_align.board_sheet import write_board_sheet

    board = load_board(args.board)
    layout = write_board_sheet(
        board, args.out, args.paper, args.orientation, dpi=args.dpi, overwrite=args.force
    )
    w, h = layout.page_mm
    print(
        f"wrote {args.out}: board {board.name!r} ({len(board.tags)} {board.family} tags, "
        f"{board.tag_size_m * 1000:g} mm) on {args.paper.upper()} "
        f"{'landscape' if layout.landscape else 'portrait'} ({w:g} x {h:g} mm). Print at 100 % "
        f"(actual size) and check that both scale bars measure {layout.scale_length_mm:g} mm."
    )
    return EXIT_OK


def add_board(sub: argparse._SubParsersAction) -> None:
    """Add ``voke-align board``."""
    p = sub.add_parser(
        "board",
        help="write the printable tag board (PDF, SVG or PNG)",
        description=(
            "Write the tag board of a board file as a printable page at exact scale on A4 or "
            "Letter: every tag where the file puts it, its id beside it, the base origin and "
            "axes, and an L-shaped scale bar to check the print. The format follows the "
            "suffix of --out (.pdf, .svg, .png). An existing file is kept unless --force."
        ),
    )
    add_board_argument(p, default="base")
    p.add_argument("--out", required=True, help="output file: .pdf, .svg or .png")
    p.add_argument("--paper", choices=("a4", "letter"), default="a4", help="paper (default: a4)")
    p.add_argument(
        "--orientation",
        choices=("auto", "portrait", "landscape"),
        default="auto",
        help="page orientation (default: whichever fits)",
    )
    p.add_argument(
        "--dpi",
        type=number_in(72, 1200, integer=True),
        default=600,
        help="PNG resolution (default: 600)",
    )
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(handler=_cmd_board)


def _parse_size(text: str) -> tuple[int, int]:
    from voke_align.calibrate import parse_grid

    try:
        return parse_grid(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _parse_image_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> (640, 480), each side within the rig configs' image-size range."""
    from voke.config.ranges import IMAGE_EDGE_PX

    parts = text.lower().split("x")
    low, high = IMAGE_EDGE_PX["range"].low, IMAGE_EDGE_PX["range"].high
    if len(parts) != 2 or not all(p.isdigit() and low <= int(p) <= high for p in parts):
        raise argparse.ArgumentTypeError(
            f"expected WIDTHxHEIGHT in pixels such as 640x480 (each {low:g}..{high:g}), "
            f"got {text!r}"
        )
    return int(parts[0]), int(parts[1])


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from voke_align import calibrate as cal

    if Path(args.out).exists() and not args.force:
        raise CommandError(f"{args.out} exists; choose another --out or pass --force")
    if args.realsense is not None:
        if args.images or args.chessboard or args.charuco:
            raise CommandError(
                "--realsense reads the device's intrinsics: give no images or boards"
            )
        intr, source = cal.realsense_intrinsics(args.realsense or None, args.size)
        cal.write_calibration(args.out, cal.opencv_yaml(intr, source=source), args.force)
        print(f"wrote {args.out}: factory intrinsics of {source} at {intr.width}x{intr.height}")
        return EXIT_OK
    if (args.chessboard is None) == (args.charuco is None):
        raise CommandError("give exactly one of --chessboard COLSxROWS and --charuco COLSxROWS")
    if not args.images:
        raise CommandError("give the calibration images")
    if args.square is None:
        raise CommandError("--square (the square edge in metres) is required")
    if args.chessboard is not None:
        target = cal.ChessboardTarget(*args.chessboard, args.square)
    else:
        if args.marker is None:
            raise CommandError("--charuco needs --marker (the marker edge in metres)")
        target = cal.CharucoTarget(*args.charuco, args.square, args.marker, args.dictionary)
    views, skipped, size = cal.collect_views(args.images, target, progress=True)
    flags = 0
    if args.zero_tangent_dist:
        flags |= cal.cv2.CALIB_ZERO_TANGENT_DIST
    if args.fix_principal_point:
        flags |= cal.cv2.CALIB_FIX_PRINCIPAL_POINT
    result = cal.calibrate(
        views, size, flags=flags, aspect_ratio=args.fix_aspect_ratio, skipped=skipped
    )
    cal.write_calibration(args.out, cal.opencv_yaml(result.intrinsics, result, target), args.force)
    i = result.intrinsics
    print(
        f"calibrated {len(views)} view(s) of {size[0]}x{size[1]}: fx {i.fx:.2f}, fy {i.fy:.2f}, "
        f"cx {i.cx:.2f}, cy {i.cy:.2f} px, distortion {', '.join(f'{d:.4f}' for d in i.dist)}; "
        f"RMS reprojection error {result.rms_px:.3f} px"
    )
    for file, err in zip((v.file for v in result.views), result.per_view_rms_px):
        print(f"  {file}: {err:.3f} px")
    for warning in result.warnings():
        print_warning("voke-align", warning)
    print(f"wrote {args.out}")
    return EXIT_OK


def add_calibrate(sub: argparse._SubParsersAction) -> None:
    """Add ``voke-align calibrate``."""
    p = sub.add_parser(
        "calibrate",
        help="intrinsic calibration (chessboard, ChArUco, RealSense)",
        description=(
            "Calibrate a camera's intrinsics (pinhole, 5 distortion terms) from images of a "
            "chessboard or a ChArUco board, or read a RealSense's factory intrinsics, and write "
            "them in OpenCV's calibration YAML (the keys of OpenCV's calibration sample), with "
            "the RMS reprojection error per view and a warning for outlier views. A rig camera "
            "uses the file through 'calibration_file'."
        ),
    )
    p.add_argument("images", nargs="*", help="calibration images (10-20 from different angles)")
    p.add_argument(
        "--chessboard", type=_parse_size, metavar="COLSxROWS", help="inner corners, e.g. 9x6"
    )
    p.add_argument("--charuco", type=_parse_size, metavar="COLSxROWS", help="squares, e.g. 5x7")
    p.add_argument("--square", type=positive_float, help="square edge, metres (e.g. 0.025)")
    p.add_argument("--marker", type=positive_float, help="ChArUco marker edge, metres")
    p.add_argument(
        "--dictionary",
        default="DICT_5X5_100",
        help="ChArUco ArUco dictionary (default: %(default)s)",
    )
    p.add_argument(
        "--fix-aspect-ratio",
        type=positive_float,
        nargs="?",
        const=1.0,
        metavar="FX/FY",
        help="keep fx/fy fixed (default ratio 1, as OpenCV's sample does with -a 1)",
    )
    p.add_argument("--zero-tangent-dist", action="store_true", help="fix p1 = p2 = 0")
    p.add_argument("--fix-principal-point", action="store_true", help="keep cx, cy at the centre")
    p.add_argument(
        "--realsense",
        nargs="?",
        const="",
        metavar="SERIAL",
        help="read the factory intrinsics of a RealSense (the only one connected, or SERIAL)",
    )
    p.add_argument(
        "--size",
        type=_parse_image_size,
        default=(640, 480),
        metavar="WxH",
        help="RealSense colour stream size (default: 640x480)",
    )
    p.add_argument("--out", required=True, help="output calibration file (.yaml)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(handler=_cmd_calibrate)
