"""The wire chaser's collision circuit: ring-wire contact from the geometry, and an Arduino on a pty.

**Line protocol** (what ``firmware/wire_chaser/wire_chaser.ino`` prints at 115200 baud, and what
:class:`SerialCollisionEmitter` writes on a pseudo-terminal):

- on start-up (and after a reset) one banner line: ``# dvstear wire-chaser v1``;
- then one line every 10 ms: ``<millis>,<contact>`` where ``millis`` is the Arduino's
  ``millis()`` (milliseconds since its reset, wrapping at 2**32) and ``contact`` is ``1`` while the
  ring touches the wire (the circuit is closed), ``0`` otherwise; lines end with ``\\r\\n``.

A reader must tolerate a partial first line, treat a silence of more than a few periods as a
disconnect, and resynchronise on the next complete line.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from dvstear.tasks.definition import WireChaser

Array = NDArray[np.float64]

__all__ = ["BANNER", "SerialCollisionEmitter", "format_line", "ring_wire_clearance", "ring_wire_contacts"]

BANNER = "# dvstear wire-chaser v1"
PERIOD_S = 0.01
#: what the emulated device holds for a reader that does not read (bytes; about 10 min of lines)
_PENDING_MAX = 1 << 20

_CIRCLE = np.linspace(0.0, 2.0 * np.pi, 96, endpoint=False)


def _segments(wire: WireChaser) -> tuple[Array, Array, Array]:
    """The wire's segments: starts (M, 3), directions (M, 3), squared lengths (M,)."""
    a = wire.wire_points_s[:-1]
    ab = wire.wire_points_s[1:] - a
    return a, ab, np.maximum(np.einsum("jk,jk->j", ab, ab), 1e-18)


def _in_reach(centres: Array, a: Array, ab: Array, ab2: Array, r_major: float) -> NDArray[np.bool_]:
    """(n, M): the segments within reach of each ring (1.5 major radii + 5 mm of its centre): the
    collision sensor asks 100 times a second, and only those can touch."""
    tc = np.clip(np.einsum("njk,jk->nj", centres[:, None, :] - a[None], ab) / ab2, 0.0, 1.0)
    return np.linalg.norm(a[None] + tc[..., None] * ab[None] - centres[:, None, :], axis=2) <= 1.5 * r_major + 0.005


def _surface_gaps(P: Array, a: Array, ab: Array, ab2: Array, wire: WireChaser) -> Array:
    """(n,): the smallest gap between each ring (poses (n, 4, 4)) and the segments given, surface to
    surface: the ring a torus in its xy plane (axis z), the wire a tube along the segments.

    The ring's centre line is drawn as K points ``p_k = o + r (cos u_k x + sin u_k y)`` (``x``, ``y``
    its pose's first two axes), each against every segment ``a + t ab``, ``t`` in [0, 1]. The
    dot products are expanded in ``cos u_k`` and ``sin u_k`` so that the work on the (n, K, M) grid
    is a few multiply-adds instead of 3-vectors (the collision sensor asks 100 times a second).
    """
    r = wire.ring_major_radius_m
    x, y, o = P[:, :3, 0], P[:, :3, 1], P[:, :3, 3]
    w = o[:, None, :] - a[None]  # (n, M, 3): from each segment's start to each ring's centre
    x_ab, y_ab = (x @ ab.T)[:, None], (y @ ab.T)[:, None]  # (n, 1, M)
    x_w, y_w = np.einsum("nj,nmj->nm", x, w)[:, None], np.einsum("nj,nmj->nm", y, w)[:, None]
    w_ab = np.einsum("nmj,mj->nm", w, ab)[:, None]
    w_w = np.einsum("nmj,nmj->nm", w, w)[:, None]
    c, s = (r * np.cos(_CIRCLE))[None, :, None], (r * np.sin(_CIRCLE))[None, :, None]  # (1, K, 1)
    dot = c * x_ab + s * y_ab + w_ab  # (p_k - a) . ab
    t = np.clip(dot / ab2, 0.0, 1.0)
    # |p_k - a - t ab|^2 = |p_k - a|^2 - 2 t (p_k - a).ab + t^2 |ab|^2
    d2 = (r * r + w_w + 2.0 * (c * x_w + s * y_w)) + t * (t * ab2 - 2.0 * dot)
    dist = np.sqrt(np.maximum(d2.min(axis=(1, 2)), 0.0))
    return dist - wire.ring_minor_radius_m - wire.wire_radius_m


