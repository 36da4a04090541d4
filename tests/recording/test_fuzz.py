"""Damaged recordings, fuzzed (hypothesis, bounded): the reader returns data with every loss
reported, or fails with a one-line RecordingError; never a traceback, a hang or a silent loss.

Mutations of a real recording (several streams, one chunk per half second, chunk CRCs): random
truncations, bit flips, chunk swaps and garbage inserted. For every case that reads, every sample
kept is the one that was written (same stamp, same values), and if any sample is missing the
recording says it is damaged or truncated. ``DVSTEAR_FUZZ_EXAMPLES`` sets the number of cases per
mutation (default 40; the note of issue 14 states a longer run).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dvstear.cli.main import main
from dvstear.recording.reader import Recording, read_recording
from dvstear.recording.writer import RecordingError, RecordingWriter

EXAMPLES = int(os.environ.get("DVSTEAR_FUZZ_EXAMPLES", "40"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,  # never a time assertion: a busy machine is not a failure
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    derandomize=True,  # the same cases on every run: a failure is reproducible
)
PSM_JOINTS = ("yaw", "pitch", "insertion", "roll", "wrist_pitch", "wrist_yaw")


def _write(path: Path, seconds: float = 3.0) -> None:
    w = RecordingWriter(path, ("PSM1",), {"start_ns": 1_000_000_000, "task": {"name": "t"}})
    rng = np.random.default_rng(0)
    for k in range(int(seconds * 100)):
        t = 1_000_000_000 + k * 10_000_000
        T = np.eye(4)
        T[:3, 3] = rng.normal(0.0, 0.01, 3)
        w.write_pose("/PSM1/task_cp", t, T, "task/t")
        w.write_pose("/PSM1/measured_cp", t, T, "ECM")
        w.write_joints("/PSM1/measured_js", t, PSM_JOINTS, rng.normal(0.0, 0.3, 6))
        if k % 50 == 0:
            w.write_bool("/collision", t, bool(k % 100))
    w.close()


class _Original(tuple):
    def __repr__(self) -> str:  # hypothesis prints the arguments of a failing case: not 300 kB of them
        return f"<the original recording, {len(self[0])} bytes>"


@pytest.fixture(scope="module")
def original(tmp_path_factory) -> tuple[bytes, Recording]:
    d = tmp_path_factory.mktemp("fuzz")
    _write(d / "good")
    data = (d / "good" / "good.mcap").read_bytes()
    return _Original((data, read_recording(d / "good")))


def _chunks(data: bytes) -> list[tuple[int, int]]:
    """(offset, size) of each chunk record of a clean file."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        if op == 0x06:
            out.append((pos, 9 + length))
        if op == 0x0F:
            break
        pos += 9 + length
    return out


def _check(mutated: bytes, good: Recording, tmp: Path) -> str:
    f = tmp / "mutated.mcap"
    f.write_bytes(mutated)
    try:
        rec = read_recording(f, warn=False)
    except RecordingError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg, f"not a one-line error: {msg!r}"
        return "error"
    lost = 0
    for topic, stamps in good.stamps.items():
        got = rec.stamps.get(topic, np.zeros(0, dtype=np.int64))
        idx = np.searchsorted(stamps, got)
        assert (idx < len(stamps)).all() and (stamps[np.minimum(idx, len(stamps) - 1)] == got).all(), (
            f"{topic}: a stamp that was never written"
        )
        assert np.all(np.diff(got) >= 0), f"{topic}: out of order"
        if len(got) and topic in good.poses:
            assert np.allclose(rec.poses[topic], good.poses[topic][idx]), f"{topic}: a pose changed"
        if len(got) and topic in good.joints:
            assert np.allclose(rec.joints[topic], good.joints[topic][idx]), f"{topic}: a joint state changed"
        if len(got) and topic in good.values:
            assert np.allclose(rec.values[topic], good.values[topic][idx]), f"{topic}: a value changed"
        lost += len(stamps) - len(got)
    if lost:
        assert rec.damaged or rec.truncated, f"{lost} samples lost without a word"
        assert rec.loss() is not None
    for d in rec.damaged:
        assert d["end_ns"] >= d["start_ns"] and d["reason"]
    return "lossy" if lost else "complete"


@FUZZ
@given(cut=st.floats(0.0, 1.0))
def test_truncated_anywhere(original, tmp_path, cut):
    data, good = original
    outcome = _check(data[: int(cut * len(data))], good, tmp_path)
    if cut < 1.0 and outcome == "complete":
        # every sample is there only if the cut fell after the data (in the summary)
        assert int(cut * len(data)) > _chunks(data)[-1][0]


@FUZZ
@given(flips=st.lists(st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.integers(0, 7)), min_size=1, max_size=32))
def test_bit_flips(original, tmp_path, flips):
    data, good = original
    m = bytearray(data)
    for where, bit in flips:
        m[int(where * len(m))] ^= 1 << bit
    _check(bytes(m), good, tmp_path)


@FUZZ
@given(pair=st.tuples(st.integers(0, 1000), st.integers(0, 1000)))
def test_chunks_swapped(original, tmp_path, pair):
    data, good = original
    chunks = _chunks(data)
    a, b = sorted((chunks[pair[0] % len(chunks)], chunks[pair[1] % len(chunks)]))
    if a == b:
        return
    m = (
        data[: a[0]]
        + data[b[0] : b[0] + b[1]]
        + data[a[0] + a[1] : b[0]]
        + data[a[0] : a[0] + a[1]]
        + data[b[0] + b[1] :]
    )
    # a swap moves data, it loses none
    assert _check(m, good, tmp_path) == "complete"


