"""The sink kinds: a table from the kind of a spec to its factory and help text.

A spec is ``KIND:TARGET`` (``csv:out.csv``, ``udp://127.0.0.1:9870``: kind ``udp``, target
``//127.0.0.1:9870``). :data:`SINKS` holds one :class:`SinkKind` per kind; :func:`open_sink`
builds a sink through it, :func:`check_sink_targets` checks every spec of a session before any
work starts, and :func:`sink_help` writes the help text of the ``--sink`` flag from it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from voke.live.sinks.base import Sink, SinkOptions, check_recording_path
from voke.live.sinks.csv import CSV_MAGIC, open_csv
from voke.live.sinks.mcap import MCAP_MAGIC, open_mcap, open_mcap_images
from voke.live.sinks.rosbag2 import open_rosbag2, open_rosbag2_images
from voke.live.sinks.udp import open_udp
from voke.live.sinks.zmq import open_zmq

if TYPE_CHECKING:
    from voke.live.sinks.scene import RecordingScene


@dataclass(frozen=True)
class SinkKind:
    """One line of the table.

    Attributes:
        usage: the spec's form, as help texts show it (``csv:PATH``).
        help: what the sink does, a few words.
        factory: ``(spec, target, options) -> sink``; raises ValueError or OSError naming the
            spec.
        writes_file: the target is a file path, a recording written through
            :class:`~voke.live.sinks.base.PartialFile` (checked by :func:`check_sink_targets`).
        magic: how such a recording begins (an existing file that does not is never replaced).
        wants_scene: the sink writes the session's cameras and metadata
            (:class:`~voke.live.sinks.scene.RecordingScene`, built only when a sink wants it).
    """

    usage: str
    help: str
    factory: Callable[[str, str, SinkOptions], Sink]
    writes_file: bool = False
    magic: bytes = b""
    wants_scene: bool = False


#: Every sink kind by the kind of its spec, in the order help texts list them. A new sink is one
#: module with a factory and one line here.
SINKS: dict[str, SinkKind] = {
    "udp": SinkKind("udp://HOST:PORT", "one JSON datagram per estimate", open_udp),
    "zmq": SinkKind("zmq://HOST:PORT", "ZeroMQ PUB, one JSON message per estimate; "
                    "zmq:ENDPOINT binds any ZeroMQ endpoint", open_zmq),
    "csv": SinkKind("csv:PATH", "a CSV recording, one row per estimate", open_csv, True,
                    CSV_MAGIC),
    "mcap": SinkKind("mcap:PATH", "an MCAP recording for Foxglove", open_mcap, True,
                     MCAP_MAGIC, wants_scene=True),
    "mcap+images": SinkKind("mcap+images:PATH", "the same with JPEG images and PNG masks",
                            open_mcap_images, True, MCAP_MAGIC, wants_scene=True),
    "rosbag2": SinkKind("rosbag2:DIR", "a ROS 2 bag with standard messages (voke[ros2])",
                        open_rosbag2, wants_scene=True),
    "rosbag2+images": SinkKind("rosbag2+images:DIR", "the same with JPEG images and PNG masks",
                               open_rosbag2_images, wants_scene=True),
}  # fmt: skip

#: Each kind's spec form (what the error of an unknown spec lists).
SINK_KINDS = tuple(kind.usage for kind in SINKS.values())


def split_sink_spec(spec: str) -> tuple[str, SinkKind, str]:
    """``KIND:TARGET`` -> (kind, its table line, target).

    Args:
        spec: a sink spec.

    Returns:
        The kind, its :class:`SinkKind` and the target (everything after the first colon).

    Raises:
        ValueError: an unknown kind.
    """
    kind, _, target = spec.partition(":")
    if kind not in SINKS:
        raise ValueError(f"unknown sink {spec!r}: expected one of {', '.join(SINK_KINDS)}")
    return kind, SINKS[kind], target


def open_sink(
    spec: str,
    keypoint_names: Sequence[str] | None = None,
    pcc_sections: int | None = None,
    overwrite: bool = False,
    scene: RecordingScene | None = None,
) -> Sink:
    """Build a sink from its spec (see :func:`sink_help` for the kinds).

    Args:
        spec: the spec (``udp://HOST:PORT``, ``zmq://HOST:PORT`` or a ZeroMQ endpoint
            ``zmq:tcp://...``, ``csv:PATH``, ``mcap:PATH``, ``mcap+images:PATH``).
        keypoint_names: the key points' names (default: ``p1``, ``p2``, ...).
        pcc_sections: PCC sections per estimate (default: as the first estimate has).
        overwrite: recorders may replace an earlier recording of their kind.
        scene: the cameras and metadata, for the recorders that write them (MCAP, rosbag2).

    Returns:
        The sink.

    Raises:
        ValueError: an unknown or malformed spec.
        OSError: a recording's file exists (FileExistsError, without ``overwrite``), is a
            folder, or its folder does not exist.
    """
    _, kind, target = split_sink_spec(spec)
    options = SinkOptions(keypoint_names, pcc_sections, overwrite, scene)
    return kind.factory(spec, target, options)


def check_sink_targets(specs: Sequence[str], overwrite: bool, flag: str = "--sink") -> None:
    """Check a session's sink specs before any work starts; nothing is opened or written.

    Every spec must name a known kind, no two specs the same target (two recordings in one
    file, whatever their kinds), and every recording a file that
    :func:`~voke.live.sinks.base.check_recording_path` accepts.

    Args:
        specs: the sink specs.
        overwrite: recorders may replace an earlier recording of their kind.
        flag: the flag the specs came from, which the messages name.

    Raises:
        ValueError: an unknown spec, two specs on one target, or a file that is not a
            recording of the kind.
        OSError: a recording's file exists (FileExistsError, without ``overwrite``), is a
            folder, or its folder does not exist.
    """
    seen: dict[object, str] = {}
    for spec in specs:
        try:
            _, kind, target = split_sink_spec(spec)
        except ValueError as err:
            raise ValueError(f"{flag} {spec}: {err}") from None
        key: object = spec
        if kind.writes_file and target:
            check_recording_path(target, overwrite, kind.magic, label=f"{flag} {spec}")
            key = Path(target).resolve()
        if key in seen:
            raise ValueError(
                f"{flag} {spec}: the same target as {flag} {seen[key]}; give each sink its own"
            )
        seen[key] = spec


def sinks_want_scene(specs: Sequence[str]) -> bool:
    """Whether a sink of ``specs`` writes the session's cameras and metadata (known kinds)."""
    return any(split_sink_spec(spec)[1].wants_scene for spec in specs)


def sink_help() -> str:
    """The kinds of sink in one sentence, for ``--sink``'s help text (from :data:`SINKS`)."""
    return "; ".join(f"{kind.usage} ({kind.help})" for kind in SINKS.values())
