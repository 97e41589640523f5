"""Sweeps under faults and load: a SIGKILLed parent takes its pool workers with it, two runs into
one folder never compute a cell twice, and results files get the user's umask (issue 11)."""
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from raycomplex_addon.core.sweep import parse_text
from raycomplex_addon.core.sweep.execute import run_sweep
from raycomplex_addon.core.sweep.store import LOCK_NAME, DirectoryInUse, Store

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = str(ROOT / "scripts" / "sweep.py")
LINUX = sys.platform.startswith("linux")

# 8 cells in 8 structure groups, about a second each on a loaded 2-core machine
# slow enough (NumPy backend: about 0.5 s a cell) that a second process, started after the first
# cell, finds the run still going: the compiled grid finished all 8 cells before it had started
SLOW = textwrap.dedent("""\
    [sweep]
    seed = 3
    [scene]
    c = [2.0, 20.0]
    n = [1000, 2000, 3000, 4000]
    [rays]
    count = 150000
    [[algorithm]]
    name = "grid"
    [algorithm.options]
    backend = "numpy"
    """)

TINY = textwrap.dedent("""\
    [sweep]
    seed = 1
    [scene]
    c = [5.0, 20.0]
    n = 60
    [rays]
    count = 100
    [[algorithm]]
    name = "naive"
    """)


