"""The simulated dVRK twin: patient cart with true and reported kinematics, a rendered stereo
endoscope, training tasks, a scripted expert and novice, and a collision circuit on a serial port.

It is a backend like ROS (:mod:`dvstear.sim.sources`), and it knows the ground truth of
everything, reachable only through :meth:`DVRKTwin.evaluation` for accuracy measurements.
Rendering (:mod:`dvstear.sim.render`) is imported on demand, so the kinematic twin runs without GL.
"""

from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.errors import ErrorModel
from dvstear.sim.expert import EXPERT, NOVICE, Performer
from dvstear.sim.setups import SETUP_NAMES, Setup, load_setup
from dvstear.sim.sources import SimRobotSource, SimVideoSource
from dvstear.sim.twin import DVRKTwin, EcmMove, TwinTruth

__all__ = [
    "EXPERT",
    "NOVICE",
    "SETUP_NAMES",
    "DVRKTwin",
    "EcmMove",
    "EndoscopeConfig",
    "ErrorModel",
    "Performer",
    "Setup",
    "SimRobotSource",
    "SimVideoSource",
    "TwinTruth",
    "load_setup",
]
