"""``voke preprocess auto-crop | preview | background | compare-methods``: the mask pipeline."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from voke.command import (
    EXIT_OK,
    CommandError,
    add_board_argument,
    add_rig_argument,
    add_robot_argument,
    non_negative_int,
    number_in,
    positive_int,
    seed_int,
)
from voke.config import (
    TrainConfig,
    config_to_dict,
    dump_config,
    load_board,
    load_config,
    load_rig,
    load_robot,
)
from voke.io import atomic_write_bytes


def _load_train_config(path: str | None):
    return TrainConfig() if path is None else load_config(path, TrainConfig)


def _dataset_rig(dataset, rig_path: str | None):
    """The rig given on the command line, else the dataset's (None when neither has one)."""
    return load_rig(rig_path) if rig_path else dataset.meta.rig


def _cmd_preprocess_auto_crop(args: argparse.Namespace) -> int:
    from voke.data.dataset import read_dataset
    from voke.training.autocrop import (
        plot_crops,
        propose_crops,
        rig_with_crops,
        silhouette_unions,
    )

    dataset = read_dataset(args.dataset)
    if args.out and Path(args.out).exists() and not args.force:
        raise CommandError(f"{args.out}: already exists; choose another --out or add --force")
    unions = silhouette_unions(dataset, args.frames)
    crops = propose_crops(unions, args.margin)
    if args.json:
        print(json.dumps({cam: config_to_dict(c) for cam, c in crops.items()}, indent=2))
    else:
        for cam, c in crops.items():
            print(f"{cam}: crop: {{x: {c.x}, y: {c.y}, size: {c.size}}}")
    if args.out:
        rig = _dataset_rig(dataset, args.rig)
        if rig is None:
            raise CommandError(f"{args.dataset}: dataset.yaml holds no rig; give --rig")
        dump_config(rig_with_crops(rig, crops), args.out)
        print(f"wrote {args.out}")
    if args.plot:
        plot_crops(dataset, unions, crops, Path(args.plot))
        print(f"wrote {args.plot}")
    return EXIT_OK


