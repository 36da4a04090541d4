"""Playback of a recorded demonstration as ghost instruments over live stereo video.

* :mod:`~dvstear.playback.trajectory`: the recording sampled by time (SLERP + linear), parts in the task frame;
* :mod:`~dvstear.playback.clock`: the novice's pace (speed, pause, seek, loop, step, segment jumps);
* :mod:`~dvstear.playback.compositor`: ghosts onto incoming stereo frames (eq. 3 at each frame's stamp);
* :mod:`~dvstear.playback.outputs`: MP4 per eye and side by side, in-process consumers, a window;
* :mod:`~dvstear.playback.player`: the loop tying a video source, a robot source and the above together.
"""
