"""The seams between the robot/video backends and the rest of dvstear.

Backends (the simulated twin, ROS 1, ROS 2, recorded files) implement :class:`RobotSource` and
:class:`VideoSource`; recording, playback, calibration and the UI consume only these.
"""

from dvstear.sources.base import (
    ArmState,
    ButtonEvent,
    Clock,
    ManualClock,
    MonotonicClock,
    RobotMessage,
    RobotSource,
    SourceError,
    StereoFrame,
    VideoSource,
)

__all__ = [
    "ArmState",
    "ButtonEvent",
    "Clock",
    "ManualClock",
    "MonotonicClock",
    "RobotMessage",
    "RobotSource",
    "SourceError",
    "StereoFrame",
    "VideoSource",
]
