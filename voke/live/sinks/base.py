"""What every sink shares: the :class:`Sink` protocol, the messages, the recording file.

* :class:`Sink`: ``send(estimate)``, ``close()`` and a ``name``; optional ``queue_size`` (its
  own queue's capacity, large for recorders), ``wants_images`` (the pipeline must keep each
  estimate's images) and ``discard()`` (a recorder closed before its session ran removes what
  it started instead of putting an empty file in place).
* :func:`estimate_message` and :func:`encode_message`: the JSON object of one estimate (the UDP
  and ZeroMQ payload, the base of MCAP's ``/voke/estimate``); :func:`csv_header`: the CSV
  recorder's columns.
* :class:`SinkOptions`: what the session tells every sink factory (key point names, ...).
* :class:`PartialFile`: the one way a recorder writes its file: streamed into a hidden
  ``.NAME.partial`` beside it and renamed into place when it closes (on Ctrl-C, SIGTERM and
  SIGHUP too), so the path only ever holds a finished recording. :func:`check_recording_path`
  is the check it makes first, also run for every file sink before a session starts.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from voke.live.pipeline import Estimate
    from voke.live.sinks.scene import RecordingScene


#: The JPEG quality of recorded images.
JPEG_QUALITY = 90


class Sink(Protocol):
    """A receiver of estimates, called from its own thread (:class:`voke.live.pipeline.SinkWorker`).

    Attributes:
        name: what reports call the sink (its spec, ``csv:out.csv``).
    """

    name: str

    def send(self, estimate: Estimate) -> None:
        """Take one estimate; estimates come in order."""

    def close(self) -> None:
        """Release the sink; a recorder puts its finished file in place."""


@dataclass(frozen=True)
class SinkOptions:
    """What a session tells every sink factory about the estimates to come.

    A new sink that needs more of the session (the rig, the robot) adds a field here with a
    default, so the other factories stay as they are.

    Attributes:
        keypoint_names: the key points' names, in order (None: ``p1``, ``p2``, ... from the first
            estimate).
        pcc_sections: PCC sections per estimate (0: none; None: as the first estimate has).
        overwrite: recorders may replace an earlier recording of their own kind.
        scene: the cameras (calibrations, poses in the base frame) and what the recording is of
            (run, rig, robot), for the recorders that write them (MCAP, rosbag2), or None.
    """

    keypoint_names: Sequence[str] | None = None
    pcc_sections: int | None = None
    overwrite: bool = False
    scene: RecordingScene | None = None


def estimate_message(estimate: Estimate) -> dict:
    """The JSON-ready message of one estimate (the UDP and ZeroMQ payload).

    Args:
        estimate: the estimate.

    Returns:
        ``{"seq": int, "t_capture": float, "t_estimate": float, "keypoints": [[x, y, z], ...]}``
        plus ``"pcc": [[kappa, phi], ...]`` when the estimate has PCC parameters, and for a
        refined estimate (``voke live --refine silhouette``) the network's ``"raw_keypoints"``,
        each camera's fit ``"residual_px"`` and ``"doubtful"`` (true when the fit is too poor
        to trust), and for a run with training poses ``"novelty_mm"`` (the estimate's distance
        from the nearest training pose, mean over the key points) and ``"novel"`` (the run's
        novelty flag: the tip error is likely above 3 % of the length). Metres, base frame;
        seconds of Unix time.
    """
    message = {
        "seq": int(estimate.seq),
        "t_capture": float(estimate.t_capture_s),
        "t_estimate": float(estimate.t_estimate_s),
        "keypoints": np.asarray(estimate.keypoints, dtype=float).tolist(),
    }
    if estimate.pcc is not None:
        message["pcc"] = np.asarray(estimate.pcc, dtype=float).tolist()
    if estimate.refinement is not None:
        message["raw_keypoints"] = np.asarray(estimate.raw_keypoints, dtype=float).tolist()
        message["residual_px"] = np.asarray(estimate.refinement.residual_px, float).tolist()
        message["doubtful"] = bool(estimate.doubtful)
    if estimate.novelty_mm is not None:
        message["novelty_mm"] = float(estimate.novelty_mm)
        message["novel"] = bool(estimate.novel)
    return message


def encode_image(image: np.ndarray, fmt: str, camera: str) -> bytes:
    """An RGB image (H, W, 3) uint8 as JPEG (``fmt`` ``jpeg``) or a bool mask as PNG (``png``).

    Raises:
        ValueError: OpenCV could not encode it (the message names the camera).
    """
    import cv2

    if fmt == "jpeg":
        bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    else:
        ok, data = cv2.imencode(".png", np.asarray(image, np.uint8) * 255)
    if not ok:
        raise ValueError(f"{camera}: could not encode the image as {fmt}")
    return data.tobytes()


def encode_message(estimate: Estimate) -> bytes:
    """:func:`estimate_message` as compact UTF-8 JSON."""
    return json.dumps(estimate_message(estimate), separators=(",", ":")).encode()


def csv_header(
    keypoint_names: Sequence[str],
    pcc_sections: int = 0,
    with_truth: bool = False,
    refined: bool = False,
    novelty: bool = False,
) -> list[str]:
    """Columns of the CSV recorder.

    ``seq, t_capture, t_estimate, latency_ms, preprocess_ms, inference_ms, index, time_s``, then
    ``<kp>_x, <kp>_y, <kp>_z`` per key point (metres, base frame), ``s<i>_kappa, s<i>_phi`` per
    section for PCC runs, with ground truth ``true_<kp>_x, ...`` and ``error_<kp>_mm``, and for
    refined estimates the network's ``raw_<kp>_x, ...``, the worst camera's fit residual
    ``residual_px`` and ``doubtful`` (0 or 1), and for a run with training poses
    ``novelty_mm`` and ``novel`` (0 or 1).

    Args:
        keypoint_names: the key points' names, in order.
        pcc_sections: PCC sections recorded (0: none).
        with_truth: ground truth and error columns.
        refined: the refinement's columns.
        novelty: the novelty columns.

    Returns:
        The column names, in order.
    """
    header = [
        "seq", "t_capture", "t_estimate", "latency_ms", "preprocess_ms", "inference_ms",
        "index", "time_s",
    ]  # fmt: skip
    header += [f"{n}_{a}" for n in keypoint_names for a in "xyz"]
    header += [f"s{i}_{p}" for i in range(1, pcc_sections + 1) for p in ("kappa", "phi")]
    if with_truth:
        header += [f"true_{n}_{a}" for n in keypoint_names for a in "xyz"]
        header += [f"error_{n}_mm" for n in keypoint_names]
    if refined:
        header += [f"raw_{n}_{a}" for n in keypoint_names for a in "xyz"]
        header += ["residual_px", "doubtful"]
    if novelty:
        header += ["novelty_mm", "novel"]
    return header


def partial_path(path: str | os.PathLike) -> Path:
    """The hidden file a recording of ``path`` is written through: ``.NAME.partial`` beside it."""
    path = Path(path)
    return path.with_name(f".{path.name}.partial")


def check_recording_path(
    path: str | os.PathLike, overwrite: bool, magic: bytes = b"", label: str = ""
) -> Path:
    """Check that a recording may be written to ``path``; nothing is written.

    Args:
        path: the recording file.
        overwrite: an existing recording of this kind may be replaced.
        magic: how a recording of this kind begins; with ``overwrite``, an existing non-empty
            file that does not begin so is refused (it is some other file).
        label: what the messages name (``--sink csv:out.csv``); empty: the path.

    Returns:
        ``path`` as a ``Path``.

    Raises:
        IsADirectoryError: ``path`` is a folder (``overwrite`` or not).
        FileExistsError: ``path`` exists and ``overwrite`` is off, or a hidden partial recording
            of ``path`` from an interrupted earlier run is there (it is never replaced
            silently).
        FileNotFoundError: the folder of ``path`` does not exist (a recorder never creates
            folders).
        ValueError: with ``overwrite``, ``path`` holds something that is not a recording of
            this kind.
    """
    path = Path(path)
    head = label or str(path)
    if path.is_dir():
        raise IsADirectoryError(f"{head}: is a folder; give a file name inside it")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{head}: the folder {path.parent} does not exist; create it first")
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise FileExistsError(f"{head}: exists; choose another file or remove it")
        if not path.is_file():
            raise ValueError(f"{head}: is not a regular file; it is never replaced")
        if magic and path.stat().st_size > 0:
            with path.open("rb") as fh:
                if fh.read(len(magic)) != magic:
                    raise ValueError(
                        f"{head}: is not a recording of this kind (it does not begin with "
                        f"{magic!r}); it is never replaced, --overwrite or not"
                    )
    partial = partial_path(path)
    if partial.exists() and not overwrite:
        raise FileExistsError(
            f"{head}: {partial} is the unfinished recording of an interrupted earlier run; "
            f"rename or remove it"
        )
    return path


def recording_paths(
    path: str | os.PathLike, overwrite: bool, magic: bytes = b""
) -> tuple[Path, Path]:
    """(the recording file, the hidden ``.NAME.partial`` file it is written through).

    Args:
        path: the recording file.
        overwrite: an existing recording of this kind may be replaced.
        magic: how a recording of this kind begins (see :func:`check_recording_path`).

    Returns:
        The two paths, after :func:`check_recording_path` accepted ``path``.

    Raises:
        OSError: see :func:`check_recording_path`.
        ValueError: see :func:`check_recording_path`.
    """
    path = check_recording_path(path, overwrite, magic)
    return path, partial_path(path)


class PartialFile:
    """A recording streamed into ``.NAME.partial`` beside ``path`` and renamed into place.

    :meth:`commit` (the sink's ``close``) finishes, flushes, syncs and renames; :meth:`discard`
    removes the partial file instead (a session that failed before it ran). A finish or rename
    that fails keeps the partial file and raises an error naming it, so what was recorded is
    never lost unnamed.

    Args:
        path: the recording file (checked by :func:`check_recording_path`).
        overwrite: replace an earlier recording of this kind.
        binary: open the partial file for bytes (else text, with ``newline=""`` for csv).
        magic: how a recording of this kind begins (see :func:`check_recording_path`).

    Attributes:
        path: the recording file.
        partial: the hidden file written until :meth:`commit`.
        file: the open partial file to write to.

    Raises:
        OSError: see :func:`check_recording_path`; or the folder cannot be written.
        ValueError: see :func:`check_recording_path`.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        overwrite: bool = False,
        *,
        binary: bool = False,
        magic: bytes = b"",
    ) -> None:
        self.path, self.partial = recording_paths(path, overwrite, magic)
        self.file: IO = self.partial.open("wb") if binary else self.partial.open("w", newline="")

    @property
    def closed(self) -> bool:
        """True once committed or discarded."""
        return self.file.closed

    def commit(self, finish: Callable[[], None] | None = None) -> None:
        """Finish the recording and rename it into place (again: nothing).

        Args:
            finish: writes the file's last records (an MCAP footer) before the rename.

        Raises:
            OSError: finishing, syncing or renaming failed; the message names the partial
                file, which keeps what was written.
        """
        if self.file.closed:
            return
        try:
            try:
                if finish is not None:
                    finish()
                self.file.flush()
                os.fsync(self.file.fileno())
            finally:
                self.file.close()
            os.replace(self.partial, self.path)
        except Exception as err:
            raise OSError(
                f"{self.path}: the recording could not be finished ({err}); what was written is "
                f"kept in {self.partial}"
            ) from err

    def discard(self) -> None:
        """Close and remove the partial file, leaving ``path`` as it was (again: nothing)."""
        if self.file.closed:
            return
        self.file.close()
        self.partial.unlink(missing_ok=True)


def parse_host_port(text: str, spec: str, lowest_port: int = 1) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6) -> (host, port).

    Args:
        text: the address part of the spec.
        spec: the whole spec, for the message.
        lowest_port: the lowest port allowed (0 lets a bound socket take any free port).

    Returns:
        (host, port); IPv6 hosts without their brackets.

    Raises:
        ValueError: not ``HOST:PORT``, or the port is outside ``lowest_port``..65535.
    """
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"sink {spec!r}: expected HOST:PORT, got {text!r}")
    if not lowest_port <= int(port) <= 65535:
        raise ValueError(f"sink {spec!r}: the port must be {lowest_port}..65535, got {port}")
    return host.strip("[]"), int(port)
