"""Sweeps on a Dask cluster started as a user starts one: ``dask scheduler`` and ``dask worker`` as
separate processes of this venv, which import the project through its install (tools/bootstrap.sh
installs it editable into both venvs), not through the test's sys.path (issue 11)."""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed", reason="dask[distributed] is not installed in this venv")

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = str(ROOT / "scripts" / "sweep.py")
DASK = [sys.executable, "-m", "dask"]  # what .venv/*/bin/dask runs

SPEC = textwrap.dedent("""\
    [sweep]
    seed = 4
    [scene]
    c = [3.0, 30.0]
    n = 300
    [rays]
    count = 800
    [[algorithm]]
    name = "grid"
    [[algorithm]]
    name = "naive"
    """)
KEYS = ("cell", "algorithm", "c", "n", "N_I_mean", "N_I_ci95", "hit_rate", "steps_mean", "memory_bytes", "rays", "spheres")


def clean_env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env.update(PYTHONNOUSERSITE="1", **extra)
    return env


def installed_checkout():
    """Where this venv's own install of the project points (None: not installed), seen from a
    folder without the project and without PYTHONPATH, as a dask process sees it."""
    p = subprocess.run([sys.executable, "-c", "import raycomplex_addon; print(raycomplex_addon.__file__)"],
                       capture_output=True, text=True, cwd="/", env=clean_env(), timeout=60)
    return Path(p.stdout.strip()).resolve().parents[1] if p.returncode == 0 else None


# An environment that cannot import the project: no site initialisation (-S) skips the editable
# install's .pth hook, PYTHONPATH still gives dask and its dependencies (this process's path
# without any folder holding the project), the cwd has no project.
NO_PROJECT = ["-S"]
NO_PROJECT_ENV = clean_env(PYTHONPATH=os.pathsep.join(
    p for p in dict.fromkeys(sys.path) if p and not (Path(p) / "raycomplex_addon").exists()
    and Path(p).resolve() != ROOT / "tests" / "core"))


class Cluster:
    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []

    def start(self, args, env, python_flags=()):
        log = open(self.tmp / f"proc{len(self.procs)}.log", "w")
        cmd = [DASK[0], *python_flags, *DASK[1:], *args]
        p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=self.tmp, start_new_session=True)
        self.procs.append(p)
        return p

    def scheduler(self, env, python_flags=()) -> str:
        sf = self.tmp / f"scheduler{len(self.procs)}.json"
        p = self.start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(sf)],
                       env, python_flags)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and p.poll() is None:
            try:
                return json.loads(sf.read_text())["address"]
            except (OSError, ValueError, KeyError):
                time.sleep(0.1)
        raise AssertionError(f"the scheduler did not start: {(self.tmp / 'proc0.log').read_text()[-2000:]}")

    def workers(self, address, n, env, python_flags=()):
        p = self.start(["worker", address, "--nworkers", str(n), "--nthreads", "1", "--no-dashboard"], env, python_flags)
        with distributed.Client(address, timeout=30) as client:
            client.wait_for_workers(len(client.scheduler_info()["workers"]) + n, timeout=60)
        return p

    def stop(self, p):
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)  # the worker command's nanny and its worker processes
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()

    def close(self):
        for p in reversed(self.procs):
            self.stop(p)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A scheduler and two workers of this venv, importing this checkout through its install when
    that points here; else (a venv shared with other checkouts) through PYTHONPATH."""
    tmp = tmp_path_factory.mktemp("dask")
    here = installed_checkout() == ROOT
    if os.environ.get("CI"):
        assert here, f"{sys.prefix} does not import this checkout: run tools/bootstrap.sh (editable install)"
    env = clean_env() if here else clean_env(PYTHONPATH=str(ROOT))
    c = Cluster(tmp)
    try:
        c.address = c.scheduler(env)
        c.workers(c.address, 2, env)
        yield c
    finally:
        c.close()


def sweep(*args, timeout=180):
    return subprocess.run([sys.executable, SCRIPT, "--", "run", *args, "--quiet"], capture_output=True, text=True,
                          timeout=timeout)


def rows(out):
    return [{k: r.get(k) for k in KEYS} for r in json.loads((out / "results.json").read_text())]


@pytest.fixture
def spec(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(SPEC)
    return p


def test_a_sweep_on_separate_scheduler_and_worker_processes_equals_the_pool(cluster, spec, tmp_path):
    p = sweep(str(spec), "--out", str(tmp_path / "dask"), "--scheduler", cluster.address)
    assert p.returncode == 0, p.stderr
    q = sweep(str(spec), "--out", str(tmp_path / "pool"), "--workers", "2")
    assert q.returncode == 0, q.stderr
    assert len(rows(tmp_path / "dask")) == 4
    assert rows(tmp_path / "dask") == rows(tmp_path / "pool")


def test_a_worker_that_cannot_import_the_project_is_named_in_one_line(cluster, spec, tmp_path):
    bad = cluster.workers(cluster.address, 1, NO_PROJECT_ENV, NO_PROJECT)
    try:
        p = sweep(str(spec), "--out", str(tmp_path / "out"), "--scheduler", cluster.address)
    finally:
        cluster.stop(bad)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    assert "the Dask worker at tcp://127.0.0.1:" in lines[0] and "cannot import 'raycomplex_addon'" in lines[0]
    assert "README.md" in lines[0] and "pip install -e" in lines[0]
    assert not list((tmp_path / "out").glob("cells/*.json"))


def test_a_scheduler_that_cannot_import_the_project_gives_one_line(spec, tmp_path):
    c = Cluster(tmp_path)
    try:
        address = c.scheduler(NO_PROJECT_ENV, NO_PROJECT)
        p = sweep(str(spec), "--out", str(tmp_path / "out"), "--scheduler", address, timeout=120)
    finally:
        c.close()
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    assert f"the Dask scheduler at {address} cannot import 'raycomplex_addon'" in lines[0]
    assert "No module named 'raycomplex_addon'" in lines[0] and "README.md" in lines[0]
