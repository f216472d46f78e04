"""Sinks: where the live pipeline's estimates go.

A sink implements :class:`Sink`: ``send(estimate)`` and ``close()`` (and a ``name``). The
pipeline runs every sink in its own thread behind a bounded queue
(:class:`voke.live.pipeline.SinkWorker`), so a slow sink delays only itself; the network sinks
also never block on a receiver: UDP datagrams are sent without waiting, and ZeroMQ PUB drops
messages for subscribers that fall behind. Sinks here:

* :class:`UdpSink` (``udp://HOST:PORT``): one datagram per estimate holding one JSON object,
  :func:`estimate_message`::

      {"seq": 17, "t_capture": 1765601234.5071, "t_estimate": 1765601234.5122,
       "keypoints": [[x, y, z], ...], "pcc": [[kappa, phi], ...]}

  key points in metres in the robot's base frame, times in seconds of the host's wall clock
  (Unix time), ``pcc`` (1/m, rad per section) only for PCC runs.
* :class:`ZmqSink` (``zmq://HOST:PORT``, binds ``tcp://HOST:PORT``): a ZeroMQ PUB socket sending
  the same JSON text as single-part messages (subscribe to the empty topic).
* :class:`CsvSink` (``csv:PATH``): a recorder, one row per estimate (:func:`csv_header`),
  written to a temporary file beside PATH and renamed into place when closed; it refuses to
  overwrite an existing file.
* ``voke.live.mcap_sink.McapSink`` (``mcap:PATH``, ``mcap+images:PATH``): an MCAP recording
  for Foxglove and other robotics tools, with the CSV row's values, the key points as a
  ``foxglove.SceneUpdate`` and optionally the images and masks.
* the live 3D view of the web app, ``voke_align.app.live_view.ViserViewSink`` (viser is only
  imported by the web app), implements the same protocol.

To add a sink (e.g. for a controller), implement ``send`` and ``close`` and pass it to
:class:`voke.live.pipeline.Pipeline`; ``send`` is called with every estimate, in order, from the
sink's own thread.
"""

from __future__ import annotations

import csv
import json
import math
import os
import socket
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

from voke.live.pipeline import Estimate


class Sink(Protocol):
    """A receiver of estimates (see the module docstring)."""

    name: str

    def send(self, estimate: Estimate) -> None: ...

    def close(self) -> None: ...


def estimate_message(estimate: Estimate) -> dict:
    """The JSON-ready message of one estimate (the UDP and ZeroMQ payload).

    Returns:
        ``{"seq": int, "t_capture": float, "t_estimate": float, "keypoints": [[x, y, z], ...]}``
        plus ``"pcc": [[kappa, phi], ...]`` when the estimate has PCC parameters, and for a
        refined estimate (``voke live --refine silhouette``) the network's ``"raw_keypoints"``,
        each camera's fit ``"residual_px"`` and ``"doubtful"`` (true when the fit is too poor
        to trust). Metres, base frame; seconds of Unix time.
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
    return message


def encode_message(estimate: Estimate) -> bytes:
    """:func:`estimate_message` as compact UTF-8 JSON."""
    return json.dumps(estimate_message(estimate), separators=(",", ":")).encode()


def _host_port(text: str, spec: str, lowest_port: int = 1) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6) -> (host, port).

    The port lies within ``lowest_port``..65535 (0 lets a bound socket take any free port).
    """
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"sink {spec!r}: expected HOST:PORT, got {text!r}")
    if not lowest_port <= int(port) <= 65535:
        raise ValueError(f"sink {spec!r}: the port must be {lowest_port}..65535, got {port}")
    return host.strip("[]"), int(port)


def _resolve_udp(host: str, port: int) -> tuple:
    """The first UDP address of ``host:port`` as ``socket.getaddrinfo`` gives it.

    Raises:
        ValueError: the host name does not resolve (or is no address, like 256.1.1.1).
    """
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except socket.gaierror as err:
        raise ValueError(
            f"sink udp://{host}:{port}: cannot resolve {host!r} ({err.strerror})"
        ) from None
    if not infos:
        raise ValueError(f"sink udp://{host}:{port}: cannot resolve {host!r}")
    return infos[0]


