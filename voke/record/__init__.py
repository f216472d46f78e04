"""``voke record``: record frame pairs (and the mocap stream) into a session folder.

A session folder, read by ``voke dataset import --session``::

    SESSION/
      session.yaml        format voke-session/1, source, cameras, image size, rate, clock, robot,
                          rig, the mocap files; rewritten (atomically) at the end with the counts
      frames.csv          frame, time_s, host_time_s, <cam>_stamp_s..., <cam>... (image paths)
      images/cam0/000000.png ...
      mocap.csv           frame, time_s (mocap clock), host_time_s (recorder clock), markers (m)
      mocap-columns.yaml  the column map of mocap.csv (voke.data.mocap.CsvColumnMap)
      markers.yaml        simulated source only: the simulated marker rings (with layouts)

Crash safety: each frame's images are written through a temporary file and a rename, then its
row is appended to frames.csv and flushed, so a killed recorder leaves every frame listed in
frames.csv readable (a partly written last line is skipped by the reader with a note). Mocap rows
are flushed as they arrive.

Clocks: ``time_s`` of frames.csv and ``host_time_s`` of mocap.csv are on the same clock, the
recorder's: the host wall clock (``time.time()``) for live cameras, the simulated time for the
simulated rig. The mocap's own ``time_s`` is on its clock (QTM's, or the simulated time plus
``--sim-mocap-offset`` for the simulated stand-in).

Sources come from :mod:`voke.sources` (``open_source`` specs). The simulated rig also
stands in for the mocap system: its exact backbone carries virtual marker rings
(:func:`sim_marker_config`). The Qualisys stream (optional extra ``qualisys``, package
``qtm-rt``) is a thin adapter (:class:`QtmStream`); everything behind it is the same code that
the simulated stand-in and the tests drive.

The modules, by idea (import the names from here): :mod:`voke.record.session` (session.yaml,
the frame writer and the reader), :mod:`voke.record.mocap` (the mocap stream, its CSV writer,
the simulated and the Qualisys streams) and :mod:`voke.record.recording` (the recording loops:
a session folder, an MCAP file, a ROS 2 bag).
"""

from __future__ import annotations

from voke.record.mocap import (
    SIM_T_MOCAP_BASE_XYZ_RPY,
    MocapCsvWriter,
    MocapSample,
    MocapStream,
    QtmStream,
    SimMocapStream,
    mocap_column_map,
    sample_from_qtm_packet,
    sim_marker_config,
)
from voke.record.recording import RecordReport, count_dropped, record, record_mcap, record_rosbag2
from voke.record.session import (
    SESSION_FORMAT,
    Session,
    SessionError,
    SessionMeta,
    SessionWriter,
    new_session_meta,
    now_iso,
    read_session,
    read_session_meta,
)

__all__ = [
    "MocapCsvWriter",
    "MocapSample",
    "MocapStream",
    "QtmStream",
    "RecordReport",
    "SESSION_FORMAT",
    "SIM_T_MOCAP_BASE_XYZ_RPY",
    "Session",
    "SessionError",
    "SessionMeta",
    "SessionWriter",
    "SimMocapStream",
    "count_dropped",
    "mocap_column_map",
    "new_session_meta",
    "now_iso",
    "read_session",
    "read_session_meta",
    "record",
    "record_mcap",
    "record_rosbag2",
    "sample_from_qtm_packet",
    "sim_marker_config",
]
