r"""A lab's control loop around VOKE: key points in metres, in the robot's base frame.

    python examples/control_loop.py --run runs/wax --source sim --frames 30
    python examples/control_loop.py --run runs/wax --image cam0=a.png --image cam1=b.png
    python examples/control_loop.py --run runs/wax --source sim --frames 30 \
        --check-rig sim --check-reference reference.yaml --image cam0=a.png --image cam1=b.png

Without --image it reads a source (``sim``, ``dataset:DIR``, ``uvc:0,1``, ...) and prints each
reading's tip position and latency; with --image it estimates once from those two images. With
--check-reference it first checks the cameras against a ``voke-align save`` reference on the
--image files, as ``voke-align check`` would.
"""

from __future__ import annotations

import argparse
import statistics

import cv2
import numpy as np

from voke import ShapeSensor
from voke_align import check_alignment


def read_rgb(path: str) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB (what VOKE takes)."""
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise SystemExit(f"{path}: cannot read the image")
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def parse_images(specs: list[str]) -> dict[str, str]:
    """``["cam0=a.png", "cam1=b.png"]`` -> ``{"cam0": "a.png", "cam1": "b.png"}``."""
    return dict(spec.split("=", 1) for spec in specs)


def check_cameras(rig: str, reference: str, images: dict[str, str]) -> bool:
    """Print each camera's offset from the reference; whether all are aligned."""
    result = check_alignment(rig, "base", reference, {c: read_rgb(p) for c, p in images.items()})
    for name, check in result.cameras.items():
        state = "aligned" if check.aligned else "NOT aligned: " + " ".join(check.guidance)
        print(f"{name}: {check.delta.translation_m * 1000:.2f} mm off, {state}")
    return result.aligned


def main() -> None:
    """Check the cameras first with --check-reference, then print the estimates."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", required=True, help="trained run folder (voke train --out)")
    parser.add_argument("--source", default="sim", help="source spec (default: sim)")
    parser.add_argument("--frames", type=int, default=30, help="readings to take (default: 30)")
    parser.add_argument("--image", action="append", default=[], help="CAMERA=FILE (repeat)")
    parser.add_argument("--check-rig", default="sim", help="rig of --check-reference")
    parser.add_argument("--check-reference", help="check the cameras on --image first")
    args = parser.parse_args()

    images = parse_images(args.image)
    if args.check_reference and not check_cameras(args.check_rig, args.check_reference, images):
        print("warning: the cameras moved; the estimates below are not to be trusted")
    with ShapeSensor.load(args.run) as sensor:
        sensor.warm_up()  # the first estimate then costs what later ones do
        if images:
            reading = sensor.estimate({camera: read_rgb(path) for camera, path in images.items()})
            tip_mm = ", ".join(f"{v * 1000:.1f}" for v in reading.tip)
            print(f"tip ({tip_mm}) mm, estimated in {reading.latency_s * 1000:.1f} ms")
            return
        latencies_ms: list[float] = []
        for reading in sensor.readings(args.source, frames=args.frames):
            # a controller acts here on reading.keypoints / reading.tip (metres, base frame),
            # stamped with reading.t_capture_s (host clock); a doubtful reading is skipped
            latencies_ms.append(reading.latency_s * 1000)
            tip_mm = ", ".join(f"{v * 1000:.1f}" for v in reading.tip)
            flag = " (doubtful)" if reading.doubtful else ""
            print(f"{reading.seq}: tip ({tip_mm}) mm, latency {latencies_ms[-1]:.1f} ms{flag}")
    print(f"{len(latencies_ms)} readings, median latency {statistics.median(latencies_ms):.1f} ms")


if __name__ == "__main__":
    main()
