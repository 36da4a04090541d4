"""Real ROS for the backend tests: a roscore on a free port (ROS 1), a ROS_DOMAIN_ID per test (ROS 2).

Skipped, saying why, where a ROS version is absent. ROS 2 discovery is kept on this machine
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``): no multicast leaves it.
"""

from __future__ import annotations

import itertools
import os
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field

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


def _worker_index() -> int:
    name = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    return int(name[2:]) if name[2:].isdigit() else 0


# Each test gets its own ROS 2 domain: tests of different workers, and successive tests of one
# worker (whose nodes may still be winding down), never hear each other. 0..232 are valid.
_domains = itertools.count(20 + 50 * (_worker_index() % 4))


@dataclass
class RosEnv:
    """One ROS version, set up for a test: ``kind`` (ros1/ros2), the environment for child processes."""

    kind: str
    env: dict[str, str]
    extra: dict[str, object] = field(default_factory=dict)

    @property
    def flag(self) -> str:
        return "--" + self.kind

    def start_twin(self, *args: str) -> subprocess.Popen:
        """``dvstear sim --ros1|--ros2 ...`` in its own process (a separate ROS node).

        Its output goes to a log file, never to a pipe nobody reads (a full pipe would stall the node).
        """
        import tempfile

        cmd = [sys.executable, "-m", "dvstear.cli.main", "sim", self.flag, *args]
        log = tempfile.NamedTemporaryFile(prefix=f"dvstear-twin-{self.kind}-", suffix=".log", delete=False)  # noqa: SIM115
        return subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT)

    def run(self, fn, *args, timeout_s: float = 300.0):
        """``fn(*args)`` in a fresh interpreter, its result (or exception) back here.

        ROS 1 and ROS 2 name their message packages alike, so one process speaks one ROS version
        (:mod:`dvstear.sources.ros1`): each test's ROS part runs in its own process, spawned (not
        forked: this worker may hold GL contexts and threads). ``fn`` is a module-level function.
        """
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
            return pool.submit(fn, *args).result(timeout=timeout_s)


FASTDDS_TRANSPORTS = "UDPv4?sockets_size=4194304"


@pytest.fixture
def ros2_domain(monkeypatch):
    """A fresh ROS_DOMAIN_ID for this test (in this process and its children), discovery on localhost."""
    try:
        import rclpy  # noqa: F401
    except ImportError:
        pytest.skip("ROS 2 absent: no rclpy (make setup installs ROS 2 Jazzy's wheels into .venv)")
    domain = next(_domains)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    # Fast DDS's default 208 KiB UDP socket buffers lose most of a 640x360 image's fragments on a busy
    # machine; 4 MiB (this machine's net.core.rmem_max) keeps them
    monkeypatch.setenv("FASTDDS_BUILTIN_TRANSPORTS", FASTDDS_TRANSPORTS)
    return domain


@pytest.fixture(params=["ros1", "ros2"])
def ros(request) -> RosEnv:
    """Each ROS test runs once over ROS 1 (a real roscore) and once over ROS 2 (its own domain)."""
    if request.param == "ros1":
        core = request.getfixturevalue("roscore")
        return RosEnv("ros1", core["env"])
    domain = request.getfixturevalue("ros2_domain")
    return RosEnv("ros2", {**os.environ}, {"domain": domain})
