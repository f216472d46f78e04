"""The realignment flow without a user interface.

Measure a rig, save a reference, check a rig against it, watch it.

``voke-align save | check`` (:mod:`voke_align.cli`), the web app (:mod:`voke_align.app`, through
:class:`voke_align.monitor.AlignmentMonitor`, which runs :class:`CameraWatch`, the per-camera step
of :func:`watch_rig`, on every frame) and :func:`voke_align.check_alignment` are faces on these
functions::

    intrinsics = rig_intrinsics(rig)                               # voke.geometry
    frames = read_image_files({"cam0": ["a.png"], "cam1": ["b.png"]}, board, intrinsics)
    # or: with open_rig_source(rig, board, robot=robot) as source:
    #         frames = read_live_frames(source, 10, board, intrinsics)
    measurements = measure_rig(frames, board, intrinsics)          # {camera: pose measurement}
    saved = save_rig_reference("ref.yaml", rig, board, measurements, frames)

    reference = load_rig_reference("ref.yaml", rig, board, every_camera=True)
    checks = check_rig(reference, frames, board, intrinsics, tolerances=Tolerances())
    for update in watch_rig(source, reference, board, intrinsics, n_frames=10): ...

A measurement rests on :class:`RigFrames`: each camera's images and the board tags detected in
them. Errors are bad input (``ValueError`` and ``OSError`` subclasses, which the commands
report as one line with exit status 2): :class:`~voke_align.pose.PoseError` (a camera without a usable pose; the
message names the camera and its images), :class:`RealignError` (a source without frames, a
reference that does not cover the rig), :class:`~voke.config.ConfigError` (an unreadable or
edited reference), ``FileNotFoundError`` (an image file). A live source that fails raises
:class:`voke.sources.SourceError`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from voke.config import BoardConfig, RigConfig, RobotConfig
from voke.geometry import Intrinsics
from voke.reference import (
    FORMAT,
    Reference,
    ReferenceBoard,
    ReferenceCamera,
    check_reference_matches,
    check_reference_target,
    load_reference,
    make_camera_reference,
    now_iso,
    save_reference,
    write_snapshot,
)
from voke_align.compare import AlignmentState, CameraCheck, Tolerances, check_camera
from voke_align.pose import (
    CameraPoseMeasurement,
    PoseError,
    PoseOptions,
    detect_board_tags,
    measure_camera_pose,
)
from voke_align.tags import DetectorSettings, TagDetection, read_image_rgb


class RealignError(ValueError):
    """Bad input to a realignment.

    A source without frames, a rig it cannot open, a reference that does not cover the rig.
    """


# --------------------------------------------------------------------------------------------
# Frames: still images or a live source, and the board tags in them
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RigFrames:
    """Frames of a rig's cameras and the board tags detected in them.

    What a measurement of the cameras' poses rests on.

    Attributes:
        images: ``{camera: [(H, W, 3) uint8 RGB image of each frame]}``.
        detections: ``{camera: [the board's tags detected (and refined) in each frame]}``.
        labels: ``{camera: what it was measured from}`` for messages (``cam0 (a.png, c.png)``,
            ``cam0 (10 live frame(s))``), or None: a camera's error is then raised as it is.
    """

    images: dict[str, list[np.ndarray]]
    detections: dict[str, list[list[TagDetection]]]
    labels: dict[str, str] | None = None

    @property
    def camera_names(self) -> tuple[str, ...]:
        """The cameras, in the order they were detected."""
        return tuple(self.detections)

    def labelled(self, camera: str, err: PoseError) -> PoseError:
        """``err`` with the camera's label in front (``cam0 (a.png): no tag ...``).

        Or ``err`` itself without labels.
        """
        if self.labels is None:
            return err
        return PoseError(f"{self.labels[camera]}: {err}")


def detect_frames(
    images: Mapping[str, Sequence[np.ndarray]],
    board: BoardConfig,
    intrinsics: Mapping[str, Intrinsics],
    *,
    frame_names: Mapping[str, Sequence[str]] | None = None,
    labels: Mapping[str, str] | None = None,
    detector: DetectorSettings | None = None,
) -> RigFrames:
    """Detect the board's tags in the images of every camera of ``intrinsics``.

    Args:
        images: ``{camera: [RGB image of each frame]}``; cameras without intrinsics are left
            out.
        board: the tag board.
        intrinsics: ``{camera: Intrinsics}``, the cameras to detect in, in this order.
        frame_names: ``{camera: [what each frame is called in messages]}`` (default:
            ``frame 0``, ``frame 1`` ...): an image's error names it as ``cam0 (a.png)``.
        labels: see :attr:`RigFrames.labels`.
        detector: AprilTag detector settings.

    Raises:
        ValueError: an image that does not have its camera's size, or too small to hold a tag.
        KeyError: a camera of ``intrinsics`` has no images.
    """
    detections = {}
    for cam, intr in intrinsics.items():
        names = (
            frame_names[cam]
            if frame_names is not None
            else [f"frame {i}" for i in range(len(images[cam]))]
        )
        detections[cam] = [
            detect_board_tags(image, board, intr, f"{cam} ({name})", settings=detector)
            for image, name in zip(images[cam], names)
        ]
    return RigFrames(
        images={cam: list(images[cam]) for cam in intrinsics},
        detections=detections,
        labels=None if labels is None else dict(labels),
    )


def read_image_files(
    paths: Mapping[str, Sequence[str | os.PathLike]],
    board: BoardConfig,
    intrinsics: Mapping[str, Intrinsics],
    *,
    detector: DetectorSettings | None = None,
) -> RigFrames:
    """Frames from still image files, ``{camera: [path of each frame]}``.

    Every file is read, then the tags are detected. A camera's errors name its files.

    Raises:
        FileNotFoundError: a file is missing or is not an image.
        ValueError: an image does not have its camera's size.
    """
    files = {cam: [str(p) for p in paths[cam]] for cam in intrinsics}
    images = {cam: [read_image_rgb(p) for p in names] for cam, names in files.items()}
    labels = {cam: f"{cam} ({', '.join(names)})" for cam, names in files.items()}
    return detect_frames(
        images, board, intrinsics, frame_names=files, labels=labels, detector=detector
    )


def open_rig_source(
    rig: RigConfig,
    board: BoardConfig,
    *,
    robot: RobotConfig | str | os.PathLike | None = None,
):
    """The rig's own cameras as a live source.

    :func:`voke.sources.open_source` on the rig's :func:`voke.sources.source_spec`; a simulated rig
    renders as fast as it is read.

    Args:
        rig: the rig; every camera must use the same kind of source.
        board: the tag board (for a simulated rig).
        robot: the robot of a simulated rig, a config or a file or built-in name (loaded only
            for a simulated rig).

    Raises:
        RealignError: the cameras mix kinds of source, or a simulated rig without a robot.
        SourceError: a camera cannot be opened.
    """
    from voke.config import load_robot
    from voke.sources import open_source, source_spec

    try:
        spec = source_spec(rig)
    except ValueError as err:
        raise RealignError(f"{err}; measure from still images with --image CAM=PATH") from None
    if spec == "sim":
        if robot is None:
            raise RealignError(
                f"rig {rig.name!r} is simulated: give --robot (a robot config or built-in name) "
                "for the simulated scene, or measure from still images with --image CAM=PATH"
            )
        if not isinstance(robot, RobotConfig):
            robot = load_robot(robot)
    else:
        robot = None
    return open_source(spec, rig=rig, robot=robot, board=board, realtime=False)


def read_live_frames(
    source,
    n_frames: int,
    board: BoardConfig,
    intrinsics: Mapping[str, Intrinsics],
    *,
    progress: bool = False,
    detector: DetectorSettings | None = None,
) -> RigFrames:
    """The next ``n_frames`` frames of an open source (fewer when it ends), with their tags.

    Args:
        source: an open :class:`voke.sources.FrameSource` that delivers every camera of
            ``intrinsics``.
        n_frames: frames to read.
        board: the tag board.
        intrinsics: ``{camera: Intrinsics}``.
        progress: show a progress bar while reading.
        detector: AprilTag detector settings.

    Raises:
        RealignError: the source delivered no frame.
        SourceError: the source failed.
    """
    from voke.progress import progress_bar

    frames = []
    for _ in progress_bar(
        range(n_frames), desc="reading frames", unit="frame", disable=not progress
    ):
        frame = source.read()
        if frame is None:
            break
        frames.append(dict(frame.images))
    if not frames:
        raise RealignError("the live source delivered no frames")
    names = [f"live frame {i}" for i in range(len(frames))]
    return detect_frames(
        {cam: [frame[cam] for frame in frames] for cam in intrinsics},
        board,
        intrinsics,
        frame_names=dict.fromkeys(intrinsics, names),
        labels={cam: f"{cam} ({len(frames)} live frame(s))" for cam in intrinsics},
        detector=detector,
    )


# --------------------------------------------------------------------------------------------
# Measure and save
# --------------------------------------------------------------------------------------------


def measure_rig(
    frames: RigFrames,
    board: BoardConfig,
    intrinsics: Mapping[str, Intrinsics],
    *,
    options: PoseOptions | None = None,
) -> dict[str, CameraPoseMeasurement]:
    """Every camera's pose from its frames (the median over them, :func:`measure_camera_pose`).

    Raises:
        PoseError: a camera without a usable pose (named by its label, :class:`RigFrames`).
    """
    measurements = {}
    for cam in frames.camera_names:
        try:
            measurements[cam] = measure_camera_pose(
                frames.detections[cam], board, intrinsics[cam], options=options
            )
        except PoseError as err:
            raise frames.labelled(cam, err) from None
    return measurements


@dataclass(frozen=True)
class SavedReference:
    """A reference just written.

    Attributes:
        reference: what the file holds.
        path: the file.
        backup: where the previous file was copied to, or None when there was none.
    """

    reference: Reference
    path: Path
    backup: Path | None


def save_rig_reference(
    path: str | os.PathLike,
    rig: RigConfig,
    board: BoardConfig,
    measurements: Mapping[str, CameraPoseMeasurement],
    frames: RigFrames,
    *,
    time: str | None = None,
) -> SavedReference:
    """Save measured poses as the rig's reference, with each camera's last frame as its snapshot.

    Snapshots go in ``<reference>.snapshots/``. An existing file is first copied to a timestamped
    backup.

    Args:
        path: the reference file; its folder is made when missing.
        rig: the rig measured.
        board: the board measured with.
        measurements: ``{camera: measurement}`` (:func:`measure_rig`), in the order saved.
        frames: the frames measured from (their last image per camera is the snapshot).
        time: when they were measured (default: now), ISO 8601.
    """
    path = Path(path)
    check_reference_target(path)  # before any snapshot is written
    when = time or now_iso()
    path.parent.mkdir(parents=True, exist_ok=True)
    cameras = []
    for cam, m in measurements.items():
        image = frames.images[cam][-1]
        cameras.append(
            make_camera_reference(
                cam,
                m.T_base_cam,
                rms_px=m.rms_px,
                tag_corners_px=m.tag_corners_px,
                image_size=(image.shape[1], image.shape[0]),
                n_frames=m.n_frames,
                time=when,
                snapshot=write_snapshot(path, cam, image, when),
            )
        )
    reference = Reference(FORMAT, rig.name, ReferenceBoard.of(board), tuple(cameras))
    backup = save_reference(path, reference)
    return SavedReference(reference, path, backup)


# --------------------------------------------------------------------------------------------
# Check
# --------------------------------------------------------------------------------------------


def load_rig_reference(
    path: str | os.PathLike,
    rig: RigConfig,
    board: BoardConfig,
    *,
    every_camera: bool = False,
) -> Reference:
    """Read a reference and make sure it fits the rig and board.

    See :func:`voke.reference.check_reference_matches`.

    Args:
        path: the reference file.
        rig: the rig to check.
        board: the board to measure with.
        every_camera: also require a saved pose for every camera of the rig (``check`` compares
            them all; the web app only measures a camera without one).

    Raises:
        ConfigError: unreadable, edited, or saved with another board, rig or image size.
        RealignError: ``every_camera`` and a camera of the rig has no saved pose.
    """
    reference = load_reference(path)
    check_reference_matches(reference, path, rig, board)
    missing = [c for c in rig.camera_names if c not in reference.camera_names]
    if every_camera and missing:
        raise RealignError(
            f"{path}: no saved pose for camera(s) {', '.join(missing)} of rig {rig.name!r} "
            f"(saved: {', '.join(reference.camera_names)}); save the reference again"
        )
    return reference


def check_saved_camera(
    saved: ReferenceCamera,
    frames: Sequence[Sequence[TagDetection]],
    board: BoardConfig,
    intr: Intrinsics,
    *,
    tolerances: Tolerances | None = None,
    options: PoseOptions | None = None,
) -> CameraCheck:
    """One camera's current pose against its saved pose.

    Measured from its frames' detections (:func:`voke_align.compare.check_camera`).

    Raises:
        PoseError: no usable measurement, or no tag both in the reference and now.
    """
    return check_camera(
        saved.name,
        saved.pose,
        saved.corners,
        frames,
        board=board,
        intr=intr,
        tolerances=tolerances,
        options=options,
    )


def check_rig(
    reference: Reference,
    frames: RigFrames,
    board: BoardConfig,
    intrinsics: Mapping[str, Intrinsics],
    *,
    tolerances: Tolerances | None = None,
    options: PoseOptions | None = None,
) -> dict[str, CameraCheck]:
    """Every camera of the reference against its saved pose.

    Raises:
        PoseError: a camera without a usable measurement (named by its label).
    """
    checks = check_cameras(
        reference, frames, board, intrinsics, tolerances=tolerances, options=options
    )
    for cam, check in checks.items():
        if isinstance(check, PoseError):
            raise frames.labelled(cam, check) from None
    return checks


def check_cameras(
    reference: Reference,
    frames: RigFrames,
    board: BoardConfig,
    intrinsics: Mapping[str, Intrinsics],
    *,
    tolerances: Tolerances | None = None,
    options: PoseOptions | None = None,
) -> dict[str, CameraCheck | PoseError]:
    """Every camera of the reference against its saved pose, in the reference's order.

    Returns:
        ``{camera: its check, or the PoseError of a camera without a usable measurement}``.
    """
    checks: dict[str, CameraCheck | PoseError] = {}
    for cam in reference.camera_names:
        try:
            checks[cam] = check_saved_camera(
                reference.camera(cam),
                frames.detections[cam],
                board,
                intrinsics[cam],
                tolerances=tolerances,
                options=options,
            )
        except PoseError as err:
            checks[cam] = err
    return checks


class CameraWatch:
    """One camera's step of :func:`watch_rig`: its check against the saved pose, with hysteresis.

    :func:`watch_rig` keeps one per camera and so does the web app's
    :class:`voke_align.monitor.AlignmentMonitor`, so both decide "aligned" the same way.

    Args:
        saved: the camera's saved pose.
        board: the tag board.
        intr: the camera's intrinsics.
        tolerances: when the camera counts as aligned, and the hysteresis.
        options: pose thresholds.
    """

    def __init__(
        self,
        saved: ReferenceCamera,
        board: BoardConfig,
        intr: Intrinsics,
        *,
        tolerances: Tolerances | None = None,
        options: PoseOptions | None = None,
    ) -> None:
        self.saved, self.board, self.intr = saved, board, intr
        self.tolerances = tolerances or Tolerances()
        self.options = options
        self._state = AlignmentState(self.tolerances)

    @property
    def aligned(self) -> bool:
        """The aligned state after the last update (False before the first)."""
        return self._state.aligned

    def update(self, frames: Sequence[Sequence[TagDetection]]) -> CameraCheck | PoseError:
        """Check the camera on its frames' detections and update its aligned state.

        Returns:
            The check (:func:`check_saved_camera`), or the PoseError of frames without a usable
            measurement (a hand in front of the board): the camera is then not aligned.
        """
        try:
            check = check_saved_camera(
                self.saved,
                frames,
                self.board,
                self.intr,
                tolerances=self.tolerances,
                options=self.options,
            )
        except PoseError as err:
            self._state.aligned = False
            return err
        self._state.update(check.delta)
        return check


@dataclass(frozen=True)
class WatchUpdate:
    """One measurement of :func:`watch_rig`.

    Attributes:
        checks: ``{camera: its check, or the PoseError of a camera without a measurement}`` (a
            hand in front of the board).
        aligned: ``{camera: aligned state}``, with hysteresis over the updates
            (:class:`~voke_align.compare.AlignmentState`); a camera without a measurement is
            not aligned.
    """

    checks: dict[str, CameraCheck | PoseError]
    aligned: dict[str, bool]

    @property
    def all_aligned(self) -> bool:
        """Whether every camera is aligned."""
        return all(self.aligned.values())


def watch_rig(
    source,
    reference: Reference,
    board: BoardConfig,
    intrinsics: Mapping[str, Intrinsics],
    *,
    n_frames: int,
    tolerances: Tolerances | None = None,
    options: PoseOptions | None = None,
    updates: int = 0,
) -> Iterator[WatchUpdate]:
    """Measure again and again from an open source and compare with the reference.

    Args:
        source: an open live source of the rig's cameras.
        reference: the saved poses.
        board: the tag board.
        intrinsics: ``{camera: Intrinsics}``.
        n_frames: frames per update (the median pose is compared).
        tolerances: when a camera counts as aligned, and the hysteresis.
        options: pose thresholds.
        updates: stop after this many updates (0: never).

    Yields:
        One :class:`WatchUpdate` per ``n_frames`` frames.

    Raises:
        RealignError: the source delivered no frame.
        SourceError: the source failed.
    """
    watches = {
        cam: CameraWatch(
            reference.camera(cam), board, intrinsics[cam], tolerances=tolerances, options=options
        )
        for cam in reference.camera_names
    }
    done = 0
    while updates == 0 or done < updates:
        frames = read_live_frames(source, n_frames, board, intrinsics)
        checks = {cam: watch.update(frames.detections[cam]) for cam, watch in watches.items()}
        done += 1
        yield WatchUpdate(checks, {cam: watch.aligned for cam, watch in watches.items()})


__all__ = [
    "CameraWatch",
    "RealignError",
    "RigFrames",
    "SavedReference",
    "WatchUpdate",
    "check_cameras",
    "check_rig",
    "check_saved_camera",
    "detect_frames",
    "load_rig_reference",
    "measure_rig",
    "open_rig_source",
    "read_image_files",
    "read_live_frames",
    "save_rig_reference",
    "watch_rig",
]