def sweep(spec, out, *args):
    return subprocess.Popen([sys.executable, SCRIPT, "--", "run", str(spec), "--out", str(out), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for(cond, timeout=60.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def children(pid):
    """Pids of the live (not zombie) children of ``pid``, from /proc."""
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()
            if fields[0] != "Z" and int(fields[1]) == pid:
                found.append(int(d.name))
    return found


def alive(pid):
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2:].split()[0] != "Z"


def computed(stderr):
    """Cells this run computed: with stderr not a terminal the progress bar writes one line per
    finished cell."""
    return len(re.findall(r"^\[[#.]+\] \d+/\d+ cells", stderr, flags=re.M))


def cell_files(out):
    return list((out / "cells").glob("*.json"))


@pytest.mark.skipif(not LINUX, reason="finds the workers through /proc")
def test_pool_workers_die_with_a_sigkilled_parent_and_a_rerun_resumes(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SLOW)
    out = tmp_path / "out"
    proc = sweep(spec, out, "--workers", "2")
    try:
        wait_for(lambda: len(children(proc.pid)) >= 2 and cell_files(out), what="2 pool workers and a finished cell")
        workers = children(proc.pid)
        proc.kill()  # SIGKILL: the parent runs no clean-up at all
        proc.wait(timeout=10)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(alive(w) for w in workers):
            time.sleep(0.05)
        left = [w for w in workers if alive(w)]
    finally:
        if proc.poll() is None:
            proc.kill()
    for w in left:  # do not leave them behind when the test fails
        os.kill(w, signal.SIGKILL)
    assert not left, f"pool workers {left} outlived their SIGKILLed parent {proc.pid} by 5 s"
    kept = len(cell_files(out))
    assert 1 <= kept < 8
    # the lock died with the process: the re-run neither waits nor refuses, it resumes
    again = sweep(spec, out, "--workers", "2", "--no-wait")
    _, err = again.communicate(timeout=120)
    assert again.returncode == 0, err
    assert f"resuming: {kept} of 8 cells" in err and computed(err) == 8 - kept
    assert len(json.loads((out / "results.json").read_text())) == 8


def test_two_runs_into_one_folder_compute_every_cell_once(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SLOW)
    out = tmp_path / "out"
    first = sweep(spec, out, "--workers", "1")
    try:
        wait_for(lambda: cell_files(out), what="the first run's first cell")
        second = sweep(spec, out, "--workers", "1")
        err1 = first.communicate(timeout=180)[1]
        err2 = second.communicate(timeout=180)[1]
    finally:
        for p in (first, locals().get("second")):
            if p is not None and p.poll() is None:
                p.kill()
    assert first.returncode == 0 and second.returncode == 0, err1 + err2
    assert computed(err1) + computed(err2) == 8, (computed(err1), computed(err2))
    assert f"in use by another sweep (pid {first.pid})" in err2 and "resuming: 8 of 8 cells" in err2
    assert len(json.loads((out / "results.json").read_text())) == 8


def test_a_run_that_must_not_wait_names_the_pid_holding_the_folder(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(TINY)
    out = tmp_path / "out"
    with Store(out).lock():
        assert (out / LOCK_NAME).read_text().strip() == str(os.getpid())
        if LINUX or sys.platform == "darwin":
            p = subprocess.run([sys.executable, SCRIPT, "--", "run", str(spec), "--out", str(out), "--no-wait"],
                               capture_output=True, text=True, timeout=60)
            lines = p.stderr.strip().splitlines()
            assert p.returncode == 2 and len(lines) == 1, p.stderr
            assert f"{out} is in use by another sweep (pid {os.getpid()})" in lines[0]
            assert not cell_files(out)
    # released: the same run now goes through
    rows = run_sweep(parse_text(TINY, "t.toml"), out, workers=1, report=False, note=lambda s: None, wait=False)
    assert len(rows) == 2


def test_the_lock_is_exclusive_between_open_files(tmp_path):
    """Two locks on one folder in one process conflict too (flock works per open file), so two
    sweeps in two threads of one Blender session cannot share a folder either."""
    pytest.importorskip("fcntl")
    with Store(tmp_path).lock():
        with pytest.raises(DirectoryInUse, match=f"pid {os.getpid()}"):
            with Store(tmp_path).lock(wait=False):
                pass
    with Store(tmp_path).lock(wait=False):
        pass


@pytest.mark.skipif(os.name != "posix", reason="POSIX file modes")
@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_results_files_follow_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        run_sweep(parse_text(TINY, "t.toml"), tmp_path / "out", workers=1, report=True, note=lambda s: None)
    finally:
        os.umask(old)
    files = [p for p in (tmp_path / "out").rglob("*") if p.is_file()]
    names = {p.name for p in files}
    assert {"results.json", "results.csv", "manifest.json", "report.md"} <= names
    assert len(cell_files(tmp_path / "out")) == 2
    modes = {str(p.relative_to(tmp_path)): oct(p.stat().st_mode & 0o777) for p in files}
    assert set(modes.values()) == {oct(0o666 & ~umask)}, modes


def _pool_owner(queue, pdeathsig):
    """A sweep-like parent: a pool of 2 workers with the sweep's initializer, then it waits."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from raycomplex_addon.core.sweep import execute
    if not pdeathsig:
        execute._set_pdeathsig = lambda sig: False  # only the watchdog thread is left
    pool = ProcessPoolExecutor(max_workers=2, initializer=execute.die_with_parent)
    list(pool.map(_pid_after, [0.1, 0.1]))  # under fork, every worker starts at the first submit
    queue.put(sorted(p.pid for p in multiprocessing.active_children()))
    time.sleep(120)


def _pid_after(seconds):
    time.sleep(seconds)
    return os.getpid()


@pytest.mark.skipif(not LINUX, reason="the fork start method and /proc")
@pytest.mark.parametrize("pdeathsig", [True, False], ids=["prctl", "watchdog-only"])
def test_each_guard_alone_ends_the_workers_of_a_killed_parent(pdeathsig):
    import multiprocessing
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    owner = ctx.Process(target=_pool_owner, args=(queue, pdeathsig))
    owner.start()
    try:
        workers = queue.get(timeout=60)
        assert len(workers) == 2 and all(alive(w) for w in workers)
    finally:
        os.kill(owner.pid, signal.SIGKILL)
        owner.join(10)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 5 and any(alive(w) for w in workers):
        time.sleep(0.02)
    left = [w for w in workers if alive(w)]
    for w in left:
        os.kill(w, signal.SIGKILL)
    assert not left, f"workers {left} outlived their killed parent"
