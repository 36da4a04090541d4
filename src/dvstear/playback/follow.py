"""Live follow scoring: how closely the novice's instruments follow the ghosts, in the task frame.

During a playback every live PSM sample is put in the task frame by the session's own eq. 1
(:class:`~dvstear.chain.LiveChain`: the same chain as a recording) and its jaw tip compared with the
ghost's jaw tip. A novice follows *behind* the ghost: at video time ``t`` the ghost shows recording
time ``r(t)`` (the playback clock, with its speed, pauses and seeks), and the novice is where the
ghost was some time ``lag`` before. Comparing with ``g(r(t))`` would score the lag as distance (at
the wire chaser's speed, 1 s of lag is 10-20 mm), so the lag is estimated and taken out:

    lag*  = argmin over lag in [0, max_lag] of  median_i | p_i - g(r_i - lag) |      (0.05 s steps)
    error = | p_i - g(r_i - lag*) |       (mm; its mean, median and p95 are the score)

over the last :attr:`FollowScorer.window_s` for the on-screen cue and over the whole trial for the
score. The raw distance at zero lag is reported beside it; ``lag`` is in recording seconds (wall
seconds times the playback speed). The ghost's tip is the recording's own, whichever ghost is
drawn: the ``rcm`` ghost holds the same tip position.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dvstear.chain import TaskCalibration
from dvstear.playback.trajectory import GhostTrajectory

Array = NDArray[np.float64]

__all__ = ["CUE_MM", "FollowCue", "FollowScorer", "draw_cues"]

#: cue colours: within the first bound green, then amber, red beyond the second (mm)
CUE_MM = (3.0, 8.0)
#: a ghost slower than this on average (m/s) over the samples says nothing about the lag
STILL_MPS = 0.002


@dataclass(frozen=True)
class FollowCue:
    psm: str
    distance_mm: float
    lag_s: float | None  # None: the ghost stood still (no lag to find)

    @property
    def level(self) -> str:
        return "good" if self.distance_mm <= CUE_MM[0] else "fair" if self.distance_mm <= CUE_MM[1] else "off"


class FollowScorer:
    """Scores the live tool tips of ``psms`` against ``trajectory``'s ghosts (see the module docstring)."""

    def __init__(
        self,
        trajectory: GhostTrajectory,
        calibration: TaskCalibration,
        psms: tuple[str, ...],
        max_lag_s: float = 3.0,
        lag_step_s: float = 0.05,
        rate_hz: float = 20.0,
        window_s: float = 6.0,
        grid_hz: float = 50.0,
    ) -> None:
        self.psms = tuple(p for p in psms if p in trajectory.tracks)
        self.chain = calibration.live()
        self.lags_ns = np.arange(0.0, max_lag_s + 1e-9, lag_step_s) * 1e9
        self.min_dt_ns = int(1e9 / rate_hz)
        self.window_ns = int(window_s * 1e9)
        self._grid: dict[str, tuple[Array, Array]] = {}
        self.tip_psm: dict[str, Array] = {}
        step = int(1e9 / grid_hz)
        for psm in self.psms:
            tr = trajectory.tracks[psm]
            geo = tr.geometry
            self.tip_psm[psm] = np.append(geo.jaw_tip_psm, 1.0)
            st = np.arange(tr.poses.start_ns, tr.poses.end_ns, step, dtype=np.int64)
            tips = (tr.poses.at(st) @ self.tip_psm[psm])[:, :3]
            ok = np.array([trajectory.valid(psm, int(t)) for t in st])
            tips[~ok] = np.nan  # a gap of the recording: nothing to follow there
            self._grid[psm] = (st.astype(np.float64), tips)
        #: per PSM: (video stamp, recording time, live tip in the task frame)
        self.samples: dict[str, list[tuple[int, int, Array]]] = {p: [] for p in self.psms}
        self._recent: dict[str, deque[tuple[int, int, Array]]] = {p: deque() for p in self.psms}
        self._lag: dict[str, float | None] = {}
        self._lag_at: dict[str, int] = {}

    def ghost_tip(self, psm: str, rec_ns: Any) -> Array:
        """The ghost's jaw tip (task frame, m) at recording time(s) ``rec_ns``; NaN outside or in a gap."""
        st, tips = self._grid[psm]
        r = np.atleast_1d(np.asarray(rec_ns, dtype=np.float64))
        out = np.stack([np.interp(r, st, tips[:, k], left=np.nan, right=np.nan) for k in range(3)], axis=-1)
        return out

    def due(self, psm: str, stamp_ns: int) -> bool:
        """Whether a sample of ``psm`` at ``stamp_ns`` would be scored (at most ``rate_hz``)."""
        recent = self._recent.get(psm)
        return recent is not None and (not recent or stamp_ns - recent[-1][0] >= self.min_dt_ns)

    def add(self, psm: str, stamp_ns: int, rec_ns: int, cart_T_ecm: Array, measured_cp: Any, joints: Any) -> None:
        """One live sample of ``psm`` taken at ``stamp_ns`` while the ghost showed ``rec_ns``."""
        if psm not in self._grid:
            return
        if not self.due(psm, stamp_ns):
            self.chain.track(psm, joints)  # every sample keeps the backlash state
            return
        pose = self.chain.s_T_psm(psm, cart_T_ecm, measured_cp, joints)
        if pose is None or not np.isfinite(pose).all():
            return
        recent = self._recent[psm]
        row = (int(stamp_ns), int(rec_ns), (pose @ self.tip_psm[psm])[:3])
        self.samples[psm].append(row)
        recent.append(row)
        while recent and stamp_ns - recent[0][0] > self.window_ns:
            recent.popleft()

    def _fit(self, psm: str, rows: Any) -> tuple[float | None, Array, Array] | None:
        """(lag s, distances at that lag mm, distances at zero lag mm) over ``rows``; the lag is None
        (and taken as 0) where the ghost hardly moved: any lag fits a ghost that stands still."""
        if len(rows) < 5:
            return None
        rec = np.array([r for _, r, _ in rows], dtype=np.float64)
        p = np.stack([t for _, _, t in rows])
        g = self.ghost_tip(psm, rec[None, :] - self.lags_ns[:, None])  # (lags, N, 3)
        d = np.linalg.norm(g - p[None], axis=-1) * 1e3
        # where the ghost stands still any lag fits: weigh each sample by the ghost's speed there
        speed = np.linalg.norm(self.ghost_tip(psm, rec + 1e8) - self.ghost_tip(psm, rec - 1e8), axis=-1) / 0.2
        w = np.where(np.isfinite(speed), speed, 0.0)
        ok = np.isfinite(d)
        wd = np.where(ok, d**2 * w[None], 0.0).sum(axis=1)
        ws = np.where(ok, w[None], 0.0).sum(axis=1)
        cost = np.where(ws > 0, wd / np.maximum(ws, 1e-300), np.inf)
        if not np.isfinite(w).any() or float(np.mean(w)) < STILL_MPS:
            k, lag = 0, None
        else:
            k = int(np.argmin(cost))
            lag = float(self.lags_ns[k] * 1e-9)
        at = d[k][np.isfinite(d[k])]
        zero = d[0][np.isfinite(d[0])]
        if at.size == 0:
            return None
        return lag, at, zero

    def cue(self, psm: str) -> FollowCue | None:
        """The latest sample's distance at the lag of the last few seconds (the lag refitted each 0.5 s)."""
        recent = self._recent.get(psm)
        if not recent:
            return None
        last = recent[-1]
        if psm not in self._lag or last[0] - self._lag_at.get(psm, 0) > 500_000_000:
            fit = self._fit(psm, recent)
            if fit is None:
                return None
            self._lag[psm], self._lag_at[psm] = fit[0], last[0]
        lag = self._lag[psm]
        g = self.ghost_tip(psm, last[1] - (lag or 0.0) * 1e9)[0]
        if not np.isfinite(g).all():
            return None
        return FollowCue(psm, float(np.linalg.norm(g - last[2]) * 1e3), lag)

    def summary(self) -> dict[str, Any]:
        """The trial's score per PSM: ``{psm: {error_mm: {mean, median, p95}, lag_s, error_at_zero_lag_mm,
        samples}}``."""
        out: dict[str, Any] = {}
        for psm in self.psms:
            fit = self._fit(psm, self.samples[psm])
            if fit is None:
                continue
            lag, at, zero = fit
            out[psm] = {
                "error_mm": {
                    "mean": float(at.mean()),
                    "median": float(np.median(at)),
                    "p95": float(np.percentile(at, 95)),
                },
                "lag_s": lag,
                "error_at_zero_lag_mm": float(zero.mean()) if zero.size else float("nan"),
                "samples": int(at.size),
            }
        return out


_CUE_RGB = {"good": (60, 200, 80), "fair": (255, 190, 0), "off": (230, 40, 40)}


def draw_cues(images: Any, cues: list[FollowCue]) -> None:
    """The follow cue in the bottom-left corner of both eyes (clear of the view's labels), in place:
    per PSM its distance from the ghost (lag taken out) on a colour that says how close (:data:`CUE_MM`)."""
    import cv2

    if not cues:
        return
    for img in images:
        h = img.shape[0]
        scale = max(0.45, h / 1080.0)
        line = int(56 * scale)
        y = h - int(20 * scale) - line * (len(cues) - 1)
        for c in cues:
            text = f"{c.psm} {c.distance_mm:4.1f} mm " + ("(still)" if c.lag_s is None else f"(lag {c.lag_s:.1f} s)")
            (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 2)
            x0, y0 = int(12 * scale), y - th - int(8 * scale)
            cv2.rectangle(img, (x0, y0), (x0 + tw + int(16 * scale), y + int(8 * scale)), _CUE_RGB[c.level], -1)
            cv2.putText(img, text, (x0 + int(8 * scale), y), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 2)
            y += line
