"""``dvstear play``, ``dvstear bench composite`` and ``dvstear demo --quick`` from the command line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dvstear.cli.main import main


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "run.mcap"
    assert (
        main(
            [
                "record",
                "--source",
                "sim",
                "--oracle",
                "--errors",
                "rigid",
                "--duration",
                "3",
                "--resolution",
                "640x360",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    return out


@pytest.mark.slow
def test_play_writes_videos_and_reports(recording, tmp_path, capsys):
    args = [
        "play",
        str(recording),
        "--oracle",
        "--errors",
        "rigid",
        "--resolution",
        "320x180",
        "--fps",
        "5",
        "--duration",
        "1",
        "--msaa",
        "0",
    ]
    assert main([*args, "--out", str(tmp_path), "--json", "--validate", "--setup", "A", "--performer", "expert"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["playback"]["frames"] == 5 and doc["playback"]["composited"] == 5
    assert set(doc["videos"]) == {"left", "right", "side_by_side"}
    assert all((tmp_path / f"{k}.mp4").stat().st_size > 0 for k in doc["videos"])
    # live instruments drawn with the twin's true calibration (no rig): they sit on the real ones
    for psm in ("PSM1", "PSM3"):
        assert doc["validation"][psm]["task_mm_mean"] < 1.0


@pytest.mark.slow
def test_play_options_and_errors(recording, tmp_path, capsys):
    base = ["play", str(recording), "--oracle", "--resolution", "320x180", "--fps", "5", "--duration", "0.4", "--json"]
    assert main([*base, "--psm", "PSM3", "--speed", "2", "--start", "1.0", "--hide", "PSM3/shaft"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["psms"] == ["PSM3"] and doc["speed"] == 2.0
    with pytest.raises(SystemExit):
        main([*base, "--start", "nowhere"])
    assert "neither a segment" in capsys.readouterr().err
    assert main(["play", str(tmp_path / "missing.mcap"), "--oracle"]) == 1
    assert "missing" in capsys.readouterr().err
    # issue 18's options: said before anything is opened
    with pytest.raises(SystemExit):
        main([*base, "--spread"])
    assert "not a consensus recording" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*base, "--ghost", "shadow"])
    with pytest.raises(SystemExit):
        main([*base, "--ecm-tracking", "magic"])
    capsys.readouterr()
    for bad, said in (
        (["eval", "follow", "--rig", str(tmp_path), "--recording", str(recording), "--offset-mm", "1,2"], "x,y,z"),
        (["eval", "follow", "--rig", str(tmp_path), "--recording", str(recording), "--lag", "5"], "between 0 and 3"),
        (["eval", "tracking", "--rig", str(tmp_path), "--recording", str(recording), "--occlusion", "2"], "share"),
    ):
        with pytest.raises(SystemExit):
            main(bad)
        assert said in capsys.readouterr().err


@pytest.mark.slow
def test_bench_composite_json(capsys):
    args = ["bench", "composite", "--frames", "5", "--baseline-frames", "2", "--resolution", "640x360", "--json"]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    for key in ("stereo_fps", "baseline_stereo_fps", "copy_stereo_fps"):
        assert doc[key] > 0
    assert set(doc["latency_ms"]) == {"median", "p99"}


@pytest.mark.slow
@pytest.mark.xdist_group("demo-quick")
def test_demo_quick_end_to_end(demo_quick):
    """The README's main job, small, under the realistic profile with the endoscope moving: the ghosts
    against the expert's true instruments in setup B, with estimated calibrations only."""
    doc, out = demo_quick
    assert doc["errors"] == "realistic" and doc["correction"] == "pose"
    assert doc["ecm_rotation_deg"] > 15.0  # the endoscope moved during the (4 s) playback
    assert 30.0 < doc["video_latency_compensated_ms"] < 90.0  # the temporal calibration found the lag
    pooled = {
        k: np.mean([doc[k][p]["mean"] for p in ("PSM1", "PSM3")])
        for k in ("tip_error_mm", "tip_error_mm_rigid_correction", "tip_error_mm_without_api_correction")
    }
    # the paper measured 3.86 mm on a real dVRK (measured on this robot: 2.27 mm with the paper's
    # rigid correction, 2.14 mm with the pose-dependent one: a gain of 6 % on a twin the model was
    # not built from)
    assert 1.5 <= pooled["tip_error_mm_rigid_correction"] <= 7.7, pooled
    assert pooled["tip_error_mm"] <= pooled["tip_error_mm_rigid_correction"], pooled
    assert pooled["tip_error_mm_without_api_correction"] > 3 * pooled["tip_error_mm"], pooled
    for psm in ("PSM1", "PSM3"):
        assert doc["tip_error_mm"][psm]["p95"] < 3.0, doc["tip_error_mm"]
        # the paper: 4.99 +- 4.58 deg (the twin's robot keeps 3.5-6.6 deg after a rigid fit, as the
        # helper's tracker protocol measures; measured here up to 5.8 deg)
        assert doc["angle_error_deg"][psm]["mean"] < 8.0
    for f in ("report.html", "summary.json", "ar/left.mp4", "ar/right.mp4", "ar/side_by_side.mp4", "rig/rig.yaml"):
        assert (out / f).is_file(), f
    composited = sorted((out / "stills").glob("frame_????.png"))
    assert composited
    import cv2

    differ = 0
    for f in composited:
        raw = f.with_name(f.stem + "_raw.png")
        assert raw.is_file(), raw
        a, b = cv2.imread(str(f)), cv2.imread(str(raw))
        assert a.shape == b.shape
        differ += int((np.abs(a.astype(int) - b.astype(int)).max(axis=2) > 20).sum() > 100)
    # the raw stills are the camera's frames before compositing: they differ where the ghosts are
    assert differ >= len(composited) - 1, f"only {differ} of {len(composited)} raw stills differ from the AR ones"
