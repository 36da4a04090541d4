"""The simulated dVRK twin (see :mod:`dvstear.sim.twin`)."""
