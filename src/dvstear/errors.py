"""One error hierarchy for the whole package.

Every error the library raises on bad input derives from :class:`DvstearError`, so a caller
(the CLI, the UI) can report it as one line without a traceback. Each subsystem has its own
subclass so that tests and callers can be specific.
"""

from __future__ import annotations


class DvstearError(Exception):
    """Base class of every error raised by dvstear on bad input or an impossible request."""


class GeometryError(DvstearError, ValueError):
    """A transform, rotation or time series is malformed (not rigid, NaN, wrong shape...)."""


class ConfigError(DvstearError):
    """A configuration file is missing, malformed or inconsistent.

    The message always names the file and the reason.
    """


class KinematicsError(DvstearError):
    """A kinematic request cannot be satisfied (wrong number of joints, out of limits...)."""


class UnreachablePoseError(KinematicsError):
    """Inverse kinematics found no joint vector inside the limits for the requested pose."""


class FrameGraphError(DvstearError):
    """A frame graph query names an unknown frame, has no path, or the graph is inconsistent."""
