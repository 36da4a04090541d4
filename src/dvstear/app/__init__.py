"""The operator application (``dvstear app``): the console's calibration, registration, recording,
playback and study in one Qt window, on the library's workflows (:mod:`dvstear.app.engine`)."""