def ring_wire_clearance(s_T_ring: Array, wire: WireChaser) -> float:
    """Smallest gap (m) between the ring's surface and the wire's surface; negative when touching.

    The ring is a torus in its xy plane (axis z); the wire a tube along a polyline.
    """
    P = np.asarray(s_T_ring, dtype=np.float64).reshape(1, 4, 4)
    a, ab, ab2 = _segments(wire)
    near = _in_reach(P[:, :3, 3], a, ab, ab2, wire.ring_major_radius_m)[0]
    if near.any():
        a, ab, ab2 = a[near], ab[near], ab2[near]
    return float(_surface_gaps(P, a, ab, ab2, wire)[0])


def ring_wire_contacts(s_T_ring: Array, wire: WireChaser, chunk: int = 64) -> NDArray[np.bool_]:
    """Whether the ring touches the wire (:func:`ring_wire_clearance` <= 0) at each of a stack of ring
    poses (N, 4, 4), computed a chunk of poses at a time (the collision sensor's ticks).

    Each chunk measures against the wire segments within reach of any of its poses' rings (as
    :func:`ring_wire_clearance` filters them per pose): a segment out of reach of a pose is farther
    from that pose's ring than any touching one, so every contact is decided by the same segments
    and the same formula as one pose at a time.
    """
    poses = np.asarray(s_T_ring, dtype=np.float64).reshape(-1, 4, 4)
    out = np.zeros(poses.shape[0], dtype=bool)
    a, ab, ab2 = _segments(wire)
    for start in range(0, poses.shape[0], chunk):
        P = poses[start : start + chunk]
        segs = _in_reach(P[:, :3, 3], a, ab, ab2, wire.ring_major_radius_m).any(axis=0)
        if segs.any():  # (none within reach of any ring of the chunk: no contact)
            out[start : start + chunk] = _surface_gaps(P, a[segs], ab[segs], ab2[segs], wire) <= 0.0
    return out


def format_line(millis: int, contact: bool) -> bytes:
    return f"{millis % 2**32},{1 if contact else 0}\r\n".encode("ascii")


