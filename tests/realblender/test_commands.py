"""The README's headless commands (tests/realblender/commands.txt) under the real Blender 4.3.2
(`blender -b -P scripts/X.py -- ARGS`, numpy 2.2, the NumPy backend: Debian's Blender has no numba)
give the numbers the host's core venv gives for the same spelling (issues 14 and 15)."""
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent

sys.path.insert(0, str(HERE))
from lane import why_not_here  # noqa: E402

why_not = why_not_here()
pytestmark = pytest.mark.skipif(why_not is not None, reason=str(why_not))

# timings, the machine, and what depends on the backend by design (numba on the host, NumPy in
# Debian's Blender): the unbounded field's compiled walk keeps no block cache (memory and blocks 0)
IGNORED = {"seconds", "query_s", "build_s", "count_s", "rays_per_s", "query_us", "reference_s", "reference_rays_per_s",
           "float64_rays_per_s", "float32_rays_per_s", "first_call_s", "timings", "provenance", "environment",
           "backend", "memory_bytes", "memory_mb", "ratio_M", "command", "query_ratio", "cache_peak_bytes",
           "cache_blocks_drawn"}
# least-squares fits (LAPACK: Debian's and the wheels' differ in the last bits); every count is exact
FITTED = {"exponent", "A", "largest_n_8GB", "territories_exponent", "entries_exponent"}


def commands():
    for line in (HERE / "commands.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, script, args = (x.strip() for x in line.split("|"))
            yield name, script, args


def numbers(x):
    """``x`` without IGNORED keys, timing fits (``quantity`` a time) and a trajectory's seconds."""
    if isinstance(x, dict):
        return {k: (numbers([row[:2] for row in v]) if k == "trajectory" else numbers(v)) for k, v in x.items()
                if k not in IGNORED}
    if isinstance(x, list):
        return [numbers(v) for v in x if not (isinstance(v, dict) and v.get("quantity") in IGNORED)]
    return x


def differences(a, b, path="", key=None):
    """Where ``a`` and ``b`` differ: exact equality (NaN equals NaN), FITTED keys within 1e-12 relative."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{path}: keys {sorted(a.keys() ^ b.keys())}"]
        return [d for k in a for d in differences(a[k], b[k], f"{path}/{k}", k)]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} against {len(b)} items"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{path}[{i}]", key)]
    if isinstance(a, float) and isinstance(b, float):
        if (math.isnan(a) and math.isnan(b)) or a == b or (key in FITTED and math.isclose(a, b, rel_tol=1e-12)):
            return []
    elif a == b:
        return []
    return [f"{path}: {a!r} against {b!r}"]


def output(stdout: str, folder: Path | None):
    """What a command produced: its folder's results.json / records.json, else its stdout's JSON lines."""
    if folder is not None:
        for f in ("results.json", "records.json"):
            if (folder / f).is_file():
                return json.loads((folder / f).read_text())
        raise AssertionError(f"no results.json or records.json in {folder}")
    return [json.loads(line) for line in stdout.splitlines() if line.startswith(("{", "["))]


@pytest.mark.parametrize("name,script,args", list(commands()), ids=[c[0] for c in commands()])
def test_command_gives_the_core_venvs_numbers(lane_out, tmp_path, name, script, args):
    rc = (lane_out / f"cmd-{name}.rc").read_text().strip()
    assert rc == "0", (lane_out / f"cmd-{name}.log").read_text()[-3000:]
    folder = tmp_path / name if "{out}" in args else None
    argv = args.replace("{out}", str(folder)).split()
    host = subprocess.run([sys.executable, str(ROOT / "scripts" / script), "--", *argv], capture_output=True,
                          text=True, stdin=subprocess.DEVNULL, timeout=1800)
    assert host.returncode == 0, host.stderr[-3000:]
    mine = output(host.stdout, folder)
    theirs_file = next((lane_out / f"cmd-{name}.{f}" for f in ("results.json", "records.json")
                        if (lane_out / f"cmd-{name}.{f}").is_file()), None)
    theirs = json.loads(theirs_file.read_text()) if folder is not None and theirs_file else \
        output((lane_out / f"cmd-{name}.stdout").read_text(), None)
    assert mine, f"{name}: the host run produced no numbers"
    diff = differences(numbers(theirs), numbers(mine))
    assert not diff, f"{name}: real Blender against the core venv: {diff[:10]}"
