"""``dvstear play``, ``dvstear bench composite`` and ``dvstear demo --quick`` from the command line."""

from __future__ import annotations

import json

import pytest

from dvstear.cli.main import main


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "run.mcap"
    assert main(["record", "--source", "sim", "--oracle", "--errors", "rigid", "--duration", "3", "--resolution", "640x360", "--out", str(out)]) == 0
    return out


def test_play_writes_videos_and_reports(recording, tmp_path, capsys):
    args = ["play", str(recording), "--oracle", "--errors", "rigid", "--resolution", "320x180", "--fps", "5", "--duration", "1", "--msaa", "0"]
    assert main([*args, "--out", str(tmp_path), "--json", "--validate", "--setup", "A", "--performer", "expert"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["playback"]["frames"] == 5 and doc["playback"]["composited"] == 5
    assert set(doc["videos"]) == {"left", "right", "side_by_side"}
    assert all((tmp_path / f"{k}.mp4").stat().st_size > 0 for k in doc["videos"])
    # live instruments drawn with the twin's true calibration (no rig): they sit on the real ones
    for psm in ("PSM1", "PSM3"):
        assert doc["validation"][psm]["task_mm_mean"] < 1.0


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


def test_bench_composite_json(capsys):
    args = ["bench", "composite", "--frames", "5", "--baseline-frames", "2", "--resolution", "640x360", "--json"]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    for key in ("stereo_fps", "baseline_stereo_fps", "copy_stereo_fps"):
        assert doc[key] > 0
    assert set(doc["latency_ms"]) == {"median", "p99"}


@pytest.mark.slow
def test_demo_quick_end_to_end(tmp_path, capsys):
    """The README's main job, small: ghost vs the expert's true instruments in setup B."""
    assert main(["demo", "--quick", "--out", str(tmp_path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for psm in ("PSM1", "PSM3"):
        tip = doc["tip_error_mm"][psm]
        raw = doc["tip_error_mm_without_api_correction"][psm]
        assert tip["mean"] < 1.5 and tip["p95"] < 2.5, tip  # paper: 3.86 mm on a real dVRK
        assert raw["mean"] > 10 * tip["mean"], (raw, tip)  # the API correction matters
        assert doc["angle_error_deg"][psm]["mean"] < 3.0
        assert doc["image_error_px"][psm]["p95"] < 6.0
    for f in ("report.html", "summary.json", "ar/left.mp4", "ar/right.mp4", "ar/side_by_side.mp4", "rig/rig.yaml"):
        assert (tmp_path / f).is_file(), f
    assert list((tmp_path / "stills").glob("*.png"))
