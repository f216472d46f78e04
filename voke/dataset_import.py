"""``voke dataset import``: camera recordings plus motion capture into dataset format v1.

The cameras come as image folders or videos (one per camera, paired by index) or as a session
folder written by ``voke record`` (with capture times). The mocap recording (C3D, QTM TSV, CSV)
becomes virtual ring frames and a per-frame PCC fit (:mod:`voke.data.rings`), resampled at each
camera frame's time on the mocap clock after synchronisation (:mod:`voke.data.sync`). Camera
frames outside the mocap recording are left out (and counted); frames where rings are occluded
keep their images with empty ground truth.

Next to the dataset, ``import/`` holds ``report.json`` (synchronisation, counts, fit residuals),
``curvature.png`` (fitted curvature over time), ``sync.png`` (the cross-correlation, motion sync
only) and the marker config used.

Without cameras (``--mocap-only``) each mocap file is fitted on its own and the output folder
holds per-file fits (``<name>-fit.csv``), ``report.json`` and one curvature plot for all files.

The module sits above :mod:`voke.data` (the dataset format, mocap, rings, sync) and
:mod:`voke.sources` (whose video and image-folder readers read the cameras' recordings).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from voke.config import RigConfig, RobotConfig, config_to_dict, load_rig, load_robot
from voke.data.mocap import CsvColumnMap, MocapError, MocapRecording, load_column_map
from voke.data.rings import MarkerConfig, RingModel, SectionFit, fit_sections, load_markers
from voke.data.sync import (
    SyncResult,
    estimate_offset_motion,
    image_motion,
    offset_from_event,
    offset_from_timestamps,
)
from voke.io import atomic_write_text, save_figure

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")


# --------------------------------------------------------------------------------------------
# Camera inputs
# --------------------------------------------------------------------------------------------


@dataclass
class CameraInput:
    """One camera's recording: an image folder, a video, or a session's listed images.

    Attributes:
        name: camera name.
        path: the folder, the video file, or the session folder.
        fps: frame rate for folders (required) and videos (overrides the container's times).
        session_images: for sessions, the image paths relative to ``path``.
        session_times_s: for sessions, the capture times (recorder clock).
    """

    name: str
    path: Path
    fps: float | None = None
    session_images: list[str] | None = None
    session_times_s: np.ndarray | None = None

    @property
    def description(self) -> str:
        return f"{self.name}={self.path}"

    def frames(self) -> Iterator[tuple[float, np.ndarray]]:
        """(time_s, (H, W, 3) uint8 RGB) per frame, in order."""
        from voke.sources import ImageFolderReader, VideoFileReader

        if self.session_images is not None:
            for t, rel in zip(self.session_times_s, self.session_images):
                img = cv2.imread(str(self.path / rel), cv2.IMREAD_COLOR)
                if img is None:
                    raise FileNotFoundError(f"{self.path / rel}: cannot read image ({self.name})")
                yield float(t), cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
            return
        if self.path.is_dir():
            if not self.fps:
                raise ValueError(f"camera {self.name!r}: an image folder needs --fps")
            reader = ImageFolderReader(self.name, self.path, rate_hz=self.fps)
        elif self.path.suffix.lower() in VIDEO_SUFFIXES:
            reader = VideoFileReader(self.name, self.path)
        elif not self.path.exists():
            raise FileNotFoundError(f"camera {self.name!r}: {self.path} not found")
        else:
            raise ValueError(
                f"camera {self.name!r}: {self.path} is neither an image folder nor a video "
                f"({', '.join(VIDEO_SUFFIXES)})"
            )
        reader.open()
        try:
            index = 0
            while (frame := reader.read()) is not None:
                t = index / self.fps if self.fps else float(frame.stamp_s)
                yield t, frame.image
                index += 1
        finally:
            reader.close()


def parse_image_specs(specs: Sequence[str], fps: float | None) -> list[CameraInput]:
    """``["cam0=DIR_OR_VIDEO", ...]`` to camera inputs, in the given order."""
    out = []
    for spec in specs:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"--images: expected CAMERA=DIR_OR_VIDEO, got {spec!r}")
        if name in [c.name for c in out]:
            raise ValueError(f"--images: camera {name!r} given twice")
        out.append(CameraInput(name, Path(path), fps))
    return out


def session_inputs(session) -> list[CameraInput]:
    """Camera inputs of a ``voke record`` session (:class:`voke.record.Session`)."""
    return [
        CameraInput(cam, session.root, None, session.images[cam], session.time_s)
        for cam in session.meta.cameras
    ]


@dataclass(frozen=True)
class ImportInputs:
    """What ``voke dataset import`` reads, once a session's defaults fill in the options left out.

    Attributes:
        robot: the robot (``--robot``, else the session's).
        markers_path: the marker ring file (``--markers``, else the session's).
        markers: its rings.
        columns: the mocap column map (``--columns``; for the session's own recording its map
            file), or None for the file's own header.
        mocap_files: the mocap recordings (``--mocap``, else the session's one).
        cameras: the camera inputs (the session's, else ``--images``); empty with mocap only.
        rig: the rig to store (``--rig``, else the session's; None with mocap only).
        unfinished: the session was not closed cleanly and its own mocap recording is read:
            its unfinished last row is skipped.
    """

    robot: RobotConfig
    markers_path: str
    markers: MarkerConfig
    columns: CsvColumnMap | None
    mocap_files: list[str]
    cameras: list[CameraInput]
    rig: RigConfig | None
    unfinished: bool


def import_inputs(
    session,
    *,
    images: Sequence[str] = (),
    mocap_only: bool = False,
    mocap: Sequence[str] = (),
    robot: str | None = None,
    markers: str | None = None,
    columns: str | None = None,
    rig: str | None = None,
    fps: float | None = None,
) -> ImportInputs:
    """The inputs of an import from the command line's options and a recorded session.

    Exactly one of ``session``, ``images`` and ``mocap_only`` says where the frames come from.
    Each option left out is taken from the session where it has one.

    Args:
        session: a ``voke record`` session (:class:`voke.record.Session`), or None.
        images: ``CAMERA=DIR_OR_VIDEO`` specs (:func:`parse_image_specs`).
        mocap_only: only fit the mocap recordings, no cameras.
        mocap: mocap files (default: the session's recording).
        robot: the robot, a config file or built-in name (default: the session's).
        markers: the marker rings, a config file or built-in name (default: the session's).
        columns: the mocap column map, a config file or built-in name (default: the session's).
        rig: the rig, a config file or built-in name (default: the session's).
        fps: frame rate of image folders.

    Raises:
        ValueError: a required input is missing, or one of the files is invalid.
    """
    if sum(map(bool, (images, session, mocap_only))) != 1:
        raise ValueError("give exactly one of --images (repeated), --session and --mocap-only")
    if session is None and not mocap:
        raise ValueError("--mocap FILE is required without --session")
    meta = session.meta if session else None
    robot_config = load_robot(robot) if robot else (meta.robot if meta else None)
    if robot_config is None:
        raise ValueError("--robot is required (the session does not name a robot)")
    markers_path = markers or (str(session.root / meta.markers) if meta and meta.markers else None)
    if markers_path is None:
        raise ValueError("--markers MARKERS.yaml is required (which markers form which ring)")
    marker_config = load_markers(markers_path)
    column_map = load_column_map(columns) if columns else None
    mocap_files = list(mocap) or ([str(session.root / meta.mocap)] if meta.mocap else [])
    if not mocap_files:
        raise ValueError(f"{session.root}: the session has no mocap recording; give --mocap")
    if meta is not None and not mocap and meta.mocap_columns:
        column_map = load_column_map(session.root / meta.mocap_columns)
    cameras, rig_config = [], None
    if not mocap_only:
        if len(mocap_files) != 1:
            raise ValueError("give one --mocap file when importing cameras")
        cameras = session_inputs(session) if session else parse_image_specs(images, fps)
        rig_config = load_rig(rig) if rig else (meta.rig if meta else None)
    return ImportInputs(
        robot=robot_config,
        markers_path=markers_path,
        markers=marker_config,
        columns=column_map,
        mocap_files=mocap_files,
        cameras=cameras,
        rig=rig_config,
        unfinished=meta is not None and not meta.complete and not mocap,
    )


# --------------------------------------------------------------------------------------------
# Synchronisation specs
# --------------------------------------------------------------------------------------------


def parse_sync(spec: str) -> tuple[str, str]:
    """Parse a sync spec into (method, argument).

    The spec is ``auto``, ``timestamps``, ``motion``, ``event:NAME=FRAME`` or ``offset:SECONDS``.
    """
    method, _, arg = spec.partition(":")
    if method in ("auto", "timestamps", "motion") and not arg:
        return method, ""
    if method == "event" and "=" in arg:
        name, _, frame = arg.rpartition("=")
        if name and frame.isdigit():
            return method, arg
    if method == "offset":
        try:
            if math.isfinite(float(arg)):
                return method, arg
        except ValueError:
            pass
    raise ValueError(
        f"--sync: expected auto, timestamps, motion, event:NAME=FRAME or offset:SECONDS, got "
        f"{spec!r}"
    )


def moving_points(rec: MocapRecording, markers: MarkerConfig) -> np.ndarray:
    """(F, P, 3) the section-end markers (and body origins) that show the robot's motion."""
    pts = []
    for ring in markers.ends:
        if ring.markers:
            pts.append(rec.markers_m[:, rec.marker_indices(ring.markers)])
        else:
            pts.append(rec.bodies_T[:, rec.body_index(ring.body), None, :3, 3])
    return np.concatenate(pts, axis=1)


# --------------------------------------------------------------------------------------------
# Reports and plots
# --------------------------------------------------------------------------------------------


def fit_summary(fit: SectionFit) -> dict:
    """Fit residuals and curvature range (mm, degrees and 1/m; for people)."""
    valid = fit.valid
    if not valid.any():
        return {"frames_fitted": 0}
    err = fit.end_error_m[valid]
    return {
        "frames_fitted": int(valid.sum()),
        "residual_mean_mm": float(1e3 * err.mean()),
        "residual_max_mm": float(1e3 * err.max()),
        "tangent_error_max_deg": float(np.degrees(fit.angle_error_rad[valid].max())),
        "kappa_max_per_m": [float(v) for v in np.nanmax(fit.kappa, axis=0)],
        "kappa_p95_per_m": [float(v) for v in np.nanpercentile(fit.kappa, 95, axis=0)],
        "length_range_m": [
            [float(a), float(b)]
            for a, b in zip(np.nanmin(fit.length, axis=0), np.nanmax(fit.length, axis=0))
        ],
    }


def plot_curvature(
    path: str | os.PathLike, series: Sequence[tuple[str, np.ndarray, np.ndarray]]
) -> None:
    """Fitted curvature over time, one line per (label, time_s (F,), kappa (F, n))."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4), dpi=110)
    for label, t, kappa in series:
        for i in range(kappa.shape[1]):
            suffix = f", section {i + 1}" if kappa.shape[1] > 1 else ""
            ax.plot(t, kappa[:, i], label=f"{label}{suffix}", lw=1.2)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("fitted curvature kappa (1/m)")
    ax.set_title("PCC fit to the mocap ring frames")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi="figure", bbox_inches=None)


def plot_sync(path: str | os.PathLike, sync: SyncResult) -> None:
    """The cross-correlation of image and mocap motion over the candidate offsets."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5), dpi=110)
    ax.plot(sync.offsets_s, sync.correlation, lw=1.2)
    ax.axvline(sync.offset_s, color="C3", ls="--", label=sync.describe().split(";")[0])
    ax.set_xlabel("offset: mocap time - camera time (s)")
    ax.set_ylabel("correlation")
    ax.set_title("image motion vs. mocap motion")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi="figure", bbox_inches=None)


def empty_frame_note(rec: MocapRecording) -> str | None:
    """A note naming the lines of samples where every marker is missing, or None."""
    empty = rec.empty_frames()
    if len(empty) == 0:
        return None
    if len(empty) == len(rec):
        raise MocapError(f"{rec.source}: every frame has all markers missing; nothing to import")
    shown = "; ".join(rec.where(int(i)) for i in empty[:3])
    more = f" and {len(empty) - 3} more" if len(empty) > 3 else ""
    return f"{len(empty)} frame(s) with all markers missing (no ground truth): {shown}{more}"


# --------------------------------------------------------------------------------------------
# Mocap only
# --------------------------------------------------------------------------------------------


@dataclass
class MocapFit:
    """The fit of one mocap recording on its own."""

    recording: MocapRecording
    model: RingModel
    fit: SectionFit
    summary: dict
    notes: list[str] = field(default_factory=list)


def fit_recording(
    rec: MocapRecording,
    markers: MarkerConfig,
    robot: RobotConfig,
    markers_source: str,
    fixed_length: bool = False,
    progress: bool = False,
) -> MocapFit:
    """Ring frames and the PCC fit for every sample of ``rec``."""
    markers.check_robot(robot, markers_source)
    notes = [n for n in [empty_frame_note(rec)] if n]
    model = RingModel.build(rec, markers, markers_source)
    frames = model.frames(rec)
    fit = fit_sections(frames, robot, fixed_length=fixed_length, progress=progress)
    summary = {
        "file": rec.source,
        "frames": len(rec),
        "rate_hz": rec.rate_hz,
        "units_in_file": rec.units,
        "axes_in_file": rec.axes,
        "markers": list(rec.marker_names),
        "empty_frames": int(len(rec.empty_frames())),
        "reference_sample": model.reference_index,
        "ring_rms_max_mm": float(
            1e3 * np.nanmax(np.column_stack([frames.base_rms_m, frames.end_rms_m]))
        ),
        **fit_summary(fit),
    }
    return MocapFit(rec, model, fit, summary, notes)


def write_mocap_fits(
    out: str | os.PathLike, fits: Sequence[MocapFit], robot: RobotConfig, markers: MarkerConfig
) -> Path:
    """Write per-file fits, ``report.json`` and ``curvature.png`` into a new folder ``out``."""
    from voke.data.dataset import pcc_columns
    from voke.shapes.points import keypoint_columns

    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"{out}: already exists and is not empty; choose a new folder")
    out.mkdir(parents=True, exist_ok=True)
    for mf in fits:
        rows = [
            [
                "frame",
                "time_s",
                *keypoint_columns(robot.keypoint_names),
                *pcc_columns(robot.n_sections, True),
                *[f"s{i + 1}_end_error_m" for i in range(robot.n_sections)],
            ]
        ]
        fit, rec = mf.fit, mf.recording
        for f in range(len(rec)):
            values = [*fit.keypoints[f].ravel(), *fit.pcc[f].ravel(), *fit.end_error_m[f]]
            rows.append(
                [int(rec.frame[f]), repr(float(rec.time_s[f]))]
                + ["" if not np.isfinite(v) else repr(float(v)) for v in values]
            )
        text = "".join(",".join(str(c) for c in r) + "\n" for r in rows)
        atomic_write_text(out / f"{Path(rec.source).stem}-fit.csv", text)
    report = {"robot": robot.name, "markers": config_to_dict(markers)}
    report["files"] = [{**mf.summary, "notes": mf.notes} for mf in fits]
    atomic_write_text(out / "report.json", json.dumps(report, indent=2))
    plot_curvature(
        out / "curvature.png",
        [(Path(mf.recording.source).stem, mf.recording.time_s, mf.fit.kappa) for mf in fits],
    )
    return out


# --------------------------------------------------------------------------------------------
# Cameras plus mocap
# --------------------------------------------------------------------------------------------


@dataclass
class ImportReport:
    """What ``import_dataset`` wrote."""

    out: Path
    frames: int
    frames_outside_mocap: int
    frames_without_ground_truth: int
    sync: SyncResult
    summary: dict
    notes: list[str]

    def describe(self) -> list[str]:
        s = self.summary
        lines = [
            f"{self.out}: {self.frames} frame pairs written",
            f"synchronisation: {self.sync.describe()}",
            f"camera frames outside the mocap recording (left out): {self.frames_outside_mocap}",
            f"frames without complete ground truth (occluded rings): "
            f"{self.frames_without_ground_truth}",
        ]
        if s.get("frames_fitted"):
            lines.append(
                f"PCC fit residual: mean {s['residual_mean_mm']:.2f} mm, max "
                f"{s['residual_max_mm']:.2f} mm (section ends vs. ring frames)"
            )
        return lines + self.notes


def _camera_pass(cameras: Sequence[CameraInput], want_motion: bool, progress: bool):
    """Times, image size and (optionally) image motion of each camera, in one read."""
    from voke.progress import progress_bar

    times, sizes, motion = {}, {}, {}
    for cam in cameras:
        t, imgs_size, energy = [], set(), []
        frames = progress_bar(
            cam.frames(), desc=f"read {cam.name}", unit="frame", disable=not progress
        )

        def images(frames=frames, t=t, imgs_size=imgs_size):
            for ts, img in frames:
                t.append(ts)
                imgs_size.add((img.shape[1], img.shape[0]))
                yield img

        if want_motion:
            energy = image_motion(images())
        else:
            for _ in images():
                pass
        if not t:
            raise ValueError(f"camera {cam.description}: no frames")
        if len(imgs_size) != 1:
            raise ValueError(f"camera {cam.description}: images of several sizes {imgs_size}")
        times[cam.name], sizes[cam.name], motion[cam.name] = np.asarray(t), imgs_size.pop(), energy
    counts = {c: len(t) for c, t in times.items()}
    if len(set(counts.values())) != 1:
        raise ValueError(f"the cameras have different frame counts {counts}; they pair by index")
    if len(set(sizes.values())) != 1:
        raise ValueError(f"the cameras have different image sizes {sizes}")
    return times, sizes[cameras[0].name], motion


def synchronise(
    method: str,
    arg: str,
    camera_time_s: np.ndarray,
    camera_motion: np.ndarray | None,
    rec: MocapRecording,
    markers: MarkerConfig,
    max_offset_s: float,
) -> SyncResult:
    """Find the clock offset by ``method`` (see :func:`parse_sync`)."""
    if method == "auto":
        method = "timestamps" if rec.host_time_s is not None else "motion"
    if method == "timestamps":
        if rec.host_time_s is None:
            raise ValueError(
                f"{rec.source}: --sync timestamps needs mocap arrival times on the recorder's "
                f"clock (a voke record session); use --sync motion, event:NAME=FRAME or offset:S"
            )
        return offset_from_timestamps(rec.time_s, rec.host_time_s)
    if method == "offset":
        return SyncResult(float(arg), 0.0, "given")
    if method == "event":
        name, _, frame = arg.rpartition("=")
        frame = int(frame)
        if not 0 <= frame < len(camera_time_s):
            raise ValueError(
                f"--sync event: camera frame {frame} outside 0..{len(camera_time_s) - 1}"
            )
        period = float(np.median(np.diff(camera_time_s)))
        return offset_from_event(rec.event(name).time_s, float(camera_time_s[frame]), period)
    return estimate_offset_motion(
        camera_time_s, camera_motion, rec.time_s, moving_points(rec, markers), max_offset_s
    )


def import_dataset(
    out: str | os.PathLike,
    robot: RobotConfig,
    cameras: Sequence[CameraInput],
    rec: MocapRecording,
    markers: MarkerConfig,
    markers_source: str,
    sync: str = "auto",
    max_offset_s: float = 10.0,
    fixed_length: bool = False,
    rig: RigConfig | None = None,
    progress: bool = True,
) -> ImportReport:
    """Turn camera recordings plus a mocap recording into a dataset (format v1).

    Args:
        out: the new dataset folder (must not exist or be empty).
        robot: the robot (sections, key points).
        cameras: the cameras, in dataset order; they pair by frame index.
        rec: the mocap recording.
        markers: the marker rings.
        markers_source: where ``markers`` came from, for messages.
        sync: ``auto`` (timestamps for sessions with mocap arrival times, else motion),
            ``timestamps``, ``motion``, ``event:NAME=FRAME`` or ``offset:SECONDS``.
        max_offset_s: motion sync: the largest offset searched, seconds.
        fixed_length: keep the robot's section lengths in the PCC fit.
        rig: the rig, stored in dataset.yaml when known.
        progress: show progress bars.
    """
    from voke.data.dataset import DatasetMeta, DatasetWriter
    from voke.progress import progress_bar

    method, arg = parse_sync(sync)
    markers.check_robot(robot, markers_source)
    if not cameras:
        raise ValueError("no cameras given")
    notes = [n for n in [empty_frame_note(rec)] if n]
    model = RingModel.build(rec, markers, markers_source)  # on the whole recording
    resolved = "motion" if method == "auto" and rec.host_time_s is None else method
    times, size, motion = _camera_pass(cameras, resolved == "motion", progress)
    t_cam = times[cameras[0].name]
    energy = None
    if resolved == "motion":
        energy = np.zeros(len(t_cam))
        for cam in cameras:
            e = motion[cam.name]
            energy += e / (np.nanstd(e) or 1.0)
    result = synchronise(method, arg, t_cam, energy, rec, markers, max_offset_s)
    t_mocap = t_cam + result.offset_s
    inside = (t_mocap >= rec.time_s[0]) & (t_mocap <= rec.time_s[-1])
    if not inside.any():
        raise ValueError(
            f"after synchronisation ({result.describe()}) no camera frame lies inside the mocap "
            f"recording {rec.source} ({rec.time_s[0]:.3f}..{rec.time_s[-1]:.3f} s mocap time)"
        )
    frames = model.frames(rec.resample(t_mocap[inside]))
    fit = fit_sections(frames, robot, fixed_length=fixed_length, progress=progress)
    meta = DatasetMeta(
        name=Path(out).name,
        robot=robot,
        cameras=tuple(c.name for c in cameras),
        image_size=size,
        keypoints=robot.keypoint_names,
        rate_hz=float(1.0 / np.median(np.diff(t_cam))) if len(t_cam) > 1 else 0.0,
        source=(
            f"voke dataset import: images {', '.join(c.description for c in cameras)}; mocap "
            f"{rec.source}; {result.describe()}"
        ),
        rig=rig,
    )
    rows = np.flatnonzero(inside)
    residual = np.where(fit.valid, np.max(np.nan_to_num(fit.end_error_m, nan=0.0), axis=1), np.nan)
    with DatasetWriter(
        out,
        meta,
        pcc_sections=robot.n_sections,
        pcc_length=True,
        extra_columns=("mocap_time_s", "pcc_residual_m"),
    ) as writer:
        streams = [cam.frames() for cam in cameras]
        k = 0
        for i in progress_bar(range(len(t_cam)), desc="write", unit="frame", disable=not progress):
            images = {cam.name: next(s)[1] for cam, s in zip(cameras, streams)}
            if not inside[i]:
                continue
            extra = {"mocap_time_s": repr(float(t_mocap[i]))}
            if np.isfinite(residual[k]):
                extra["pcc_residual_m"] = repr(float(residual[k]))
            writer.add(images, float(t_cam[i]), fit.keypoints[k], fit.pcc[k], extra=extra)
            k += 1
    report_dir = Path(out) / "import"
    report_dir.mkdir()
    summary = fit_summary(fit)
    without_gt = int((~fit.valid | ~np.isfinite(fit.keypoints).all(axis=(1, 2))).sum())
    report = ImportReport(
        Path(out), len(rows), int((~inside).sum()), without_gt, result, summary, notes
    )
    atomic_write_text(
        report_dir / "report.json",
        json.dumps(
            {
                "frames": report.frames,
                "frames_outside_mocap": report.frames_outside_mocap,
                "frames_without_ground_truth": without_gt,
                "sync": result.to_dict(),
                "mocap": {"file": rec.source, "rate_hz": rec.rate_hz, "units": rec.units},
                "reference_sample": model.reference_index,
                "fit": summary,
                "notes": notes,
            },
            indent=2,
        ),
    )
    atomic_write_text(
        report_dir / "markers.yaml", yaml.safe_dump(config_to_dict(markers), sort_keys=False)
    )
    plot_curvature(report_dir / "curvature.png", [("import", t_cam[rows], fit.kappa)])
    if result.offsets_s is not None:
        plot_sync(report_dir / "sync.png", result)
    return report
