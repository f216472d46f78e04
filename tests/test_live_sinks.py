"""Sinks: message format over real sockets (UDP, ZeroMQ), the CSV recorder, the viser view."""

from __future__ import annotations

import csv
import json
import socket

import numpy as np
import pytest

from voke.live.pipeline import Estimate
from voke.live.sinks import (
    CsvSink,
    UdpSink,
    ZmqSink,
    csv_header,
    estimate_message,
    open_sink,
)
from voke.sources import GroundTruth


def _estimate(seq: int = 7, pcc: bool = True, truth: bool = True) -> Estimate:
    keypoints = np.array([[0.01, -0.02, 0.10], [0.03, -0.01, 0.21]])
    return Estimate(
        seq=seq,
        t_capture_s=1_765_000_000.125,
        t_estimate_s=1_765_000_000.130,
        keypoints=keypoints + seq * 1e-3,
        pcc=np.array([[4.5, 0.3], [2.0, -1.2]]) if pcc else None,
        stage_ms={"capture": 1.0, "preprocess": 2.0, "inference": 3.0, "queued": 0.5},
        truth=GroundTruth(keypoints=keypoints) if truth else None,
        index=seq,
        time_s=seq / 30,
    )


def test_message_fields():
    msg = estimate_message(_estimate())
    assert set(msg) == {"seq", "t_capture", "t_estimate", "keypoints", "pcc"}
    assert msg["seq"] == 7 and msg["t_capture"] == 1_765_000_000.125
    assert msg["keypoints"][1] == pytest.approx([0.037, -0.003, 0.217])
    assert msg["pcc"] == [[4.5, 0.3], [2.0, -1.2]]
    assert "pcc" not in estimate_message(_estimate(pcc=False))


def test_udp_datagrams_carry_one_json_object_each():
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(2.0)
    sink = open_sink(f"udp://127.0.0.1:{receiver.getsockname()[1]}")
    assert isinstance(sink, UdpSink)
    for seq in range(3):
        sink.send(_estimate(seq))
    messages = [json.loads(receiver.recv(65536)) for _ in range(3)]
    sink.close()
    receiver.close()
    assert [m["seq"] for m in messages] == [0, 1, 2]
    assert messages[2]["keypoints"][0] == pytest.approx([0.012, -0.018, 0.102])
    assert messages[0]["t_estimate"] - messages[0]["t_capture"] == pytest.approx(0.005, abs=1e-6)


def test_udp_without_receiver_never_blocks():
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nobody listens on this port now
    sink = UdpSink("127.0.0.1", port)
    for seq in range(2000):
        sink.send(_estimate(seq))
    assert sink.sent + sink.dropped == 2000
    sink.close()


def test_zmq_pub_messages_and_a_subscriber_that_reads_nothing():
    import zmq

    sink = open_sink("zmq://127.0.0.1:0")
    assert isinstance(sink, ZmqSink)
    context = zmq.Context.instance()
    sub = context.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.setsockopt(zmq.RCVTIMEO, 100)
    sub.connect(sink.endpoint)
    message = None
    for seq in range(100):  # PUB drops messages until the subscription has arrived
        sink.send(_estimate(seq))
        try:
            message = json.loads(sub.recv())
            break
        except zmq.Again:
            continue
    assert message is not None and set(message) >= {"seq", "t_capture", "keypoints"}
    assert message["pcc"][0] == [4.5, 0.3]
    idle = context.socket(zmq.SUB)  # connected, subscribed, never reads
    idle.setsockopt(zmq.SUBSCRIBE, b"")
    idle.connect(sink.endpoint)
    for seq in range(20_000):
        sink.send(_estimate(seq))  # returns every time: PUB drops beyond the high-water mark
    assert sink.sent + sink.dropped >= 20_000
    for s in (sub, idle):
        s.close(linger=0)
    sink.close()


