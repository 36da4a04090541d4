"""What the engine and each activity report to the screens, typed.

The statuses are typed dictionaries: mypy checks every key a screen reads and every value an
activity writes, and the same document is what ``dvstear app --screenshot`` prints as JSON (a
dataclass would need a second, hand-kept JSON form). A key that is not always there is marked
``NotRequired``; a screen reads it with ``.get``.
"""

from __future__ import annotations

from typing import Any, NotRequired, TypedDict

__all__ = [
    "ActivitiesStatus",
    "CalibrationStatus",
    "EngineStatus",
    "FollowCue",
    "PlaybackStatus",
    "RecordingStatus",
    "SensorStatus",
    "TrialStatus",
]


class FollowCue(TypedDict):
    psm: str
    distance_mm: float
    lag_s: float | None


class PlaybackStatus(TypedDict):
    """:class:`~dvstear.app.activities.PlaybackActivity`: ``state`` opening, playing or paused (the
    rest once the recording is open)."""

    kind: NotRequired[str]
    state: str
    path: str
    position_s: NotRequired[float]
    duration_s: NotRequired[float]
    fraction: NotRequired[float]
    speed: NotRequired[float]
    loop: NotRequired[bool]
    segment: NotRequired[str | None]
    segments: NotRequired[list[tuple[str, float]]]  # name, fraction of the recording
    gaps: NotRequired[list[tuple[float, float]]]  # fractions
    psms: NotRequired[list[str]]
    ghost: NotRequired[str]
    spread: NotRequired[bool]
    ecm_tracking: NotRequired[str]
    tracked: NotRequired[Any]
    follow: NotRequired[list[FollowCue]]
    warned: NotRequired[list[str]]
    frames: NotRequired[int]
    composited: NotRequired[int]
    without_ecm: NotRequired[int]
    oracle: NotRequired[bool]
    validation: NotRequired[Any]


class SensorStatus(TypedDict):
    connected: bool
    contact: bool


class RecordingStatus(TypedDict):
    """:class:`~dvstear.app.activities.RecordingActivity`."""

    kind: NotRequired[str]
    state: str
    path: str
    gaps: int
    pedal: str | None
    elapsed_s: NotRequired[float]
    samples: NotRequired[dict[str, int]]
    segments: NotRequired[list[str]]
    last_gap: NotRequired[dict[str, Any] | None]
    sensor: NotRequired[SensorStatus | dict[str, Any]]
    listing: NotRequired[Any]


class CalibrationStatus(TypedDict):
    """One step of the wizard: the intrinsics, the hand-eye or an arm's touches
    (:class:`~dvstear.app.activities.IntrinsicsActivity`, ``HandEyeActivity``, ``TouchActivity``);
    the keys of the other steps are absent."""

    kind: NotRequired[str]
    step: str
    state: str
    verdict: NotRequired[str]
    good: NotRequired[bool]
    # intrinsics
    views: NotRequired[int]
    wanted: NotRequired[int]
    coverage: NotRequired[float]
    frames: NotRequired[int]
    rms_px: NotRequired[list[float]]
    stereo_rms_px: NotRequired[float]
    baseline_mm: NotRequired[float]
    # hand-eye
    poses: NotRequired[int]
    fit_poses: NotRequired[int]
    spread: NotRequired[Any]
    advice: NotRequired[str | None]
    failed: NotRequired[Any]
    phase: NotRequired[str]
    heldout: NotRequired[dict[str, dict[str, float]]]
    # touches
    psm: NotRequired[str]
    touched: NotRequired[int]
    next: NotRequired[str | None]
    fit_touches: NotRequired[int]
    heldout_mm: NotRequired[dict[str, dict[str, float]]]  # eye -> model -> mm
    fit_mm: NotRequired[dict[str, float]]
    model: NotRequired[str]


class TrialStatus(TypedDict):
    """:class:`~dvstear.app.activities.TrialActivity`."""

    kind: NotRequired[str]
    state: str
    participant: str
    step: NotRequired[str]
    ar: NotRequired[bool]
    ar_shown: NotRequired[bool]
    name: NotRequired[str]
    elapsed_s: NotRequired[float]
    segments: NotRequired[list[str]]
    status: NotRequired[str]


class ActivitiesStatus(TypedDict, total=False):
    """The running activities by slot."""

    playback: PlaybackStatus
    recording: RecordingStatus
    calibration: CalibrationStatus
    trial: TrialStatus


class EngineStatus(TypedDict):
    """Everything the screens show besides the frames (:meth:`dvstear.app.engine.Engine.status`)."""

    source: str
    live_clock: bool
    stamp_ns: int
    task: str | None
    psms: list[str]
    streams: dict[str, dict[str, Any]]
    buttons: dict[str, int]
    registration: dict[str, Any] | None
    rig: str | None
    oracle: bool
    activities: ActivitiesStatus
    outputs: list[str]
    engine: dict[str, float]
