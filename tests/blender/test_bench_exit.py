"""``scripts/bench.py``'s Blender cases leave on their own under the bpy wheel (issue 15).

The wheel can hang at interpreter exit after the records are printed (as the test lane's conftest
says); bench.py then flushes and calls ``os._exit``, as the lane does.  Before that fix this run
printed its three records and was still running when the timeout killed it."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TIMEOUT_S = 120  # the case itself takes about 2 s (import bpy included); the hang never ends


def test_a_blender_case_prints_its_json_and_exits(subprocess_env):
    cmd = [sys.executable, str(ROOT / "scripts" / "bench.py"), "--", "blender-scatter", "--quick", "--json-only"]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, env=subprocess_env, stdin=subprocess.DEVNULL,
                           timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"bench.py did not exit within {TIMEOUT_S} s; stdout: {exc.stdout!r}")
    assert p.returncode == 0, p.stdout + p.stderr
    records = [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]
    cases = [r for r in records if "header" not in r]
    assert "header" in records[0] and len(cases) == 3  # three attempts
    assert all(r["case"] == "blender-scatter" and r["n"] == 100_000 and r["seconds"] > 0 for r in cases)
