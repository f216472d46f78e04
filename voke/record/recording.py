"""The recording loops of ``voke record``: into a session folder, an MCAP file or a ROS 2 bag.

Each stops after a number of frame pairs, after a duration on the recorder's clock, when the
source ends, or on Ctrl-C, and closes what it writes cleanly in every case.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import yaml

from voke.config import config_to_dict
from voke.data.rings import MarkerConfig
from voke.io import atomic_write_text
from voke.record.mocap import MocapCsvWriter, MocapStream
from voke.record.session import SessionMeta, SessionWriter

if TYPE_CHECKING:
    from voke.live.sinks.scene import RecordingScene


@dataclass
class RecordReport:
    """What a recording wrote."""

    root: Path
    frames: int
    dropped: int
    discarded_by_source: int
    mocap_samples: int
    duration_s: float

    def describe(self) -> str:
        return (
            f"{self.root}: {self.frames} frame pairs over {self.duration_s:.2f} s, {self.dropped} "
            f"dropped (gaps in the capture times), {self.discarded_by_source} discarded by the "
            f"source, {self.mocap_samples} mocap samples"
        )


def count_dropped(time_s: Sequence[float], rate_hz: float) -> int:
    """Frames missing between consecutive capture times at ``rate_hz``.

    A gap of g periods (rounded) misses g - 1 frames.
    """
    t = np.asarray(time_s, dtype=float)
    if len(t) < 2 or not rate_hz > 0:
        return 0
    gaps = np.round(np.diff(t) * rate_hz).astype(int)
    return int(np.clip(gaps - 1, 0, None).sum())


def record(
    source,
    out: str | os.PathLike,
    meta: SessionMeta,
    mocap: MocapStream | None = None,
    frames: int | None = None,
    duration_s: float | None = None,
    markers: MarkerConfig | None = None,
    progress: bool = True,
) -> RecordReport:
    """Record frame pairs from ``source`` and the ``mocap`` stream into a new session folder.

    ``source`` is a :class:`voke.sources.FrameSource`.

    Stops after ``frames`` pairs, after ``duration_s`` on the recorder's clock, when the source
    ends, or on Ctrl-C (the session is closed cleanly in every case).
    """
    from voke.progress import progress_bar

    root = Path(out)
    if mocap is not None:
        meta = replace(meta, mocap="mocap.csv", mocap_columns="mocap-columns.yaml")
    if markers is not None:
        meta = replace(meta, markers="markers.yaml")
    writer = SessionWriter(root, meta)
    if markers is not None:
        atomic_write_text(
            root / "markers.yaml", yaml.safe_dump(config_to_dict(markers), sort_keys=False)
        )
    mocap_writer = (
        MocapCsvWriter(root / "mocap.csv", mocap.marker_names, mocap.body_names) if mocap else None
    )
    times: list[float] = []
    bar = progress_bar(total=frames, desc="record", unit="frame", disable=not progress)
    try:
        while frames is None or writer.count < frames:
            frame = source.read()
            if frame is None:
                break
            t = frame.time_s if frame.time_s is not None else frame.t_capture_s
            if duration_s is not None and times and t - times[0] > duration_s:
                break
            writer.add(frame.images, t, frame.t_capture_s, frame.stamps_s)
            times.append(t)
            if mocap is not None:
                mocap_writer.add(mocap.poll(t))
            bar.update(1)
    except KeyboardInterrupt:
        pass
    finally:
        bar.close()
        matcher = getattr(source, "matcher", None)
        discarded = int(matcher.stats.dropped) if matcher is not None else 0
        n_mocap = 0
        if mocap_writer is not None:
            mocap_writer.close()
            n_mocap = mocap_writer.count
        dropped = count_dropped(times, meta.rate_hz)
        writer.close(dropped=dropped, discarded_by_source=discarded, mocap_samples=n_mocap)
    return RecordReport(
        root, writer.count, dropped, discarded, n_mocap, (times[-1] - times[0]) if times else 0.0
    )


def record_mcap(
    source,
    out: str | os.PathLike,
    rate_hz: float,
    keypoint_names: Sequence[str] | None = None,
    frames: int | None = None,
    duration_s: float | None = None,
    progress: bool = True,
    scene: RecordingScene | None = None,
) -> RecordReport:
    """Record frame pairs from ``source`` into one MCAP file (``voke record --format mcap``).

    Every camera's image as JPEG (``/<camera>/image``) and, when the source knows the ground truth
    (the simulator, a dataset replay), the true key points on their own topics, ``/voke/truth``
    and ``/voke/truth/keypoints`` (never ``/voke/estimate``: a recording and a live file overlay
    and are told apart by topic); with ``scene`` the cameras' calibrations, transforms, the
    truth drawn on the images and the metadata (see :mod:`voke.live.sinks.mcap`). Stamps are
    the capture times.

    Stops like :func:`record` (Ctrl-C, SIGTERM and SIGHUP included); the file is written as
    a hidden ``.NAME.partial`` and renamed into place when the recording ends.

    Raises:
        OSError: ``out`` exists (FileExistsError), is a folder or its folder does not exist;
            the message names ``--out``. Checked before the first frame is read.
    """
    from voke.live.sinks.base import check_recording_path
    from voke.live.sinks.mcap import MCAP_MAGIC, McapSink

    check_recording_path(out, False, MCAP_MAGIC, label=f"--out {out}")
    sink = McapSink(out, keypoint_names, images=True, scene=scene)
    return _record_frames(sink, source, out, rate_hz, frames, duration_s, progress)


def record_rosbag2(
    source,
    out: str | os.PathLike,
    rate_hz: float,
    keypoint_names: Sequence[str] | None = None,
    frames: int | None = None,
    duration_s: float | None = None,
    progress: bool = True,
    scene: RecordingScene | None = None,
) -> RecordReport:
    """Record frame pairs from ``source`` into a ROS 2 bag (``voke record --format rosbag2``).

    Every camera's image as ``sensor_msgs/msg/CompressedImage`` (JPEG) with its
    ``sensor_msgs/msg/CameraInfo`` when ``scene`` knows the camera, the transforms ``base`` ->
    camera on ``/tf``, and the true key points on ``/voke/truth/keypoints`` when the source knows
    them (see :mod:`voke.live.sinks.rosbag2`). Stamps are the capture times.

    Stops like :func:`record`; the bag is built in a hidden ``.NAME.partial`` folder and moved
    into place when the recording ends.

    Raises:
        OSError: ``out`` exists (FileExistsError) or its folder does not exist; the message
            names ``--out``. Checked before the first frame is read.
        ConfigError: the ``rosbags`` package is missing (``pip install 'voke[ros2]'``).
    """
    from voke.live.sinks.rosbag2 import Rosbag2Sink, check_bag_path

    check_bag_path(out, False, label=f"--out {out}")
    sink = Rosbag2Sink(out, keypoint_names, images=True, scene=scene)
    return _record_frames(sink, source, out, rate_hz, frames, duration_s, progress)


def _record_frames(
    sink, source, out: str | os.PathLike, rate_hz: float, frames, duration_s, progress: bool
) -> RecordReport:
    """Feed ``source``'s frame pairs to a recorder until a stop (see :func:`record`).

    Each pair goes to the recorder's ``write_scene``, ``write_truth`` (with ground truth) and
    ``write_images``; the recorder is closed at the end.
    """
    from voke.live.pipeline import Estimate
    from voke.progress import progress_bar

    times: list[float] = []
    bar = progress_bar(total=frames, desc="record", unit="frame", disable=not progress)
    try:
        while frames is None or len(times) < frames:
            frame = source.read()
            if frame is None:
                break
            t = frame.time_s if frame.time_s is not None else frame.t_capture_s
            if duration_s is not None and times and t - times[0] > duration_s:
                break
            # no estimate: the frame as one, with the capture time as its time and no key points
            as_estimate = Estimate(
                seq=frame.seq, t_capture_s=frame.t_capture_s, t_estimate_s=frame.t_capture_s,
                keypoints=None, truth=frame.truth, index=frame.index, time_s=frame.time_s,
                images=frame.images,
            )  # fmt: skip
            sink.write_scene(as_estimate)
            if frame.truth is not None:
                sink.write_truth(as_estimate)
            sink.write_images(as_estimate)
            times.append(t)
            bar.update(1)
    except KeyboardInterrupt:
        pass
    finally:
        bar.close()
        sink.close()
    matcher = getattr(source, "matcher", None)
    discarded = int(matcher.stats.dropped) if matcher is not None else 0
    return RecordReport(
        Path(out), len(times), count_dropped(times, rate_hz), discarded, 0,
        (times[-1] - times[0]) if times else 0.0,
    )  # fmt: skip
