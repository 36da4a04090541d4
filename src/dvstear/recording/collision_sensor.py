"""The wire chaser's collision sensor: a pyserial reader of the Arduino's line protocol.

Protocol (``dvstear.sim.collision``, ``firmware/wire_chaser/wire_chaser.ino``): 115200 baud, an
optional ``# dvstear wire-chaser v1`` banner, then ``<millis>,<contact>`` every 10 ms. The reader
runs in a thread, stamps each line on the session's clock when it arrives, treats silence longer
than ``stale_s`` or an I/O error as a disconnect (reported as a gap), and reopens the port by
itself every ``retry_s`` (a USB sensor that was pulled out and plugged back in).
"""

from __future__ import annotations

import glob
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

log = logging.getLogger(__name__)

__all__ = ["CollisionSample", "CollisionSensor", "parse_line"]


@dataclass(frozen=True)
class CollisionSample:
    stamp_ns: int
    contact: bool
    millis: int


def parse_line(line: bytes) -> tuple[int, bool] | None:
    """``b"1234,1\\r\\n"`` -> (1234, True); None for the banner, noise or a partial line."""
    text = line.decode("ascii", errors="replace").strip()
    if not text or text.startswith("#"):
        return None
    parts = text.split(",")
    if len(parts) != 2 or not parts[0].isdigit() or parts[1] not in ("0", "1"):
        return None
    return int(parts[0]), parts[1] == "1"


class CollisionSensor:
    """Reads the sensor at ``port`` (a path, or a glob like ``/dev/ttyACM*``) in the background."""

    def __init__(
        self,
        port: str | Callable[[], str],
        now_ns: Callable[[], int] = time.monotonic_ns,
        stale_s: float = 0.1,
        retry_s: float = 0.5,
        millis_on_clock: bool = False,
    ) -> None:
        """``millis_on_clock``: the device counts its ``millis`` on the session's clock (the twin's
        emulated Arduino does), so each line is stamped by its own millis rather than by when it
        arrived; a real Arduino's millis start at its reset, and its lines are stamped on arrival."""
        self._port = port
        self.millis_on_clock = millis_on_clock
        self._now = now_ns
        self.stale_ns = int(stale_s * 1e9)
        self.retry_s = retry_s
        self.samples: queue.Queue[CollisionSample] = queue.Queue()
        self.events: queue.Queue[tuple[str, int, str]] = queue.Queue()  # ("disconnected"|"connected", stamp, detail)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.connected = False
        self.last_ns = 0
        #: the Arduino's millis of the last line before a silence (None: no silence pending)
        self._silent_after_millis: int | None = None
        self._last_millis: int | None = None

    def _resolve(self) -> str | None:
        port = self._port() if callable(self._port) else self._port
        if any(c in port for c in "*?["):
            found = sorted(glob.glob(port))
            return found[0] if found else None
        return port

    def start(self) -> CollisionSensor:
        self._thread = threading.Thread(target=self._run, name="collision-sensor", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _set(self, connected: bool, detail: str) -> None:
        if connected != self.connected:
            self.connected = connected
            self.events.put(("connected" if connected else "disconnected", self._now(), detail))
            (log.info if connected else log.warning)(
                "collision sensor %s (%s)", "connected" if connected else "disconnected", detail
            )

    def _run(self) -> None:
        import serial

        while not self._stop.is_set():
            port = self._resolve()
            if port is None:
                self._set(False, "no device")
                time.sleep(self.retry_s)
                continue
            try:
                with serial.Serial(port, 115200, timeout=0.05) as ser:
                    buf = b""
                    # is the device talking? On the wall clock for a device on the session's clock
                    # (a twin faster than real time must not read as silence); holes in its data
                    # are judged on its millis instead
                    alive = time.monotonic_ns if self.millis_on_clock else self._now
                    # an emulator in this process shares its interpreter with a busy twin: allow it
                    # 2 s of wall-clock silence (its real disconnects are I/O errors, seen at once)
                    quiet_ns = max(self.stale_ns, 2_000_000_000) if self.millis_on_clock else self.stale_ns
                    last_line = alive()
                    while not self._stop.is_set():
                        # what has come (at least a byte, waiting up to the timeout): no added latency
                        chunk = ser.read(max(1, min(ser.in_waiting, 1 << 16)))
                        now = self._now()
                        if chunk:
                            buf += chunk
                            *lines, buf = buf.split(b"\n")
                            parsed = [p for p in (parse_line(line) for line in lines) if p is not None]
                            if parsed:
                                first = parsed[0][0]
                                resumed = self._silent_after_millis
                                if (
                                    resumed is not None
                                    and not self.connected
                                    and 0 <= (first - resumed) % 2**32 <= self.stale_ns // 1_000_000
                                ):
                                    # the lines were late, not missing (a busy machine): the Arduino's
                                    # own clock shows no hole, so there was no disconnect to record
                                    self.connected = True
                                    self.events.put(("continuous", now, port))
                                self._silent_after_millis = None
                                self._set(True, port)
                                self._last_millis = parsed[-1][0]
                                # lines arrive in bursts: spread their stamps by the Arduino's own millis
                                newest = parsed[-1][0]
                                for millis, contact in parsed:
                                    if self.millis_on_clock:
                                        # the clock's milliseconds, wrapped at 2**32: the nearest such time
                                        now_ms = now // 1_000_000
                                        ms = now_ms - ((now_ms - millis) % 2**32)
                                        stamp = ms * 1_000_000
                                        if self.last_ns and stamp <= self.last_ns:
                                            continue  # the emulator's heartbeat: a line already read
                                        if self.last_ns and stamp - self.last_ns > self.stale_ns:
                                            self.events.put(("hole", self.last_ns, f"{stamp}"))
                                    else:
                                        stamp = now - max(0, (newest - millis) % 2**32) * 1_000_000
                                    self.samples.put(CollisionSample(stamp, contact, millis))
                                    self.last_ns = max(self.last_ns, stamp)
                                if not self.millis_on_clock:
                                    self.last_ns = now
                                last_line = alive()
                        elif alive() - last_line > quiet_ns:
                            if self.connected:
                                self._silent_after_millis = self._last_millis
                            self._set(False, f"silent for more than {quiet_ns / 1e6:.0f} ms on {port}")
                            if alive() - last_line > 5 * quiet_ns:
                                break  # reopen: the device may have gone
            except (OSError, serial.SerialException) as exc:
                self._silent_after_millis = None  # an I/O error is a real disconnect
                self._set(False, f"{port}: {exc}")
            time.sleep(self.retry_s)

    def drain(self) -> list[CollisionSample]:
        out = []
        while True:
            try:
                out.append(self.samples.get_nowait())
            except queue.Empty:
                return out
