"""The twin scripted for calibration: its operator's ECM tour, its assistant's board, its touches.

One place for what the twin does when it is calibrated, whoever calibrates it: ``dvstear calibrate
collect`` (CLI), the app's wizard, ``calibrate twin`` and the paper's tables (``eval``) all take
the twin's part from here, then run the same collection and fitting an operator's session runs
(:mod:`dvstear.calibration.collect`, :mod:`dvstear.calibration.workflow`).

- the hand-eye tour: ``n`` still ECM poses (:func:`twin_ecm_tour`, :func:`ecm_tour`), a move every
  :data:`TOUR_PERIOD_S` with the camera pedal held;
- the checkerboard: a board video with :data:`BOARD_POSES_PER_VIEW` poses per view asked
  (:func:`board_video`: some are too oblique or too close to keep, as a person's are);
- the touches: :func:`dvstear.sim.expert.touch_script` (the twin's ``script``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dvstear.sim.calibration_views import BoardSpec, BoardVideoSource
from dvstear.sim.twin import DVRKTwin, EcmMove

__all__ = [
    "BOARD_POSES_PER_VIEW",
    "TOUR_MOVE_S",
    "TOUR_PERIOD_S",
    "board_video",
    "ecm_tour",
    "tour_end_s",
    "tour_pose_stamps_ns",
    "twin_ecm_tour",
]

#: The twin's operator during a hand-eye collection: a move of TOUR_MOVE_S every TOUR_PERIOD_S with the
#: camera pedal held (from 0.2 s before to 0.2 s after), so each pose is held still, pedal up, for 1 s:
#: the settle time and ten frames at 30 Hz, as a person holds the endoscope for the registration.
TOUR_PERIOD_S = 2.0
TOUR_MOVE_S = 0.6
#: the board poses the twin's assistant shows per view asked (a view is kept when the board moved
#: enough and both eyes see all of it: about two in three are)
BOARD_POSES_PER_VIEW = 3


def ecm_tour(twin: DVRKTwin, n: int, rng: np.random.Generator, start_s: float) -> tuple[EcmMove, ...]:
    """n still ECM poses reached by moves of TOUR_MOVE_S every TOUR_PERIOD_S (varied rotations for hand-eye)."""
    moves, current = [], np.zeros(4)
    t = start_s
    for _ in range(n):
        goal = np.array(
            [rng.uniform(-0.10, 0.10), rng.uniform(-0.08, 0.08), rng.uniform(-0.015, 0.015), rng.uniform(-0.35, 0.35)]
        )
        moves.append(EcmMove(t, TOUR_MOVE_S, tuple(goal - current)))
        current = goal
        t += TOUR_PERIOD_S
    return tuple(moves)


def tour_end_s(n: int, start_s: float = 1.0) -> float:
    """When a tour of ``n`` poses from ``start_s`` is over (its last pose held, with a margin)."""
    return start_s + TOUR_PERIOD_S * n + 2.0


def tour_pose_stamps_ns(twin: DVRKTwin, n: int, start_s: float = 1.0) -> list[int]:
    """When each of a tour's ``n`` poses is held still (the middle of its hold), on ``twin``'s clock."""
    hold = start_s + TOUR_MOVE_S + 0.5 * (TOUR_PERIOD_S - TOUR_MOVE_S)
    return [twin.epoch_ns + round((hold + k * TOUR_PERIOD_S) * 1e9) for k in range(n)]


def twin_ecm_tour(setup: str, seed: int, n: int) -> tuple[EcmMove, ...]:
    """The twin's operator moving the ECM through ``n`` still poses (a hand-eye collection on the twin)."""
    return ecm_tour(DVRKTwin(setup=setup), n, np.random.default_rng([seed, 11]), 1.0)


def board_video(
    twin: DVRKTwin, clock: Any, columns: int, rows: int, square_m: float, views: int, seed: int = 0
) -> BoardVideoSource:
    """The twin's endoscope video with its assistant showing a checkerboard (``columns`` x ``rows``
    inner corners, ``square_m`` squares) in :data:`BOARD_POSES_PER_VIEW` poses per view asked."""
    spec = BoardSpec(columns, rows, square_m)
    return BoardVideoSource(twin, clock, spec, poses=BOARD_POSES_PER_VIEW * int(views), seed=seed)
