"""What a hand-eye 5 mm off costs the ghost: ``dvstear eval ghost`` with the rig's hand-eye moved.

On the rig and recording ``dvstear demo --quick --out DIR`` leaves (the realistic profile, the
endoscope moving), both cameras' ``ecm_T_c`` are moved by ``--shift-mm`` along each camera axis
in turn, three ways:

- ``after``: moved in ``hand_eye.yaml`` after the touches (what issue 13 asks): the recording's
  poses are made again with the rig (``eval ghost``'s default), whose corrections were fitted
  through the right hand-eye;
- ``as-recorded``: the same rig, the recording's stored poses (``--as-recorded``): only the
  playback sees the hand-eye, through the endoscope's moves (eq. 3);
- ``from-start``: the hand-eye wrong before the touches: the API correction is made again on the
  expert's session through it (the twin's operator touching the fiducials), then as ``after``.

Prints the mean tip error of both PSMs, its rise over the rig's own, and the recording's and the
playback's parts (mm). Not a speed benchmark: an accuracy one, slow (``from-start`` refits the
corrections: about 20 s per direction on 2 cores).

    python benchmarks/bench_hand_eye.py DIR [--shift-mm 5] [--modes after,as-recorded,from-start] [--json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

DIRECTIONS = {
    "+x": (1, 0, 0),
    "-x": (-1, 0, 0),
    "+y": (0, 1, 0),
    "-y": (0, -1, 0),
    "+z": (0, 0, 1),
    "-z": (0, 0, -1),
}


def _moved(rig: Path, folder: Path, shift_c: np.ndarray) -> Path:
    shutil.copytree(rig, folder)
    data = yaml.safe_load((folder / "hand_eye.yaml").read_text())
    for key in ("ecm_T_lc", "ecm_T_rc"):
        T = np.asarray(data[key])
        T[:3, 3] += T[:3, :3] @ shift_c
        data[key] = T.tolist()
    (folder / "hand_eye.yaml").write_text(yaml.safe_dump(data))
    return folder


def _figures(doc: dict) -> dict:
    psms = sorted(doc["tip_error_mm"])
    split = doc["tip_error_split_mm"]
    return {
        "tip_mm": float(np.mean([doc["tip_error_mm"][p]["mean"] for p in psms])),
        "recording_mm": {p: split[p]["recording"]["mean"] for p in psms},
        "playback_mm": {p: split[p]["playback"]["mean"] for p in psms},
        "ecm_rotation_deg": doc["ecm_rotation_deg"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("demo", type=Path, help="the folder of dvstear demo --quick --out DIR (DIR/rig, DIR/expert)")
    ap.add_argument("--shift-mm", type=float, default=5.0)
    ap.add_argument("--modes", default="after,as-recorded,from-start")
    ap.add_argument("--directions", default=",".join(DIRECTIONS))
    ap.add_argument("--fps", type=float, default=5.0, help="played frames per second (the test's 5)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    from dvstear.calibration.rig import Rig
    from dvstear.eval.ghost_eval import GhostEvalConfig, eval_ghost, expert_twin
    from dvstear.eval.twin_calibration import twin_session_api_correction
    from dvstear.recording.reader import read_recording

    rig0, recording = args.demo / "rig", args.demo / "expert"
    if not (rig0 / "hand_eye.yaml").is_file() or not recording.exists():
        ap.error(f"{args.demo}: no rig/hand_eye.yaml or expert recording (run dvstear demo --quick --out DIR)")
    work = Path(tempfile.mkdtemp(prefix="bench-hand-eye-"))

    def run(rig: Path, as_recorded: bool) -> dict:
        cfg = GhostEvalConfig(quick=True, fps=args.fps, as_recorded=as_recorded)
        return _figures(eval_ghost(Rig(rig), recording, cfg))

    out: dict = {"shift_mm": args.shift_mm, "modes": {}}
    for mode in args.modes.split(","):
        rows = {}
        base_rig = rig0
        if mode == "from-start":  # the rig's own hand-eye, the corrections made again (a fresh touch set)
            base_rig = _moved(rig0, work / f"{mode}-own", np.zeros(3))
            twin_session_api_correction(Rig(base_rig), expert_twin(read_recording(recording)))
        rows["own"] = run(base_rig, mode == "as-recorded")
        for name in args.directions.split(","):
            print(f"{mode}: hand-eye {name} {args.shift_mm:g} mm", file=sys.stderr, flush=True)
            shift = np.asarray(DIRECTIONS[name], dtype=np.float64) * args.shift_mm * 1e-3
            rig = _moved(rig0, work / f"{mode}{name}", shift)
            if mode == "from-start":
                twin_session_api_correction(Rig(rig), expert_twin(read_recording(recording)))
            rows[name] = run(rig, mode == "as-recorded")
            rows[name]["rise_mm"] = rows[name]["tip_mm"] - rows["own"]["tip_mm"]
        out["modes"][mode] = rows
    shutil.rmtree(work, ignore_errors=True)

    if args.json:
        print(json.dumps(out))
        return 0
    for mode, rows in out["modes"].items():
        print(f"\n{mode} (hand-eye moved by {args.shift_mm:g} mm; mean of both PSMs, mm)")
        print("moved     tip    rise    recording part (PSM1/PSM3)   playback part (PSM1/PSM3)")
        for name, r in rows.items():
            rec = " / ".join(f"{v:.2f}" for v in r["recording_mm"].values())
            play = " / ".join(f"{v:.2f}" for v in r["playback_mm"].values())
            rise = f"{r['rise_mm']:+.2f}" if "rise_mm" in r else "  -  "
            print(f"{name:8s} {r['tip_mm']:5.2f}  {rise:6s}  {rec:28s} {play}")
        print(f"(endoscope up to {rows['own']['ecm_rotation_deg']:.1f} deg from the registration pose)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
