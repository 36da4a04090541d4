"""dvstear: surgical-robot training with augmented reality on the da Vinci Research Kit.

The package is organised so that the math (:mod:`dvstear.geometry`, :mod:`dvstear.kinematics`)
never imports rendering, ROS or UI code.
"""

from dvstear.errors import DvstearError

__all__ = ["DvstearError", "__version__"]

__version__ = "0.1.0"
