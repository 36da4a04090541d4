"""Ring-wire contact from the geometry, and the Arduino line protocol on a real pseudo-terminal."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
import serial

from dvstear.sim.collision import BANNER, SerialCollisionEmitter, ring_wire_clearance
from dvstear.tasks import load_task


def _ring_on_wire(wc, fraction: float, offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    arc = wc.arc_length_m
    s = fraction * arc[-1]
    p = wc.point_at(fraction)
    t = wc.point_at(min(1.0, (s + 1e-4) / arc[-1])) - wc.point_at(max(0.0, (s - 1e-4) / arc[-1]))
    t /= np.linalg.norm(t)
    x = np.cross(t, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, np.cross(t, x), t])  # ring axis along the wire
    pose[:3, 3] = p + np.asarray(offset)
    return pose


def test_clearance_geometry():
    wc = load_task("wire-chaser").wire_chaser
    centred = ring_wire_clearance(_ring_on_wire(wc, 0.5), wc)
    inner = wc.ring_major_radius_m - wc.ring_minor_radius_m - wc.wire_radius_m
    assert abs(centred - inner) < 5e-5
    touching = ring_wire_clearance(_ring_on_wire(wc, 0.5, (0.0, 0.0, inner + 0.0003)), wc)
    assert touching < 0.0
    assert ring_wire_clearance(_ring_on_wire(wc, 0.3, (0.0, 0.0, 0.02)), wc) > 0.01


def _lines(port: str, n: int, timeout_s: float = 3.0) -> list[str]:
    out = []
    with serial.Serial(port, 115200, timeout=0.2) as ser:
        end = time.monotonic() + timeout_s
        while len(out) < n and time.monotonic() < end:
            line = ser.readline().decode("ascii", errors="replace").strip()
            if line:
                out.append(line)
    return out


def test_emitter_speaks_the_protocol_on_a_pty():
    state = {"contact": False}
    with SerialCollisionEmitter(lambda: state["contact"]) as emitter:
        assert emitter.port.startswith("/dev/pts/")
        lines = _lines(emitter.port, 5)
        data = [ln for ln in lines if not ln.startswith("#")]
        assert data, lines
        millis, contact = (int(v) for v in data[-1].split(","))
        assert contact == 0 and millis >= 0
        state["contact"] = True
        lines = _lines(emitter.port, 5)
        assert [ln for ln in lines if not ln.startswith("#")][-1].endswith(",1")


def test_banner_and_unplug():
    with SerialCollisionEmitter(lambda: False) as emitter:
        port = emitter.port
        with serial.Serial(port, 115200, timeout=0.5) as ser:
            # opening may flush what was sent before (like a real Arduino's reset): the banner or data
            first = ser.readline().decode().strip()
            assert first == BANNER or re.fullmatch(r"\d+,[01]", first), first
            emitter.unplug()
            with pytest.raises((serial.SerialException, OSError)):
                for _ in range(20):
                    if not ser.read(64):
                        raise serial.SerialException("device reports no data after unplug")
        new_port = emitter.replug()
        assert _lines(new_port, 2)