def _cmd_preprocess_preview(args: argparse.Namespace) -> int:
    import cv2

    from voke.data.dataset import read_dataset
    from voke.preprocess import preview_image, rig_backgrounds, rig_crops

    dataset = read_dataset(args.dataset)
    if not 0 <= args.frame < len(dataset):
        raise CommandError(f"--frame must be in 0..{len(dataset) - 1}, got {args.frame}")
    cfg = _load_train_config(args.config).preprocess
    rig, cameras = _dataset_rig(dataset, args.rig), dataset.meta.cameras
    images = [dataset.load_image(cam, args.frame) for cam in cameras]
    picture = preview_image(
        images, rig_crops(rig, cameras), cfg, list(cameras), rig_backgrounds(rig, cameras)
    )
    suffix = Path(args.out).suffix or ".png"
    ok, encoded = cv2.imencode(suffix, cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    if not ok:
        raise CommandError(f"could not encode {args.out} (use .png or .jpg)")
    atomic_write_bytes(args.out, encoded.tobytes())
    print(f"wrote {args.out} ({picture.shape[1]}x{picture.shape[0]})")
    return EXIT_OK


def _cmd_preprocess_background(args: argparse.Namespace) -> int:
    from voke.data.dataset import read_dataset
    from voke.training.backgrounds import make_backgrounds

    dataset = read_dataset(args.dataset)
    rig = _dataset_rig(dataset, args.rig)
    written = make_backgrounds(
        dataset, args.out, args.frames, rig, force=args.force, progress=not args.no_progress
    )
    print(f"wrote {', '.join(str(path) for path in written)}")
    if rig is None:
        print("(no rig: give each camera's background_file in the rig config yourself)")
    return EXIT_OK


def _cmd_preprocess_compare_methods(args: argparse.Namespace) -> int:
    from voke.sim.scenes import SCENES, compare_mask_methods, format_iou_table

    scenes = args.scene or list(SCENES)
    unknown = [s for s in scenes if s not in SCENES]
    if unknown:
        raise CommandError(f"unknown --scene {unknown[0]!r}; expected one of {list(SCENES)}")
    robot, rig, board = load_robot(args.robot), load_rig(args.rig), load_board(args.board)
    start = time.perf_counter()
    results = compare_mask_methods(
        robot, rig, board, scenes=scenes, n_frames=args.frames, seed=args.seed
    )
    print(format_iou_table(results))
    print(
        f"mean IoU with the exact silhouettes (worst in brackets) over {args.frames} frames x "
        f"{len(rig.cameras)} cameras per scene, seed {args.seed}; "
        f"{time.perf_counter() - start:.1f} s"
    )
    return EXIT_OK


def add_preprocess(sub: argparse._SubParsersAction) -> None:
    """Add ``voke preprocess auto-crop | preview | background | compare-methods``."""
    pre = sub.add_parser(
        "preprocess",
        help="the mask pipeline: crop boxes, previews, background images",
        description="The image pipeline that turns camera images into the network's masks.",
    )
    presub = pre.add_subparsers(dest="preprocess_command", required=True, metavar="COMMAND")
    p = presub.add_parser(
        "auto-crop",
        help="propose each camera's square crop box from a dataset",
        description=(
            "Propose each camera's square crop box: the union of the robot's silhouette over "
            "the dataset's frames (what moves, together with the bright body it belongs to), "
            "plus a margin. Prints the boxes; --out writes a copy of the rig config with them."
        ),
    )
    p.add_argument("dataset", help="dataset folder")
    p.add_argument(
        "--margin",
        type=number_in(0, 10),
        default=0.1,
        help="margin on each side, fraction of the silhouette's size (default: %(default)s)",
    )
    p.add_argument(
        "--frames",
        type=positive_int,
        default=300,
        help="frames to look at, evenly spaced (default: %(default)s)",
    )
    add_rig_argument(p, use="to add the boxes to", note="default: the dataset's rig")
    p.add_argument("--out", help="write the rig config with the crop boxes here")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--plot", help="write a picture of the silhouettes and boxes (.png)")
    p.add_argument("--json", action="store_true", help="print the boxes as JSON")
    p.set_defaults(handler=_cmd_preprocess_auto_crop)
    p = presub.add_parser(
        "preview",
        help="show raw, gray and mask of one frame for both cameras",
        description=(
            "Write one picture with a row per camera: the raw image with its crop box, the "
            "cropped grayscale (or the method's channel), the median-filtered image, the "
            "threshold, and the final mask the network sees."
        ),
    )
    p.add_argument("dataset", help="dataset folder")
    p.add_argument(
        "--frame", type=non_negative_int, default=0, help="frame index (default: %(default)s)"
    )
    p.add_argument(
        "--config", help="training config whose preprocess section to use (default: paper's)"
    )
    add_rig_argument(p, use="with crop boxes", note="default: the dataset's rig")
    p.add_argument("--out", required=True, help="picture to write (.png)")
    p.set_defaults(handler=_cmd_preprocess_preview)
    p = presub.add_parser(
        "background",
        help="each camera's image of the empty scene, for threshold_method background",
        description=(
            "Make each camera's image of the empty scene for the background mask method "
            "(threshold_method: background): the per-pixel median of --frames evenly spaced "
            "frames of the dataset, written as OUT/CAMERA.png, and OUT/rig.yaml, the rig "
            "(--rig, else the dataset's) with each camera's background_file naming its image. "
            "Record the empty scene from the cameras' places (voke record; for the simulated "
            "rig voke sim dataset --empty-scene). The median of a recording in which the robot "
            "moves also works, except where the robot is in half the frames or more (its base, "
            "a section that hardly moves): there the image shows the robot, and the masks miss "
            "it."
        ),
    )
    p.add_argument("dataset", help="dataset folder with frames of the empty scene")
    p.add_argument(
        "--frames",
        type=positive_int,
        default=25,
        help="frames per camera, evenly spaced (default: %(default)s)",
    )
    add_rig_argument(p, use="to add the images to", note="default: the dataset's rig")
    p.add_argument("--out", required=True, help="folder to write the images and rig.yaml into")
    p.add_argument("--force", action="store_true", help="replace those files in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=_cmd_preprocess_background)
    p = presub.add_parser(
        "compare-methods",
        help="mask quality of each mask method on harder simulated scenes",
        description=(
            "Render a few frames of each simulated scene type (plain, textured, cluttered, "
            "coloured moving light, exposure changes, blur, another robot colour) and print a "
            "table of each mask method's intersection over union with the simulator's exact "
            "robot silhouettes, cropped and resized like the masks. The background method "
            "compares with each camera's median of renders of the same scene without the robot."
        ),
    )
    add_robot_argument(p, default="waxcast-stripes")
    add_rig_argument(p, default="sim")
    add_board_argument(p, default="base")
    p.add_argument(
        "--frames", type=positive_int, default=4, help="frames per scene, at most 8 (default: 4)"
    )
    p.add_argument("--seed", type=seed_int, default=0, help="scene seed (default: %(default)s)")
    p.add_argument("--scene", action="append", help="scene type to include (repeat; default: all)")
    p.set_defaults(handler=_cmd_preprocess_compare_methods)
