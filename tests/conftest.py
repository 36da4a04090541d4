"""Shared fixtures: seeded randomness and the real reference data beside the checkout."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

#: ../shared/data relative to the repository root (override with DVSTEAR_SHARED_DATA).
SHARED_DATA = Path(
    os.environ.get("DVSTEAR_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data")
)


def shared_data(*parts: str) -> Path:
    """Path under ../shared/data, or skip the test saying clearly that the data set is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"reference data absent: {path} not found (expected ../shared/data beside the checkout)")
    return path


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def random_transform(rng: np.random.Generator, scale_m: float = 0.5) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    out = np.eye(4)
    out[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    out[:3, 3] = rng.uniform(-scale_m, scale_m, 3)
    return out


def write_hand_eye_pairs(
    path: Path, rng: np.random.Generator, X: np.ndarray, n: int = 12, misreading: str = "none"
) -> None:
    """``calibrate hand-eye``'s CSV of ``n`` exact pose pairs with hand-eye ``X`` (eye in hand), the
    quaternions in ``w, x, y, z`` order (``misreading="wxyz"``) or positions in mm (``"mm"``) if asked."""
    from dvstear.cli.calibrate import HAND_EYE_COLUMNS
    from dvstear.geometry.transforms import invert, pq_xyzw_from_transform

    Y = random_transform(rng, 0.3)
    lines = [",".join(HAND_EYE_COLUMNS)]
    for _ in range(n):
        h = random_transform(rng, 0.2)
        row: list[float] = []
        for T in (h, invert(X) @ invert(h) @ Y):
            t, q = pq_xyzw_from_transform(T)
            if misreading == "wxyz":
                q = np.r_[q[3], q[:3]]
            if misreading == "mm":
                t = t * 1000.0
            row += [*t, *q]
        lines.append(",".join(repr(float(v)) for v in row))
    path.write_text("\n".join(lines) + "\n")


def session_shared_dir(tmp_path_factory: pytest.TempPathFactory, name: str) -> Path:
    """A folder shared by every worker of this test session (xdist), and by nothing else."""
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    path = root / f"shared-{name}"
    path.mkdir(exist_ok=True)
    return path


@pytest.fixture(scope="session")
def twin_calibration_a(tmp_path_factory):
    """``calibrate_twin("A")`` (paper protocol: 20 board views, 31 + 10 ECM poses, 8 + 8 touches) and its rig.

    Computed once per test session: the first worker that needs it computes it under a file lock,
    the others wait for it and read it (the run takes minutes on llvmpipe).
    """
    import fcntl
    import pickle

    from dvstear.calibration.rig import Rig
    from dvstear.eval.twin_calibration import calibrate_twin

    root = session_shared_dir(tmp_path_factory, "twin-calibration-A")
    with (root / ".lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = root / "report.pickle"
        if not done.exists():
            # the paper's counts; 640x360 per eye keeps the render time of the test suite in bounds
            report = calibrate_twin(
                "A",
                n_fit=31,
                n_test=10,
                board_views=20,
                resolution=(640, 360),
                frames_per_pose=2,
                rig=Rig(root / "rig"),
            )
            tmp = root / "report.pickle.part"
            tmp.write_bytes(pickle.dumps(report))
            tmp.rename(done)
        report = pickle.loads(done.read_bytes())
    return report, Rig(root / "rig")


@pytest.fixture(scope="session")
def demo_quick(tmp_path_factory):
    """``dvstear demo --quick --out DIR`` (realistic profile, estimated calibrations, the endoscope
    moving): its JSON summary and DIR (with DIR/rig and DIR/expert). Once per test session, under a
    file lock shared by the workers, like :func:`twin_calibration_a`."""
    import fcntl
    import json
    import subprocess
    import sys

    root = session_shared_dir(tmp_path_factory, "demo-quick")
    with (root / ".lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = root / "summary.stdout.json"
        if not done.exists():
            out = subprocess.run(
                [sys.executable, "-m", "dvstear.cli.main", "demo", "--quick", "--out", str(root / "demo"), "--json"],
                capture_output=True,
                text=True,
                timeout=900,
            )
            assert out.returncode == 0, out.stderr[-3000:]
            (root / "summary.stdout.part").write_text(out.stdout)
            (root / "summary.stdout.part").rename(done)
        doc = json.loads(done.read_text())
    return doc, root / "demo"


#: ``benchmarks/bench_kinematics.py``'s single-vector PSM FK rate on the machine BENCHMARKS.md
#: names (2 cores, Debian 12), and the whole suite's time there with ``make test``'s workers (3 on
#: 2 cores) and an empty cache (see the README's "Testing")
REFERENCE_FK_PER_S = 70000.0
REFERENCE_SUITE_S = 255.0
#: the same for ``make test-quick`` (the cases not marked slow)
REFERENCE_QUICK_S = 60.0


def _fk_rate(seconds: float = 0.3) -> float:
    import time

    from dvstear.kinematics import load_psm

    psm = load_psm("psm-si")
    q = np.random.default_rng(0).uniform(psm.chain.lower, psm.chain.upper, size=(256, 6))
    psm.fk(q[0])
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        psm.fk(q[n % 256])
        n += 1
    return n / (time.perf_counter() - start)


def pytest_report_header(config: pytest.Config) -> list[str]:
    """One line: how fast this machine is against the reference, and how long the suite should take."""
    try:
        rate = _fk_rate()
    except Exception as exc:  # a header must not stop the suite
        return [f"dvstear: speed probe failed ({exc})"]
    slow = REFERENCE_FK_PER_S / rate
    workers = config.getoption("numprocesses", None) or 1
    workers = workers if isinstance(workers, int) else 3
    reference = REFERENCE_QUICK_S if "not slow" in (config.getoption("markexpr", "") or "") else REFERENCE_SUITE_S
    # the reference ran 3 workers on 2 cores: no more workers than cores leave a core idle at
    # times (about 1.2x the time), one worker about 2x; more cores than 2 it does not count on
    factor = 2.0 if workers == 1 else 1.2 if workers <= (os.cpu_count() or 1) else 1.0
    expected = reference * max(slow, 0.5) * factor
    verdict = (
        f"this machine is {slow:.1f}x slower than the reference: expect about {expected / 60:.0f} min"
        if slow > 1.5
        else f"this machine runs at {1 / slow:.1f}x the reference speed: expect about {expected / 60:.0f} min"
    )
    return [f"dvstear: PSM FK {rate:.0f}/s (reference {REFERENCE_FK_PER_S:.0f}/s); {verdict} with {workers} worker(s)"]


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list[pytest.Item]) -> None:
    """The modules with long cases (marked ``slow``) first, each module kept whole (its fixtures are
    made once): with two workers taking cases as they free up, a long case started last keeps one
    worker busy alone at the end (longest first packs them)."""
    long_modules = {item.module for item in items if item.get_closest_marker("slow")}
    order = {id(item): k for k, item in enumerate(items)}
    items.sort(key=lambda item: (0 if item.module in long_modules else 1, order[id(item)]))
