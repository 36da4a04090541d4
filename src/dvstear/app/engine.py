"""The operator app's engine: the console's work, on one thread of its own, with no Qt in it.

The engine owns the sources (the twin, ROS 1 or ROS 2, opened with the same factory as every
command), reads the video itself and fans the robot stream out (:class:`~dvstear.study.runner.RobotTee`)
to what runs at the same time: the live view's status, a playback, a recording, a calibration
step, a study trial. Each of these is an :class:`Activity` built only on the library's workflows
(:class:`~dvstear.playback.session.PlaybackSession`, :class:`~dvstear.recording.session.RecordingSession`,
:mod:`dvstear.calibration.workflow`, :class:`~dvstear.study.runner.Trial`), stepped by the engine's
loop: per loop the commands the UI queued, the robot's messages, one video frame through the
activities (the ghosts composited, overlays drawn), the outputs (console windows, ROS images,
GStreamer), and a :class:`Snapshot` the UI picks up. Every GL context (the twin's renderer, the
compositor) lives on this thread. Fits that take seconds run on a worker thread beside it, so the
video keeps coming; on a manual clock (the twin stepped as fast as it goes, no one at the console)
simulated time stands still while an activity waits on its fit, rather than racing on and rendering
frames nobody is there to see (:meth:`Activity.waiting_on`).

The UI never waits on the engine: it queues commands (:meth:`Engine.call`) and polls
:meth:`Engine.snapshot` and :meth:`Engine.events`.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import logging
import queue
import threading
import time
from collections import defaultdict, deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from dvstear.app.status import ActivitiesStatus, EngineStatus
from dvstear.backends import SourceConfig, Sources, open_sources
from dvstear.calibration.rig import Rig
from dvstear.errors import DvstearError
from dvstear.sources.base import ArmState, ButtonEvent, FrameSink, RobotMessage, StereoFrame

log = logging.getLogger(__name__)

U8 = NDArray[np.uint8]
Images = tuple[U8, U8]

__all__ = ["Activity", "Engine", "EngineEvent", "GhostLayerOutput", "Snapshot"]

#: a stream silent this long is shown stale (robot 100 Hz or more; video 15-30 Hz)
STALE_ROBOT_S = 0.2
STALE_VIDEO_S = 0.5


@dataclass(frozen=True)
class EngineEvent:
    """What the UI lists: ``kind`` (``info``, ``warning``, ``error``, ``gap``, ``recording``, ``verdict``...)."""

    kind: str
    message: str
    data: dict[str, Any] = field(default_factory=dict)
    wall: float = field(default_factory=time.time)


@dataclass(frozen=True)
class Snapshot:
    """The latest frame as shown (both eyes, the UI's to keep) and the state of everything."""

    seq: int
    stamp_ns: int
    left: U8
    right: U8
    status: EngineStatus


class Activity:
    """Something the engine steps: it reads its own branch of the robot stream in :meth:`tick` and may
    draw on each frame in :meth:`on_frame`. :attr:`finished` ends it (the engine then closes it)."""

    slot = "activity"
    #: the order activities draw on a frame (the playback's ghosts first)
    order = 10
    finished = False

    def start(self, engine: Engine) -> None:
        """Called on the engine thread when the activity is added."""

    def tick(self, engine: Engine) -> None:
        """Robot-driven work (no blocking beyond a few ms)."""

    def on_frame(self, engine: Engine, frame: StereoFrame, images: Images) -> Images:
        return images

    def waiting_on(self) -> concurrent.futures.Future[Any] | None:
        """A computation off the engine thread that the activity waits for before it goes on (a fit),
        or None. On a manual clock the engine holds simulated time still until it is done."""
        return None

    def status(self) -> Mapping[str, Any]:
        """What the screens show of it (a typed dictionary of :mod:`dvstear.app.status`)."""
        return {}

    def close(self, engine: Engine) -> None:
        """Called on the engine thread once, when it finishes or is removed (also at the app's exit)."""


class _RateMeter:
    """Per stream over the last second of stamps: the rate, the latency (stamp to arrival here), and the
    age of the newest sample."""

    def __init__(self) -> None:
        self.stamps: dict[str, deque[tuple[int, int]]] = defaultdict(lambda: deque(maxlen=512))

    def note(self, stream: str, stamp_ns: int, arrival_ns: int) -> None:
        s = self.stamps[stream]
        if not s or stamp_ns > s[-1][0]:
            s.append((stamp_ns, arrival_ns))

    def summary(self, now_ns: int, stale_s: Callable[[str], float]) -> dict[str, dict[str, Any]]:
        out = {}
        for name, s in sorted(self.stamps.items()):
            if not s:
                continue
            newest = s[-1][0]
            recent = [(t, a) for t, a in s if t >= newest - 1_000_000_000]
            span = (recent[-1][0] - recent[0][0]) * 1e-9
            rate = (len(recent) - 1) / span if len(recent) > 1 and span > 0 else 0.0
            age = max(0.0, (now_ns - newest) * 1e-9)
            latency = float(np.median([a - t for t, a in recent])) * 1e-6
            out[name] = {"rate_hz": rate, "age_ms": age * 1e3, "latency_ms": latency, "stale": age > stale_s(name)}
        return out


class Engine:
    """The console's sources and everything that runs on them (see the module's docstring).

    ``kind`` and ``config``: the sources (:func:`~dvstear.backends.open_sources`). ``rig``:
    the calibration folder (registrations use it); ``oracle``: without a rig on the twin, its true
    calibration (said wherever it is used). ``study``: a study folder (the study screen).
    """

    def __init__(
        self,
        kind: str,
        config: SourceConfig,
        rig: Rig | None = None,
        oracle: bool = False,
        study: Path | None = None,
    ) -> None:
        if rig is None and not oracle:
            log.info("no rig: registration, recording and playback need one (or the twin's oracle)")
        if oracle and kind != "sim":
            raise DvstearError("the oracle calibration is the twin's truth: only with the sim source")
        self.kind, self.config, self.rig, self.oracle = kind, config, rig, oracle
        self._base_config = config  # what a reopened twin starts from (each script replaces the last)
        self.study_path = study
        self.sources: Sources | None = None
        self.tee: Any = None
        self._status_branch: Any = None
        self.activities: dict[str, Activity] = {}
        self.outputs: dict[str, FrameSink] = {}
        #: what is on screen besides the frames: markers found at the registration, the next fiducial...
        self.registration: Any = None  # SessionRegistration, or the oracle's calibration
        self.registration_oracle = False
        self._commands: queue.Queue[tuple[Callable[[], Any], concurrent.futures.Future[Any]]] = queue.Queue()
        self._events: queue.Queue[EngineEvent] = queue.Queue()
        self._snapshot: Snapshot | None = None
        self._status: EngineStatus | None = None
        self._status_at = 0.0
        self._seq = 0
        self._rates = _RateMeter()
        self._latest: dict[str, ArmState] = {}
        self._buttons: dict[str, int] = {}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._opened = threading.Event()
        self.open_error: BaseException | None = None
        self.workers = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="dvstear-fit")
        self.loop_s: deque[float] = deque(maxlen=120)
        self.frames = 0
        self.video_override: Any = None  # a calibration's own video (the twin's board)

    # --- the UI's side ----------------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="dvstear-engine", daemon=True)
        self._thread.start()

    def wait_open(self, timeout_s: float = 60.0) -> bool:
        """True once the sources are open (False on a timeout; :attr:`open_error` says why it failed)."""
        return self._opened.wait(timeout_s) and self.open_error is None

    def call(self, fn: Callable[[], Any]) -> concurrent.futures.Future[Any]:
        """Run ``fn`` on the engine thread (between frames); its future."""
        fut: concurrent.futures.Future[Any] = concurrent.futures.Future()
        self._commands.put((fn, fut))
        return fut

    def snapshot(self) -> Snapshot | None:
        return self._snapshot

    def events(self) -> list[EngineEvent]:
        out = []
        while True:
            try:
                out.append(self._events.get_nowait())
            except queue.Empty:
                return out

    def emit(self, kind: str, message: str, **data: Any) -> None:
        (log.warning if kind in ("warning", "error") else log.info)("%s", message)
        self._events.put(EngineEvent(kind, message, data))

    def stop(self, timeout_s: float = 30.0) -> None:
        """Close every activity (a recording is closed cleanly: complete on disk), then the sources."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("the engine did not stop within %.0f s", timeout_s)
        self.workers.shutdown(wait=False, cancel_futures=True)

    # --- on the engine thread ---------------------------------------------------------------------

    @property
    def now_ns(self) -> int:
        assert self.sources is not None
        return self.sources.robot.clock.now_ns()

    @property
    def video(self) -> Any:
        assert self.sources is not None
        return self.video_override or self.sources.require_video()

    def branch_sources(self) -> Sources:
        """The sources with a robot branch of their own (every message; drop it with :meth:`drop_branch`)."""
        assert self.sources is not None
        return dataclasses.replace(self.sources, robot=self.tee.branch(), video=self.video)

    def drop_branch(self, sources: Sources) -> None:
        self.tee.drop(sources.robot)

    def add(self, activity: Activity) -> Activity:
        """Start ``activity`` in its slot (one per slot; the one there is closed first)."""
        old = self.activities.pop(activity.slot, None)
        if old is not None:
            self._close(old)
        activity.start(self)
        self.activities[activity.slot] = activity
        return activity

    def remove(self, slot: str) -> None:
        act = self.activities.pop(slot, None)
        if act is not None:
            self._close(act)

    def _close(self, act: Activity) -> None:
        try:
            act.close(self)
        except Exception as exc:
            log.exception("closing %s", act.slot)
            self.emit("error", f"{act.slot}: {exc}")

    def tap(self, button: str = "camera") -> None:
        """The console's pedal from the app: on the twin a quick tap of it; on a robot, say so (the
        real pedal is the operator's foot)."""
        assert self.sources is not None
        robot = self.sources.robot
        if hasattr(robot, "tap"):
            robot.tap(button)
        else:
            raise DvstearError(f"the {self.kind} console's pedals are the operator's: press the {button} pedal")

    def reopen(self, task: str | None = None, seed: int | None = None, **overrides: Any) -> None:
        """The twin again with a new script (``twin_overrides``: ``ecm_moves``, ``script``, ``performer``...),
        ``task`` or ``seed``: the twin's operator doing the next thing a calibration or a study step
        asks for. The other activities are closed first."""
        if self.kind != "sim":
            raise DvstearError("only the twin's operator is scripted; on a robot, the person does it")
        for slot in list(self.activities):
            self.remove(slot)
        self._close_sources()
        changes: dict[str, Any] = {"twin_overrides": overrides, "twin": None}
        if task is not None:
            changes["task"] = task
        if seed is not None:
            changes["seed"] = seed
        self._open(dataclasses.replace(self._base_config, **changes))

    def set_task(self, task: str) -> None:
        """The task at the console now: on the twin, the twin set up for it (its operator ready to
        perform it); on a robot, the task definition the registrations and recordings use."""
        from dvstear.tasks.definition import load_task

        assert self.sources is not None
        if self.sources.task is not None and self.sources.task.name == task:
            return
        if self.kind == "sim":
            self._base_config = dataclasses.replace(self._base_config, task=task)
            self.reopen()
        else:
            for slot in list(self.activities):
                self.remove(slot)
            self.sources.task = load_task(task)
            self.registration = None
        self.emit("info", f"task: {task}")

    def register(self) -> Any:
        """Register the task now (the rig's, or the twin's oracle): the live view's registration."""
        assert self.sources is not None
        s = self.sources
        if s.task is None:
            raise DvstearError("no task is set up: choose one (--task)")
        if self.rig is None and not self.oracle:
            raise DvstearError("no rig: give --rig DIR (or calibrate one in the wizard)")
        branch = self.branch_sources()
        try:
            from dvstear.calibration.session import calibrate_session

            session = calibrate_session(s, self.rig, robot=branch.robot, video=self.video)
            self.registration = session.registration or _OracleRegistration(session.calibration, self.now_ns)
            self.registration_oracle = session.oracle
        finally:
            self.drop_branch(branch)
        self.emit("info", "task registered" + (" (the twin's true calibration: oracle)" if self.oracle else ""))
        return self.registration

    def calibration(self) -> tuple[Any, Any, bool]:
        """(eq. 1's constants, the right eye's c_T_ck, oracle) of the current registration; registers if none."""
        if self.registration is None:
            self.register()
        reg = self.registration
        return reg.calibration, reg.c_T_ck_right, self.registration_oracle

    def _open(self, cfg: SourceConfig) -> None:
        from dvstear.study.runner import RobotTee

        self.config = cfg
        self.sources = open_sources(self.kind, cfg)
        self.sources.start()
        self.tee = RobotTee(self.sources.robot)
        self._status_branch = self.tee.branch()
        self.registration = None
        self.video_override = None
        self._rates = _RateMeter()

    def _close_sources(self) -> None:
        if self.video_override is not None:
            self.video_override.stop()
            self.video_override = None
        if self.sources is not None:
            try:
                self.sources.stop()
            finally:
                self.sources = None

    def _run(self) -> None:
        try:
            self._open(self.config)
        except BaseException as exc:
            self.open_error = exc
            self.emit("error", f"the {self.kind} source did not open: {exc}")
            self._opened.set()
            return
        self._opened.set()
        try:
            while not self._stop.is_set():
                t0 = time.perf_counter()
                self._loop_once()
                self.loop_s.append(time.perf_counter() - t0)
        except BaseException as exc:  # the loop itself failed: say so, close what is open
            log.exception("the engine stopped")
            self.emit("error", f"the engine stopped: {type(exc).__name__}: {exc}")
        finally:
            for slot in list(self.activities):
                self.remove(slot)
            for out in self.outputs.values():
                try:
                    out.close()
                except Exception:
                    log.exception("closing an output")
            self.outputs.clear()
            self._close_sources()

    def _run_commands(self) -> None:
        while True:
            try:
                fn, fut = self._commands.get_nowait()
            except queue.Empty:
                return
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn())
            except BaseException as exc:
                fut.set_exception(exc)
                self.emit("error", str(exc) if isinstance(exc, DvstearError) else f"{type(exc).__name__}: {exc}")

    def _loop_once(self) -> None:
        self._run_commands()
        if self.sources is None:
            time.sleep(0.05)
            return
        self._read_status()
        for slot, act in list(self.activities.items()):
            try:
                act.tick(self)
            except Exception as exc:
                self._fail(slot, act, exc)
        if self._hold_time():
            return
        frame = self._next_frame()
        if frame is not None:
            self._show(frame)
        for slot, act in list(self.activities.items()):
            if act.finished and self.activities.get(slot) is act:
                self.remove(slot)

    def _fail(self, slot: str, act: Activity, exc: BaseException) -> None:
        log.exception("%s failed", slot)
        self.emit(
            "error", f"{slot}: {exc}" if isinstance(exc, DvstearError) else f"{slot}: {type(exc).__name__}: {exc}"
        )
        act.finished = True

    def _read_status(self) -> None:
        msgs: list[RobotMessage] = self._status_branch.read(timeout_s=0.0)
        now = self.now_ns
        for m in msgs:
            if isinstance(m, ArmState):
                if m.valid:
                    self._latest[m.arm] = m
                    self._rates.note(f"/{m.arm}/measured_cp", m.stamp_ns, now)
            elif isinstance(m, ButtonEvent):
                self._buttons[m.button] = m.state

    def _hold_time(self) -> bool:
        """On a manual clock, while an activity waits on a fit: no frame (simulated time stands still,
        as the fit takes no simulated time); the commands, the ticks and the status go on."""
        if self.video.clock.live:
            return False
        pending = [f for act in self.activities.values() if (f := act.waiting_on()) is not None and not f.done()]
        if not pending:
            return False
        concurrent.futures.wait(pending, timeout=0.02)
        now = time.monotonic()
        if self._snapshot is not None and now - self._status_at >= 0.1:
            self._status, self._status_at = self.status(), now
            self._seq += 1
            self._snapshot = dataclasses.replace(self._snapshot, seq=self._seq, status=self._status)
        return True

    def _next_frame(self) -> StereoFrame | None:
        video = self.video
        # the loop's pace: a frame when one is due, else back to the commands within 20 ms
        frame = video.read(timeout_s=0.02)
        if frame is None:
            return None
        if video.clock.live:
            while (newer := video.read(timeout_s=0.0)) is not None:
                frame = newer  # the newest, as a console shows it
        self._rates.note("video", frame.stamp_ns, video.clock.now_ns())
        return frame

    def _show(self, frame: StereoFrame) -> None:
        images: Images = (frame.left, frame.right)
        for slot, act in sorted(self.activities.items(), key=lambda kv: kv[1].order):
            try:
                images = act.on_frame(self, frame, images)
            except Exception as exc:
                self._fail(slot, act, exc)
        keyed: Images | None = None
        for name, out in list(self.outputs.items()):
            try:
                if getattr(out, "ghost_layer_only", False):
                    if keyed is None:
                        keyed = self._ghost_layers(images)
                    out.write(frame.stamp_ns, keyed[0], keyed[1])
                else:
                    out.write(frame.stamp_ns, images[0], images[1])
            except Exception as exc:
                self.emit("error", f"output {name} failed and was closed: {exc}")
                self.outputs.pop(name, None)
                with contextlib.suppress(Exception):
                    out.close()
        self.frames += 1
        self._seq += 1
        owned = frame.owned and images[0] is frame.left
        left = images[0] if owned else images[0].copy()
        right = images[1] if owned and images[1] is frame.right else images[1].copy()
        # the status (rates, latencies, activities) at most 10 times a second, not per frame
        now = time.monotonic()
        if self._status is None or now - self._status_at >= 0.1:
            self._status, self._status_at = self.status(), now
        assert self._status is not None
        self._snapshot = Snapshot(self._seq, frame.stamp_ns, left, right, self._status)

    def _ghost_layers(self, images: Images) -> Images:
        from dvstear.playback.gst import key_images

        h, w = images[0].shape[:2]
        pb = self.activities.get("playback")
        session = getattr(pb, "session", None)
        layers = None if session is None else session.compositor.last_layers
        return key_images(layers, w, h)

    def status(self) -> EngineStatus:
        """Everything the UI shows besides the frames (also what ``--screenshot`` prints)."""
        assert self.sources is not None
        now = self.now_ns
        streams = self._rates.summary(now, lambda n: STALE_VIDEO_S if n == "video" else STALE_ROBOT_S)
        timing = self.sources.robot.timing()
        for name, st in streams.items():
            t = timing.get(name)
            if t is not None:
                st["missed"] = t.get("missed", 0)
        reg = self.registration
        registration = None
        if reg is not None:
            registration = reg.summary(now) if hasattr(reg, "summary") else _registration_summary(reg, now)
            registration["oracle"] = self.registration_oracle
        loop = np.array(self.loop_s) * 1e3 if self.loop_s else np.zeros(1)
        return {
            "source": self.kind,
            "live_clock": bool(self.sources.robot.clock.live),
            "stamp_ns": now,
            "task": None if self.sources.task is None else self.sources.task.name,
            "psms": list(self.sources.psms),
            "streams": streams,
            "buttons": dict(self._buttons),
            "registration": registration,
            "rig": None if self.rig is None else str(self.rig.path),
            "oracle": self.oracle,
            "activities": cast(
                ActivitiesStatus,
                {slot: {"kind": type(a).__name__, **a.status()} for slot, a in self.activities.items()},
            ),
            "outputs": sorted(self.outputs),
            "engine": {"loop_ms_median": float(np.median(loop)), "frames": self.frames},
        }

    def latest(self, arm: str) -> ArmState | None:
        return self._latest.get(arm)


