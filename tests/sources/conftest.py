"""A real roscore on a free port for the ROS 1 tests (skipped, saying why, where ROS 1 is absent)."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time

import pytest


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def roscore():
    """Starts ``roscore -p <free port>``, points ROS_MASTER_URI at it, stops it at the end."""
    try:
        import rosgraph
    except ImportError:
        pytest.skip("ROS 1 absent: no rospy/rosgraph (make setup installs Debian's python3-rospy)")
    exe = shutil.which("roscore")
    if exe is None:
        pytest.skip("ROS 1 absent: no roscore on PATH (Debian package ros-core)")
    port = _free_port()
    uri = f"http://127.0.0.1:{port}"
    env = {**os.environ, "ROS_MASTER_URI": uri, "ROS_HOSTNAME": "127.0.0.1", "ROS_LOG_DIR": "/tmp/dvstear-roslog"}
    proc = subprocess.Popen([exe, "-p", str(port)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    import rosgraph

    deadline = time.monotonic() + 30
    while not rosgraph.is_master_online(master_uri=uri):
        if time.monotonic() > deadline or proc.poll() is not None:
            proc.kill()
            pytest.fail("roscore did not come up within 30 s")
        time.sleep(0.2)
    os.environ.update({"ROS_MASTER_URI": uri, "ROS_HOSTNAME": "127.0.0.1", "ROS_LOG_DIR": "/tmp/dvstear-roslog"})
    yield {"uri": uri, "env": env}
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()


def start_twin(roscore, *args: str) -> subprocess.Popen:
    """``dvstear sim --ros1 ...`` in its own process (a separate ROS node)."""
    cmd = [sys.executable, "-m", "dvstear.cli.main", "sim", "--ros1", *args]
    return subprocess.Popen(cmd, env=roscore["env"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
