"""The collision sensor reader on the twin's pseudo-terminal: contacts, unplug, reconnection."""

from __future__ import annotations

import time

from dvstear.recording.collision_sensor import CollisionSensor, parse_line
from dvstear.sim.collision import SerialCollisionEmitter


def test_parse_line():
    assert parse_line(b"1234,1\r\n") == (1234, True)
    assert parse_line(b"7,0") == (7, False)
    for bad in (b"# dvstear wire-chaser v1", b"", b"12,", b"x,1", b"3,2", b"1,0,1"):
        assert parse_line(bad) is None


def _wait(pred, timeout=30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return False


def test_reads_contacts_and_reconnects_after_unplug():
    state = {"contact": False}
    with SerialCollisionEmitter(lambda: state["contact"]) as emitter:
        sensor = CollisionSensor(lambda: emitter.port, stale_s=0.1, retry_s=0.1).start()
        try:
            assert _wait(lambda: sensor.connected)
            state["contact"] = True
            assert _wait(lambda: any(s.contact for s in sensor.drain()))
            emitter.unplug()
            assert _wait(lambda: not sensor.connected), "an unplugged sensor is reported"
            events = []
            while not sensor.events.empty():
                events.append(sensor.events.get())
            assert "disconnected" in [e[0] for e in events]
            emitter.replug()  # a new device node, as after a USB re-plug
            assert _wait(lambda: sensor.connected, timeout=40.0), "the reader reconnects by itself"
            sensor.drain()
            assert _wait(lambda: len(sensor.drain()) > 0)
        finally:
            sensor.stop()