class GhostLayerOutput:
    """An output that takes each eye's ghost layer alone on the colour key (the stereo display's AR mode)."""

    ghost_layer_only = True

    def __init__(self, sink: FrameSink) -> None:
        self.sink = sink

    def write(self, stamp_ns: int, left: U8, right: U8) -> None:
        self.sink.write(stamp_ns, left, right)

    def close(self) -> None:
        self.sink.close()


@dataclass
class _OracleRegistration:
    calibration: Any
    stamp_ns: int
    c_T_ck_right: Any = None

    def summary(self, now_ns: int) -> dict[str, Any]:
        return {"markers": [], "rms_px": 0.0, "age_s": (now_ns - self.stamp_ns) * 1e-9, "stereo": False}


def _registration_summary(reg: Any, now_ns: int) -> dict[str, Any]:
    return {
        "markers": sorted(set(reg.left.marker_ids) | set(reg.right.marker_ids)),
        "markers_left": list(reg.left.marker_ids),
        "markers_right": list(reg.right.marker_ids),
        "rms_px": max(reg.left.rms_px, reg.right.rms_px),
        "inliers": [reg.left.inliers, reg.right.inliers],
        "age_s": (now_ns - reg.stamp_ns) * 1e-9,
        "stereo": reg.stereo,
    }
