"""The window's screens, one module each, on the base :class:`~dvstear.app.tabs.base.Tab`."""

from dvstear.app.tabs.calibration import CalibrationTab
from dvstear.app.tabs.output import OutputTab
from dvstear.app.tabs.playback import PlaybackTab
from dvstear.app.tabs.recording import RecordingTab

__all__ = ["CalibrationTab", "OutputTab", "PlaybackTab", "RecordingTab"]
