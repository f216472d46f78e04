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