class UdpSink:
    """One JSON datagram per estimate to ``host:port``; never waits for the receiver.

    Datagrams that the kernel cannot take at once (full send buffer) are counted in ``dropped``.

    Args:
        host, port: the receiver.
    """

    def __init__(self, host: str, port: int) -> None:
        family, kind, proto, _, address = _resolve_udp(host, port)
        self.address = address
        self.name = f"udp://{host}:{port}"
        self._socket = socket.socket(family, kind, proto)
        self._socket.setblocking(False)
        self.sent = 0
        self.dropped = 0

    def send(self, estimate: Estimate) -> None:
        try:
            self._socket.sendto(encode_message(estimate), self.address)
            self.sent += 1
        except (BlockingIOError, ConnectionRefusedError, InterruptedError):
            self.dropped += 1

    def close(self) -> None:
        self._socket.close()


class ZmqSink:
    """A ZeroMQ PUB socket bound to ``endpoint``, one JSON message per estimate.

    Args:
        endpoint: a ZeroMQ endpoint to bind (``tcp://127.0.0.1:9871``).
        high_water_mark: messages queued per subscriber before ZeroMQ drops new ones.
    """

    def __init__(self, endpoint: str, high_water_mark: int = 100) -> None:
        import zmq

        self._zmq = zmq
        self.name = f"zmq:{endpoint}"
        self._socket = zmq.Context.instance().socket(zmq.PUB)
        self._socket.setsockopt(zmq.SNDHWM, high_water_mark)
        self._socket.setsockopt(zmq.LINGER, 0)
        try:
            self._socket.bind(endpoint)
        except zmq.ZMQError as err:
            self._socket.close()
            raise ValueError(f"sink {self.name}: cannot bind: {err}") from err
        self.endpoint = self._socket.getsockopt_string(zmq.LAST_ENDPOINT)
        self.sent = 0
        self.dropped = 0

    def send(self, estimate: Estimate) -> None:
        try:
            self._socket.send(encode_message(estimate), self._zmq.NOBLOCK)
            self.sent += 1
        except self._zmq.Again:
            self.dropped += 1

    def close(self) -> None:
        self._socket.close()


def csv_header(
    keypoint_names: Sequence[str],
    pcc_sections: int = 0,
    with_truth: bool = False,
    refined: bool = False,
) -> list[str]:
    """Columns of the CSV recorder.

    ``seq, t_capture, t_estimate, latency_ms, preprocess_ms, inference_ms, index, time_s``, then
    ``<kp>_x, <kp>_y, <kp>_z`` per key point (metres, base frame), ``s<i>_kappa, s<i>_phi`` per
    section for PCC runs, with ground truth ``true_<kp>_x, ...`` and ``error_<kp>_mm``, and for
    refined estimates the network's ``raw_<kp>_x, ...``, the worst camera's fit residual
    ``residual_px`` and ``doubtful`` (0 or 1).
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
    return header


def _cell(value) -> str:
    if value is None:
        return ""
    value = float(value)
    return "" if not math.isfinite(value) else repr(value)


def recording_paths(path: str | os.PathLike, overwrite: bool) -> tuple[Path, Path]:
    """(the recording file, the hidden ``.NAME.partial`` file it is written through).

    Raises:
        FileExistsError: the file exists and ``overwrite`` is False.
        FileNotFoundError: its folder does not exist (a recorder never creates folders).
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: exists; choose another file or remove it")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path}: the folder {path.parent} does not exist; create it first")
    return path, path.with_name(f".{path.name}.partial")


