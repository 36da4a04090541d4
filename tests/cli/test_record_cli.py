"""`dvstear record`, `dvstear info`, `dvstear export csv` from the command line."""

from __future__ import annotations

import csv
import json

import pytest

from dvstear.cli.main import main


@pytest.mark.slow
def test_record_info_export(tmp_path, capsys):
    out = tmp_path / "run1.mcap"
    assert (
        main(["record", "--source", "sim", "--oracle", "--task", "wire-chaser", "--duration", "1.5", "--out", str(out)])
        == 0
    )
    assert "wrote" in capsys.readouterr().out
    assert (tmp_path / "run1" / "run1.mcap").is_file() and (tmp_path / "run1" / "metadata.yaml").is_file()
    assert main(["info", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["task"] == "wire-chaser" and doc["setup"] == "A" and not doc["truncated"]
    assert doc["streams"]["/PSM1/task_cp"]["messages"] >= 150
    assert abs(doc["streams"]["/PSM1/task_cp"]["rate_hz"] - 100.0) < 1.0
    assert "/collision" in doc["streams"]
    assert main(["info", str(out)]) == 0
    assert "/PSM3/measured_cp" in capsys.readouterr().out
    assert main(["export", "csv", str(out), "--out", str(tmp_path / "csv")]) == 0
    rows = list(csv.reader((tmp_path / "csv" / "PSM1_task_cp.csv").open()))
    assert rows[0] == ["stamp_ns", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw"] and len(rows) > 150
    joints = list(csv.reader((tmp_path / "csv" / "PSM1_measured_js.csv").open()))
    assert joints[0][1:] == ["yaw", "pitch", "insertion", "roll", "wrist_pitch", "wrist_yaw"]


def test_record_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "r.mcap"
    (tmp_path / "r").mkdir()
    assert main(["record", "--oracle", "--duration", "0.5", "--out", str(out)]) == 1
    assert "exists already" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["record", "--oracle", "--duration", "-1", "--out", str(tmp_path / "x.mcap")])


@pytest.mark.slow
def test_pedal_controlled_wire_chaser_run(tmp_path, capsys):
    out = tmp_path / "run.mcap"
    # the twin's expert taps the camera pedal at the start, half-way and end marks of its 47 s run
    assert (
        main(
            [
                "record",
                "--oracle",
                "--task",
                "wire-chaser",
                "--pedal-control",
                "camera",
                "--duration",
                "60",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert main(["info", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert [s["name"] for s in doc["segments"]] == ["start", "half_way", "end"]
    seconds = (doc["segments"][2]["stamp_ns"] - doc["segments"][0]["stamp_ns"]) * 1e-9
    assert 42.0 < seconds < 44.0  # start (0.2 s) to end (43.2 s) of the expert's run
    assert doc["streams"]["/PSM1/task_cp"]["end_ns"] <= doc["segments"][2]["stamp_ns"] + 100_000_000
