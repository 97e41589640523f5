"""The real-Blender lane's one run of run.sh per session, shared by its test files."""
import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
OUT = Path(os.environ.get("RAYCOMPLEX_REALBLENDER_OUT") or ROOT / "build" / "realblender")


@pytest.fixture(scope="session")
def lane_out():
    """run.sh's output folder, made fresh by this session (never an older run's)."""
    proc = subprocess.run(["bash", str(HERE / "run.sh"), str(OUT)], capture_output=True, text=True,
                          stdin=subprocess.DEVNULL, timeout=3600)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    return OUT
