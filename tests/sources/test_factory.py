"""The source factory: one way to open every kind, a clear one-line error for the rest, no silent twin."""

from __future__ import annotations

import subprocess
import sys

import pytest

from dvstear.backends import SOURCE_KINDS, SourceConfig, check_kind, open_sources
from dvstear.sources.base import SourceError


def test_kinds_and_the_unknown_one():
    assert SOURCE_KINDS == ("sim", "ros1", "ros2", "recording")
    for kind in SOURCE_KINDS:
        assert check_kind(kind) == kind
    with pytest.raises(SourceError, match=r"unknown source 'nonsense': valid sources are sim, ros1, ros2, recording"):
        open_sources("nonsense")


@pytest.mark.parametrize(
    "command", [["record", "--out", "x.mcap"], ["play", "x.mcap"], ["register", "--task", "wire-chaser"]]
)
def test_every_command_refuses_an_unknown_source_in_one_line(tmp_path, command):
    """No command falls back to the twin when another source was asked for."""
    done = subprocess.run(
        [sys.executable, "-m", "dvstear.cli.main", *command, "--source", "nonsense"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert done.returncode == 2, done
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert lines == ["dvstear: error: unknown source 'nonsense': valid sources are sim, ros1, ros2, recording"]
    assert not list(tmp_path.iterdir()), "nothing may be written"


def test_recording_kind_needs_a_recording(tmp_path, capsys):
    from dvstear.cli.main import main

    with pytest.raises(SourceError, match="needs a recording"):
        open_sources("recording")
    with pytest.raises(SystemExit) as exc:
        main(["record", "--source", "recording", "--out", str(tmp_path / "x.mcap")])
    assert exc.value.code == 2
    assert "--source recording needs --from" in capsys.readouterr().err


def test_ros_sources_refuse_without_a_rig(tmp_path, capsys):
    from dvstear.cli.main import main

    for kind in ("ros1", "ros2"):
        with pytest.raises(SystemExit):
            main(["record", "--source", kind, "--out", str(tmp_path / "x.mcap")])
        assert "--rig DIR is needed" in capsys.readouterr().err
        with pytest.raises(SystemExit):
            main(["record", "--source", kind, "--oracle", "--out", str(tmp_path / "x.mcap")])
        assert "--oracle is the twin's truth: only with --source sim" in capsys.readouterr().err


def test_the_twin_without_a_rig_needs_the_oracle_said_out_loud(tmp_path, capsys):
    """A figure made with the twin's truth as its calibration would be circular: no silent fallback."""
    from dvstear.cli.main import main
    from dvstear.recording.reader import read_recording

    for command in (["record", "--out", str(tmp_path / "x.mcap")], ["play", str(tmp_path / "x.mcap")]):
        with pytest.raises(SystemExit):
            main(command)
        err = capsys.readouterr().err
        assert "--rig DIR is needed" in err and "--oracle" in err
    assert not (tmp_path / "x").exists()
    out = tmp_path / "o.mcap"
    assert main(["record", "--oracle", "--duration", "0.5", "--resolution", "320x180", "--out", str(out)]) == 0
    md = read_recording(out).metadata
    assert md["oracle_calibration"] is True and md["twin"]["errors"] == "realistic"


def test_sim_sources_carry_what_the_commands_need():
    src = open_sources("sim", SourceConfig(setup="B", seed=3, resolution=(320, 180), video_fps=10.0))
    assert src.kind == "sim" and src.twin is not None and src.twin.setup.name == "B"
    assert src.psms == ("PSM1", "PSM3") and set(src.tools) == {"PSM1", "PSM3"}
    assert src.task is not None and src.task.name == "wire-chaser"
    assert src.ar_output() is None  # the twin has no display to publish to
    with src:
        assert src.robot.read(0.1)
        f = src.require_video().read(1.0)
        assert f is not None and f.left.shape == (180, 320, 3)
        assert set(src.timing()) == {"/ECM/measured_cp", "/PSM1/measured_cp", "/PSM3/measured_cp"}


def test_a_twin_given_is_used_as_it_is():
    from dvstear.sim import DVRKTwin

    twin = DVRKTwin(setup="C", seed=5)
    src = open_sources("sim", SourceConfig(twin=twin, video=False))
    assert src.twin is twin and src.video is None
    with pytest.raises(SourceError, match="no video"):
        src.require_video()


def test_ros1_and_ros2_never_share_a_process():
    """After ROS 2's message packages are loaded, ROS 1 refuses clearly (and the other way round)."""
    code = (
        "import sys\n"
        "from dvstear.sources.base import SourceError\n"
        "first, second = sys.argv[1], sys.argv[2]\n"
        "if first == 'ros2':\n"
        "    import rclpy, std_msgs.msg\n"
        "    from dvstear.sources.ros1 import _rospy as load\n"
        "else:\n"
        "    from dvstear.sources.ros1 import _rospy\n"
        "    _rospy()\n"
        "    from dvstear.sources.ros2 import require_rclpy as load\n"
        "try:\n"
        "    load()\n"
        "except SourceError as exc:\n"
        "    print('refused:', exc)\n"
    )
    for first, second in (("ros2", "ros1"), ("ros1", "ros2")):
        done = subprocess.run([sys.executable, "-c", code, first, second], capture_output=True, text=True, timeout=60)
        if "No module named" in done.stderr:
            pytest.skip(f"{first} absent here")
        assert "refused:" in done.stdout and "cannot share a process" in done.stdout, (first, done.stdout, done.stderr)