@FUZZ
@given(where=st.floats(0.0, 1.0), garbage=st.binary(min_size=1, max_size=4096))
def test_garbage_inserted(original, tmp_path, where, garbage):
    data, good = original
    k = int(where * len(data))
    _check(data[:k] + garbage + data[k:], good, tmp_path)


def test_sixteen_flipped_bits_in_the_middle_are_reported_not_hidden(original, tmp_path):
    """The defect of issue 14: 16 bits flipped between 40 % and 60 % of a 3 s recording gave
    ``gaps: 0`` and half-second holes with no word. Now each damaged chunk is named, with its span."""
    data, good = original
    rng = np.random.default_rng(7)
    m = bytearray(data)
    for _ in range(16):
        m[int(rng.integers(int(0.4 * len(m)), int(0.6 * len(m))))] ^= 1 << int(rng.integers(8))
    (tmp_path / "bad.mcap").write_bytes(bytes(m))
    rec = read_recording(tmp_path / "bad.mcap", warn=False)
    assert rec.damaged and not rec.truncated
    assert any("CRC" in d["reason"] for d in rec.damaged)
    held = len(rec.stamps["/PSM1/task_cp"])
    assert held < len(good.stamps["/PSM1/task_cp"])
    damaged_gaps = [g for g in rec.gaps if g["stream"] == "/PSM1/task_cp" and g["reason"].startswith("damaged")]
    # the gaps cover every missing sample
    missing = np.setdiff1d(good.stamps["/PSM1/task_cp"], rec.stamps["/PSM1/task_cp"])
    assert all(any(g["start_ns"] <= t <= g["end_ns"] for g in damaged_gaps) for t in missing)


def test_one_undecodable_message_never_refuses_the_recording(tmp_path):
    w = RecordingWriter(tmp_path / "r", ("PSM1",), {"start_ns": 1})
    for k in range(100):
        w.write_pose("/PSM1/task_cp", 1_000 + k * 10_000_000, np.eye(4), "task/t")
        if k == 50:
            w.write_raw("/PSM1/task_cp", 1_000 + k * 10_000_000 + 5_000_000, b"\x00\x01garbage")
    w.close()
    rec = read_recording(tmp_path / "r", warn=False)
    assert len(rec.stamps["/PSM1/task_cp"]) == 100
    assert len(rec.damaged) == 1 and "cannot be decoded" in rec.damaged[0]["reason"]


def test_info_export_and_repair_say_what_is_missing(original, tmp_path, capsys):
    data, _good = original
    chunks = _chunks(data)
    m = bytearray(data)
    mid = chunks[len(chunks) // 2]
    m[mid[0] + mid[1] // 2] ^= 0x10  # one bit in the payload of the middle chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(m))
    import json

    assert main(["info", str(bad), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert len(doc["damaged"]) == 1 and doc["damaged"][0]["bytes"] == mid[1] and not doc["truncated"]
    assert main(["info", str(bad)]) == 0
    out = capsys.readouterr().out
    assert "DAMAGED" in out and "streams: 0.5" in out
    # repair: a clean recording with the loss as gaps
    assert main(["repair", str(bad), str(tmp_path / "fixed")]) == 0
    assert "damaged part(s) recorded as gaps" in capsys.readouterr().out
    fixed = read_recording(tmp_path / "fixed", warn=False)
    assert not fixed.truncated and not fixed.damaged
    assert fixed.metadata["repaired_from"]["damaged"]
    assert any(g["reason"].startswith("damaged") and g["stream"] == "/PSM1/task_cp" for g in fixed.gaps)
    before = read_recording(bad, warn=False)
    for topic, stamps in before.stamps.items():
        if not topic.startswith("/dvstear/"):
            assert np.array_equal(fixed.stamps[topic], stamps)
    # export of a file cut to 10 %: an error, not "wrote 0 CSV files"
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: chunks[0][0] + chunks[0][1] + 20])
    assert main(["export", "csv", str(cut), "--out", str(tmp_path / "csv")]) == 1
    err = capsys.readouterr().err
    assert "nothing was exported" in err and "truncated" in err


def test_info_gives_no_rate_for_events(tmp_path, capsys):
    """The defect: two camera-pedal taps 1 ns apart were shown as a 1e9 Hz stream."""
    import json

    w = RecordingWriter(tmp_path / "taps", ("PSM1",), {"start_ns": 1})
    for k in range(200):
        w.write_pose("/PSM1/task_cp", 1_000 + k * 10_000_000, np.eye(4), "task/t")
    w.write_joy("/console/camera", 500_000_000, 1)
    w.write_joy("/console/camera", 500_000_001, 0)
    w.close()
    assert main(["info", str(tmp_path / "taps"), "--json"]) == 0
    streams = json.loads(capsys.readouterr().out)["streams"]
    assert streams["/console/camera"]["rate_hz"] is None
    assert abs(streams["/PSM1/task_cp"]["rate_hz"] - 100.0) < 0.1
    assert main(["info", str(tmp_path / "taps")]) == 0
    assert "(events)" in capsys.readouterr().out


def test_metadata_known_at_the_end_is_read_back(tmp_path):
    """A trial's follow score, known only when it ends: written with the metadata at close and read
    back beside what the start wrote (which it never replaces)."""
    w = RecordingWriter(tmp_path / "r", ("PSM1",), {"start_ns": 1, "task": {"name": "t"}})
    for k in range(10):
        w.write_pose("/PSM1/task_cp", 1_000 + k * 10_000_000, np.eye(4), "task/t")
    w.update_metadata(follow_score={"PSM1": {"lag_s": 0.5}}, start_ns=99)
    w.close()
    rec = read_recording(tmp_path / "r", warn=False)
    assert rec.metadata["follow_score"] == {"PSM1": {"lag_s": 0.5}}
    assert rec.metadata["task"] == {"name": "t"} and rec.metadata["start_ns"] == 1