def test_csv_recorder(tmp_path):
    path = tmp_path / "out.csv"
    sink = open_sink(f"csv:{path}", keypoint_names=["mid", "tip"])
    assert isinstance(sink, CsvSink)
    for seq in range(3):
        sink.send(_estimate(seq))
    assert not path.exists()  # only a finished recording appears under the name
    sink.close()
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == csv_header(["mid", "tip"], 2, with_truth=True)
    assert len(rows) == 3 and rows[2]["seq"] == "2"
    assert float(rows[2]["tip_z"]) == pytest.approx(0.212)
    assert float(rows[2]["s2_phi"]) == pytest.approx(-1.2)
    assert float(rows[2]["latency_ms"]) == pytest.approx(5.0, abs=1e-3)
    assert float(rows[2]["error_tip_mm"]) == pytest.approx(np.sqrt(3) * 2.0, rel=1e-6)
    with pytest.raises(FileExistsError, match="exists"):
        CsvSink(path)


def test_csv_without_truth_or_pcc(tmp_path):
    sink = CsvSink(tmp_path / "plain.csv")
    sink.send(_estimate(pcc=False, truth=False))
    sink.close()
    header = (tmp_path / "plain.csv").read_text().splitlines()[0].split(",")
    assert header == csv_header(["p1", "p2"])


def test_bad_sink_specs():
    with pytest.raises(ValueError, match="unknown sink 'tcp://x:1'"):
        open_sink("tcp://x:1")
    with pytest.raises(ValueError, match="expected HOST:PORT"):
        open_sink("udp://localhost")


# -- the table of kinds, the partial writer, the checks before a session starts ---------------


def test_help_and_errors_come_from_the_table():
    from voke.live.sinks import SINKS, sink_help

    assert set(SINKS) >= {"udp", "zmq", "csv", "mcap", "mcap+images"}
    text = sink_help()
    for kind in SINKS.values():
        assert f"{kind.usage} ({kind.help})" in text
    with pytest.raises(ValueError) as err:
        open_sink("rosbag:x")
    assert all(kind.usage in str(err.value) for kind in SINKS.values())


def test_a_new_sink_is_one_line_in_the_table(monkeypatch, tmp_path):
    from voke.live.sinks import SINKS, SinkKind, check_sink_targets, sink_help

    made = []

    def open_list(spec, target, options):
        made.append((spec, target, options.keypoint_names))
        return CsvSink(target, options.keypoint_names, overwrite=options.overwrite)

    monkeypatch.setitem(SINKS, "list", SinkKind("list:PATH", "a test recorder", open_list, True))
    assert "list:PATH (a test recorder)" in sink_help()
    path = tmp_path / "l.csv"
    check_sink_targets([f"list:{path}"], overwrite=False)
    sink = open_sink(f"list:{path}", ["a", "b"])
    assert made == [(f"list:{path}", str(path), ["a", "b"])]
    sink.send(_estimate())
    sink.close()
    assert path.read_text().startswith("seq,")
    with pytest.raises(ValueError, match="the same target"):  # the table's file flag is used
        check_sink_targets([f"list:{path}", f"csv:{path}"], overwrite=True)


