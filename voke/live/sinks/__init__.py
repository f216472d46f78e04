"""Sinks: where the live pipeline's estimates go.

A sink implements :class:`Sink`: ``send(estimate)`` and ``close()`` (and a ``name``). The
pipeline runs every sink in its own thread behind a bounded queue
(:class:`voke.live.pipeline.SinkWorker`), so a slow sink delays only itself; the network sinks
also never block on a receiver: UDP datagrams are sent without waiting, and ZeroMQ PUB drops
messages for subscribers that fall behind. The modules:

* :mod:`~voke.live.sinks.base`: the :class:`Sink` protocol, the messages
  (:func:`estimate_message`, the JSON every network sink sends::

      {"seq": 17, "t_capture": 1765601234.5071, "t_estimate": 1765601234.5122,
       "keypoints": [[x, y, z], ...], "pcc": [[kappa, phi], ...]}

  key points in metres in the robot's base frame, times in seconds of the host's wall clock
  (Unix time), ``pcc`` (1/m, rad per section) only for PCC runs; :func:`csv_header`), the
  :class:`SinkOptions` every factory gets, and :class:`PartialFile`, the one recording writer:
  a hidden ``.NAME.partial`` beside the file, renamed into place when the sink closes.
* :mod:`~voke.live.sinks.udp` (``udp://HOST:PORT``): :class:`UdpSink`, one datagram per estimate.
* :mod:`~voke.live.sinks.zmq` (``zmq://HOST:PORT``, binds ``tcp://HOST:PORT``; or
  ``zmq:ENDPOINT``): :class:`ZmqSink`, a PUB socket, single-part messages, the empty topic.
* :mod:`~voke.live.sinks.csv` (``csv:PATH``): :class:`CsvSink`, one row per estimate.
* :mod:`~voke.live.sinks.mcap` (``mcap:PATH``, ``mcap+images:PATH``):
  ``voke.live.sinks.mcap.McapSink``, an MCAP recording for Foxglove and other robotics tools,
  with the CSV row's values, the key points as a ``foxglove.SceneUpdate`` and optionally the
  images and masks (its names are imported from that module).
* :mod:`~voke.live.sinks.rosbag2` (``rosbag2:DIR``, ``rosbag2+images:DIR``):
  ``voke.live.sinks.rosbag2.Rosbag2Sink``, a ROS 2 bag with standard messages (PoseArray,
  TFMessage, CameraInfo, CompressedImage), written by ``rosbags`` (the ``ros2`` extra).
* :mod:`~voke.live.sinks.scene`: ``RecordingScene``, the cameras (intrinsics, poses in the base
  frame) and metadata the recorders write beside the estimates (``SinkOptions.scene``);
  :mod:`~voke.live.sinks.foxglove_messages`: Foxglove's protobuf types the MCAP recorder writes
  (calibrations, transforms, image annotations, images).
* :mod:`~voke.live.sinks.registry`: :data:`SINKS`, the table from a spec's kind to its factory
  and help text; :func:`open_sink` builds a sink through it, :func:`check_sink_targets` checks a
  session's specs before it starts (two sinks on one file, a folder, a missing folder), and
  :func:`sink_help` writes ``--sink``'s help from it.

The live 3D view of the web app, ``voke_align.app.live_view.ViserViewSink`` (viser is only
imported by the web app), implements the same protocol.

Adding a sink: one new module here with the sink class and a factory
``(spec, target, options) -> sink``, and one line in :data:`SINKS` (its usage, help text and
factory; ``writes_file=True`` and its ``magic`` for a recording, which writes through
:class:`PartialFile`). ``voke live --sink``, its help text and the checks then know it. A sink
object can also be passed to :class:`voke.live.pipeline.Pipeline` directly; ``send`` is
called with every estimate, in order, from the sink's own thread.
"""

from voke.live.sinks.base import (
    PartialFile,
    Sink,
    SinkOptions,
    check_recording_path,
    csv_header,
    encode_message,
    estimate_message,
    partial_path,
    recording_paths,
)
from voke.live.sinks.csv import CsvSink
from voke.live.sinks.registry import (
    SINK_KINDS,
    SINKS,
    SinkKind,
    check_sink_targets,
    open_sink,
    sink_help,
)
from voke.live.sinks.udp import UdpSink
from voke.live.sinks.zmq import ZmqSink

__all__ = [
    "SINKS",
    "SINK_KINDS",
    "CsvSink",
    "PartialFile",
    "Sink",
    "SinkKind",
    "SinkOptions",
    "UdpSink",
    "ZmqSink",
    "check_recording_path",
    "check_sink_targets",
    "csv_header",
    "encode_message",
    "estimate_message",
    "open_sink",
    "partial_path",
    "recording_paths",
    "sink_help",
]