class SerialCollisionEmitter:
    """Emulates the Arduino of the collision circuit on a pseudo-terminal.

    ``contact()`` is called every 10 ms; the lines go to the pty's master side, and
    :attr:`port` (``/dev/pts/N``) is what a serial reader opens, exactly like ``/dev/ttyACM0``.
    ``unplug()`` and ``replug()`` simulate a cable pulled out and put back (the device disappears).

    With ``clock`` (the twin's clock, ns), the Arduino lives in the twin's time: one line per 10 ms
    *of that clock*, ``contact(stamp_ns)`` asked at each of them and ``millis`` counted on it, so a
    twin running faster than real time still gives a 100 Hz ``/collision`` in its own time (written
    in bursts, which the reader spreads by ``millis`` as it does for a real USB serial port).
    ``contact_many(stamps_ns)`` (optional, with ``clock``): the contacts of many ticks at once (the
    twin's geometry is cheaper in batches), the same as ``contact`` asked at each.
    """

    def __init__(
        self,
        contact: Callable[..., bool],
        clock: Callable[[], int] | None = None,
        contact_many: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        self._contact = contact
        self._contact_many = contact_many
        self._clock = clock
        self._next_ns: int | None = None
        self._last_line = b""
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._master = -1
        self._slave = -1
        self.port = ""
        self._open_pty()

    def _open_pty(self) -> None:
        import tty

        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._pending = b""
        self.port = os.ttyname(slave)
        self._t0 = time.monotonic()
        self._banner_due = True

    def start(self) -> SerialCollisionEmitter:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="collision-emitter", daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                if self._master >= 0:
                    if self._banner_due:
                        self._pending += (BANNER + "\r\n").encode("ascii")
                        self._banner_due = False
                    if self._clock is None:
                        millis = int((time.monotonic() - self._t0) * 1000.0)
                        self._pending += format_line(millis, bool(self._contact()))
                    else:
                        self._pending += self._ticks_up_to(int(self._clock()))
                    self._flush()
            next_t += PERIOD_S
            if self.behind_ns > PERIOD_S * 1e9:
                next_t = time.monotonic()  # the twin ran ahead: catch up at once
                time.sleep(0.0005)
            else:
                # the next 10 ms, or sooner when the twin's clock moved on (:meth:`poke`)
                self._wake.wait(max(0.0, next_t - time.monotonic()))
                self._wake.clear()

    def poke(self) -> None:
        """The twin's clock moved on: emit its ticks now rather than at the next 10 ms of wall time."""
        self._wake.set()

    def _ticks_up_to(self, now: int) -> bytes:
        """The lines of every 10 ms tick of the twin's clock up to ``now``, none skipped.

        A twin ahead of this thread (it shares the interpreter with the twin) is caught up a few
        hundred ticks at a time; the session waits for the sensor (``behind_ns``) rather than
        letting samples be lost, as the twin's time is simulated."""
        if self._next_ns is None:
            self._next_ns = now
        data = b""
        ticks = 0
        period = int(PERIOD_S * 1e9)
        if self._contact_many is not None and self._next_ns <= now:
            stamps = self._next_ns + period * np.arange(min(200, (now - self._next_ns) // period + 1), dtype=np.int64)
            for stamp, hit in zip(stamps.tolist(), self._contact_many(stamps).tolist(), strict=True):
                self._last_line = format_line(stamp // 1_000_000, bool(hit))
                data += self._last_line
            self._next_ns += period * len(stamps)
            ticks = len(stamps)
        while self._next_ns <= now and ticks < 200:
            self._last_line = format_line(self._next_ns // 1_000_000, bool(self._contact(self._next_ns)))
            data += self._last_line
            self._next_ns += period
            ticks += 1
        if not ticks:
            # the twin's clock stands still (it waits for something): the last line again, so a
            # reader opened now still hears the device (the same sample: the same millis, the same
            # stamp, recorded once)
            data += self._last_line
        return data

    def _flush(self) -> None:
        """Write what the pty takes now (never blocking while holding the lock).

        A USB serial device is flow-controlled: what the host has not read waits in the device
        (an Arduino's ``Serial.write`` blocks). The emulator keeps it likewise, up to
        :data:`_PENDING_MAX` bytes; beyond that (nobody has read for minutes) the oldest are
        dropped, as a full buffer would."""
        if len(self._pending) > _PENDING_MAX:
            cut = self._pending.find(b"\n", len(self._pending) - _PENDING_MAX)
            self._pending = self._pending[cut + 1 :] if cut >= 0 else b""
        while self._pending:
            try:
                n = os.write(self._master, self._pending)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._pending = b""  # the port is gone
                return
            self._pending = self._pending[n:]

    @property
    def behind_ns(self) -> int:
        """How far the emitted lines trail the twin's clock (0 without a clock)."""
        if self._clock is None or self._next_ns is None:
            return 0
        return max(0, int(self._clock()) - self._next_ns)

    def unplug(self) -> None:
        """The cable is pulled: the device node goes away and readers see an I/O error."""
        with self._lock:
            for fd in (self._master, self._slave):
                if fd >= 0:
                    os.close(fd)
            self._master = self._slave = -1

    def replug(self) -> str:
        """The cable is back (as a new device node, like a USB re-enumeration). Returns the port."""
        with self._lock:
            if self._master < 0:
                self._open_pty()
        return self.port

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self.unplug()

    def __enter__(self) -> SerialCollisionEmitter:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