def test_the_tables_import_nothing_heavy():
    """``sink_help()`` and ``source_help()`` build the command line's help texts: importing them
    loads neither OpenCV, torch, MuJoCo, numba nor scipy."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from voke.live.sinks import sink_help\n"
        "from voke.sources import source_help\n"
        "assert 'csv:PATH' in sink_help() and 'uvc:0,1' in source_help()\n"
        "heavy = ('torch', 'cv2', 'mujoco', 'numba', 'scipy', 'zmq', 'mcap')\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_partial_file_commit_discard_and_a_failed_finish(tmp_path):
    from voke.live.sinks import PartialFile

    kept = PartialFile(tmp_path / "a.bin", binary=True)
    kept.file.write(b"data")
    assert not (tmp_path / "a.bin").exists() and kept.partial.name == ".a.bin.partial"
    kept.commit()
    kept.commit()  # again: nothing
    assert (tmp_path / "a.bin").read_bytes() == b"data" and not kept.partial.exists()

    dropped = PartialFile(tmp_path / "b.txt")
    dropped.file.write("x")
    dropped.discard()
    assert not dropped.partial.exists() and not (tmp_path / "b.txt").exists()

    failed = PartialFile(tmp_path / "c.txt")
    failed.file.write("recorded rows")

    def finish():
        raise RuntimeError("no space left")

    with pytest.raises(OSError, match=r"no space left.*kept in .*\.c\.txt\.partial"):
        failed.commit(finish)
    assert failed.partial.read_text() == "recorded rows"  # nothing recorded is lost
    assert not (tmp_path / "c.txt").exists()


def test_bad_targets_are_refused_before_anything_is_written(tmp_path):
    from voke.live.sinks import check_sink_targets

    folder = tmp_path / "out"
    folder.mkdir()
    csv_file = tmp_path / "r.csv"
    cases = {
        f"csv:{folder}": (IsADirectoryError, "is a folder"),
        f"mcap:{tmp_path / 'missing' / 'r.mcap'}": (FileNotFoundError, "does not exist"),
    }
    for spec, (error, text) in cases.items():
        for overwrite in (False, True):
            with pytest.raises(error, match=text) as err:
                check_sink_targets([spec], overwrite)
            assert str(err.value).startswith(f"--sink {spec}: ")
            with pytest.raises(error, match=text):
                open_sink(spec, overwrite=overwrite)
    same = [
        [f"csv:{csv_file}", f"csv:{csv_file}"],
        [f"csv:{csv_file}", f"mcap:{tmp_path / '.' / 'r.csv'}"],  # one file, two spellings
        ["udp://127.0.0.1:9", "udp://127.0.0.1:9"],
    ]
    for specs in same:
        with pytest.raises(ValueError, match=r"--sink .*: the same target as --sink"):
            check_sink_targets(specs, overwrite=True)
    check_sink_targets([f"csv:{csv_file}", f"mcap:{tmp_path / 'r.mcap'}"], overwrite=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # nothing written


def test_overwrite_replaces_only_a_recording_of_its_kind(tmp_path):
    from voke.live.sinks import check_sink_targets

    other = tmp_path / "notes.csv"
    other.write_text("my notes\n")
    with pytest.raises(FileExistsError, match="exists"):
        check_sink_targets([f"csv:{other}"], overwrite=False)
    with pytest.raises(ValueError, match="not a recording of this kind"):
        check_sink_targets([f"csv:{other}"], overwrite=True)
    with pytest.raises(ValueError, match="not a recording of this kind"):
        CsvSink(other, overwrite=True)
    assert other.read_text() == "my notes\n"
    old = tmp_path / "old.csv"
    sink = CsvSink(old)
    sink.send(_estimate())
    sink.close()
    replaced = CsvSink(old, overwrite=True)  # an earlier recording may be replaced
    replaced.send(_estimate(seq=9))
    replaced.close()
    assert old.read_text().splitlines()[1].startswith("9,")


def test_a_partial_left_by_a_killed_run_is_never_replaced_silently(tmp_path):
    path = tmp_path / "r.csv"
    (tmp_path / ".r.csv.partial").write_text("seq,t_capture\n1,2\n")
    with pytest.raises(FileExistsError, match=r"\.r\.csv\.partial is the unfinished recording"):
        open_sink(f"csv:{path}")
    assert (tmp_path / ".r.csv.partial").read_text() == "seq,t_capture\n1,2\n"


def test_a_sink_is_never_closed_in_the_middle_of_a_send():
    """The worker's wait for its queue runs out while the sink is still sending: ``close``
    waits for that send to finish (an MCAP footer is never written into a half message), and
    what is still queued is dropped."""
    import threading
    import time

    from voke.live.pipeline import SinkWorker

    class Slow:
        name = "slow"

        def __init__(self):
            self.sending = threading.Event()
            self.log = []

        def send(self, estimate):
            self.sending.set()
            self.log.append(("start", estimate.seq))
            time.sleep(0.3)
            self.log.append(("end", estimate.seq))

        def close(self):
            self.log.append(("close", None))

    sink = Slow()
    worker = SinkWorker(sink, queue_size=10)
    for seq in range(5):
        worker.put(_estimate(seq))
    assert sink.sending.wait(5)
    worker.close(timeout_s=0.05)  # far shorter than one send
    events = [event for event, _ in sink.log]
    assert events[-1] == "close" and events[-2] == "end"
    assert events.count("start") == events.count("end") < 5  # the rest was dropped
    time.sleep(0.4)
    assert sink.log[-1] == ("close", None)  # nothing was sent after the close