class CsvSink:
    """Records every estimate as a CSV row (:func:`csv_header`).

    The file is written as ``.NAME.partial`` beside ``path`` (flushed every row) and renamed to
    ``path`` when the sink closes, so ``path`` only ever holds a finished recording.

    Args:
        path: the CSV file to write.
        keypoint_names: key point names (default ``p1``, ``p2``, ... by the first estimate).
        pcc_sections: PCC sections to record (0: none; default: as the first estimate has).
        with_truth: record ground truth and errors (default: when the first estimate has it).
        overwrite: replace an existing file instead of refusing.

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is off.
        FileNotFoundError: the folder of ``path`` does not exist (it is never created).
        OSError: the folder cannot be written (read-only, permission denied).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        keypoint_names: Sequence[str] | None = None,
        pcc_sections: int | None = None,
        with_truth: bool | None = None,
        overwrite: bool = False,
    ) -> None:
        self.path, self.partial = recording_paths(path, overwrite)
        self.name = f"csv:{self.path}"
        self.queue_size = 10_000  # a recorder keeps every row while the disk catches up
        self.keypoint_names = None if keypoint_names is None else list(keypoint_names)
        self.pcc_sections = pcc_sections
        self.with_truth = with_truth
        self._fh = self.partial.open("w", newline="")
        self._writer = csv.writer(self._fh)
        self._header: list[str] | None = None
        self.rows = 0

    def _start(self, estimate: Estimate) -> None:
        if self.keypoint_names is None:
            self.keypoint_names = [f"p{i + 1}" for i in range(len(estimate.keypoints))]
        if self.pcc_sections is None:
            self.pcc_sections = 0 if estimate.pcc is None else len(estimate.pcc)
        if self.with_truth is None:
            self.with_truth = estimate.truth is not None
        self.refined = estimate.refinement is not None
        self._header = csv_header(
            self.keypoint_names, self.pcc_sections, self.with_truth, self.refined
        )
        self._writer.writerow(self._header)

    def send(self, estimate: Estimate) -> None:
        if self._header is None:
            self._start(estimate)
        K = len(self.keypoint_names)
        keypoints = np.asarray(estimate.keypoints, dtype=float)
        if keypoints.shape != (K, 3):
            raise ValueError(f"expected key points of shape ({K}, 3), got {keypoints.shape}")
        stages = estimate.stage_ms
        row = [
            estimate.seq,
            repr(float(estimate.t_capture_s)),
            repr(float(estimate.t_estimate_s)),
            f"{estimate.latency_s * 1e3:.3f}",
            f"{stages.get('preprocess', math.nan):.3f}",
            f"{stages.get('inference', math.nan):.3f}",
            "" if estimate.index is None else estimate.index,
            _cell(estimate.time_s),
        ]
        row += [_cell(v) for v in keypoints.ravel()]
        if self.pcc_sections:
            pcc = np.full((self.pcc_sections, 2), np.nan)
            if estimate.pcc is not None:
                pcc = np.asarray(estimate.pcc, dtype=float)[:, :2]
            row += [_cell(v) for v in pcc.ravel()]
        if self.with_truth:
            truth = np.full((K, 3), np.nan)
            if estimate.truth is not None:
                truth = np.asarray(estimate.truth.keypoints, dtype=float)
            row += [_cell(v) for v in truth.ravel()]
            row += [_cell(v) for v in np.linalg.norm(keypoints - truth, axis=1) * 1e3]
        if self.refined:
            row += [_cell(v) for v in np.asarray(estimate.raw_keypoints, dtype=float).ravel()]
            row += [_cell(estimate.refinement.worst_residual_px()), int(estimate.doubtful)]
        self._writer.writerow(row)
        self._fh.flush()
        self.rows += 1

    def close(self) -> None:
        if self._fh.closed:
            return
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._fh.close()
        os.replace(self.partial, self.path)


#: Spec prefixes :func:`open_sink` understands.
SINK_KINDS = ("udp://HOST:PORT", "zmq://HOST:PORT", "csv:PATH", "mcap:PATH", "mcap+images:PATH")


def open_sink(
    spec: str,
    keypoint_names: Sequence[str] | None = None,
    pcc_sections: int | None = None,
    overwrite: bool = False,
) -> Sink:
    """Build a sink from its spec.

    Specs: ``udp://HOST:PORT``, ``zmq://HOST:PORT`` (or a full ZeroMQ endpoint ``zmq:tcp://...``),
    ``csv:PATH``, ``mcap:PATH`` and ``mcap+images:PATH`` (:mod:`voke.live.mcap_sink`).

    Raises:
        ValueError: an unknown or malformed spec.
        FileExistsError: the CSV file exists (and not ``overwrite``).
    """
    if spec.startswith("udp://"):
        return UdpSink(*_host_port(spec[len("udp://") :], spec))
    if spec.startswith("zmq://"):
        host, port = _host_port(spec[len("zmq://") :], spec, lowest_port=0)
        return ZmqSink(f"tcp://{host}:{port}")
    if spec.startswith("zmq:"):
        return ZmqSink(spec[len("zmq:") :])
    if spec.startswith("csv:"):
        path = spec[len("csv:") :]
        if not path:
            raise ValueError(f"sink {spec!r}: expected csv:PATH")
        return CsvSink(path, keypoint_names, pcc_sections, overwrite=overwrite)
    if spec.startswith(("mcap:", "mcap+images:")):
        from voke.live.mcap_sink import McapSink

        kind, _, path = spec.partition(":")
        if not path:
            raise ValueError(f"sink {spec!r}: expected {kind}:PATH")
        return McapSink(path, keypoint_names, images=kind == "mcap+images", overwrite=overwrite)
    raise ValueError(f"unknown sink {spec!r}: expected one of {', '.join(SINK_KINDS)}")


__all__ = [
    "SINK_KINDS",
    "CsvSink",
    "Sink",
    "UdpSink",
    "ZmqSink",
    "csv_header",
    "encode_message",
    "estimate_message",
    "open_sink",
]
