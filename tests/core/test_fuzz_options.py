"""Option fuzz (issue 11): CLI flags and spec values for every algorithm, zeros, negatives, NaN, inf,
huge and tiny numbers, bad words.  Each case either answers like the brute force (exit 0) or is
refused with one line naming the value (exit 2); never a traceback, a hang (``CASE_SECONDS``) or
more traced memory than ``CAP`` (every case runs with ``max_memory`` = CAP).

CI: a few hundred examples in all; HYPOTHESIS_PROFILE=soak: about 10^4 (the profile's max_examples
spread over the tests below).
"""
from __future__ import annotations

import contextlib
import io
import json
import math
import os
import signal
import subprocess
import sys
import tracemalloc

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from raycomplex_addon.core import ALGORITHMS, build, poisson_scene, random_rays
from raycomplex_addon.core.accelerator import Boolean, Bytes, Choice, Integer, MemoryLimitError, Number, OptionError, Point
from raycomplex_addon.core.algorithms.grid import Cells
from raycomplex_addon.core.sweep.spec import SpecError, parse_text
from test_options import ROOT, SWEEP, cli

CAP = 192 << 20  # [bytes] the memory limit of every case, and the traced peak it may reach (x 1.5)
CASE_SECONDS = 30  # a case still running after this is a hang
SOAK = settings().max_examples >= 10_000
PER_TEST = max(settings().max_examples // (2 * len(ALGORITHMS)), 1) if SOAK else 25
FUZZ = settings(max_examples=PER_TEST, deadline=None, derandomize=not SOAK,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large])

NUMBERS = st.one_of(st.sampled_from([0.0, -0.0, -1.0, 1e-300, 1e-9, 0.05, 0.1, 0.5, 1.0, 2.0, 7.5, 64.0, 65.0, 1e6, 1e300,
                                     math.nan, math.inf, -math.inf, 5e-324]),
                    st.floats(allow_nan=True, allow_infinity=True))
INTEGERS = st.one_of(st.sampled_from([0, -1, 1, 2, 3, 16, 41, 100, 2**31, 10**5, 10**12, -(2**63)]), st.integers(-5, 200))
WORDS = st.sampled_from(["", "maybe", "no", "yes", "1", "x,y", "nan", "1e3", "1.5", " 3 ", "true", "False", "exact", "weak",
                         "4G", "1K", "-1M"])


def values_for(opt, cli_text: bool):
    """Values of every kind, biased to the option's declared parser."""
    p = opt.type
    own = []
    if isinstance(p, Integer):
        own = [INTEGERS]
    elif isinstance(p, Number):
        own = [NUMBERS]
    elif isinstance(p, Boolean):
        own = [st.booleans(), st.sampled_from([0, 1, "maybe", "no", "TRUE"])]
    elif isinstance(p, Choice):
        own = [st.sampled_from(list(p.choices) + ["bogus", "EXACT", ""])]
    elif isinstance(p, Cells):
        own = [st.sampled_from([1, 4, 0, -1, 1000, 10**10, "2,3,4", "4,4", "0,1,1", "1,1,100000"]),
               st.lists(st.integers(-1, 12), min_size=1, max_size=4)]
    elif isinstance(p, Bytes):
        own = [st.sampled_from(["1", "1K", "64M", "4G", "0", "-1", "nan", "lots", "1T", 1, 2**70])]
    elif isinstance(p, Point):
        own = [st.lists(NUMBERS, min_size=2, max_size=4)]
    anything = st.one_of(NUMBERS, INTEGERS, WORDS, st.booleans())
    s = st.one_of(*own, anything) if own else anything
    if cli_text:
        return s.map(lambda v: ",".join(map(str, v)) if isinstance(v, list) else str(v))
    return s


def option_draws(name: str, cli_text: bool):
    opts = {k: o for k, o in ALGORITHMS[name].all_options().items() if not (cli_text and k == "eye")}
    if not cli_text:
        opts.pop("max_memory")
    return st.dictionaries(st.sampled_from(sorted(opts)), st.nothing(), max_size=0).flatmap(
        lambda _: st.fixed_dictionaries({}, optional={k: values_for(o, cli_text) for k, o in opts.items()}))


class Hang(Exception):
    pass


@contextlib.contextmanager
def guarded():
    """A per-case wall-time cap (SIGALRM) and the traced memory peak, checked at the end."""
    def alarm(signum, frame):
        raise Hang(f"case still running after {CASE_SECONDS} s")
    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(CASE_SECONDS)
    tracemalloc.start()
    try:
        yield
        peak = tracemalloc.get_traced_memory()[1]
        assert peak <= 1.5 * CAP, f"traced memory peak {peak / 2**20:.0f} MiB above the cap {CAP / 2**20:.0f} MiB"
    finally:
        tracemalloc.stop()
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def scene_and_rays(name: str, n: int, c: float, seed: int):
    scene = poisson_scene(n=n, c=c, seed=seed)
    model = "eye" if ALGORITHMS[name].NEEDS_EYE else "volume"
    return scene, random_rays(scene, 64, model, seed=seed + 1)


def same_as_brute_force(name: str, scene, rays, options: dict) -> None:
    opts = dict(options)
    if ALGORITHMS[name].NEEDS_EYE:
        opts["eye"] = tuple(rays.eye.tolist())
    try:
        acc = build(name, scene, **opts)
    except MemoryLimitError:
        return  # refused in range: the CLI said so in one line (checked by the caller)
    got = acc.intersect(rays)
    ref = build("naive", scene, dtype=acc.options["dtype"], workers=1).intersect(rays)
    assert np.array_equal(got.index, ref.index), (name, opts)
    hit = ref.index >= 0
    np.testing.assert_array_equal(got.t[hit], ref.t[hit])


def flags_of(options: dict) -> list[str]:
    out = []
    for k, v in options.items():
        out += [f"--{k.replace('_', '-')}={v}"]  # "=": a value starting with "-" stays a value
    return out


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
@FUZZ
@given(data=st.data(), n=st.sampled_from([1, 7, 40]), c=st.sampled_from([5.0, 30.0]), seed=st.integers(0, 3))
def test_cli_flags_answer_like_the_brute_force_or_are_refused_in_one_line(name, data, n, c, seed):
    options = data.draw(option_draws(name, cli_text=True), label="flags")
    options.setdefault("max_memory", str(CAP))
    flags = flags_of(options)
    args = ["measure", "--algorithm", name, "--c", str(c), "--n", str(n), "--rays", "64", "--seed", str(seed),
            "--format", "json", *flags]
    with guarded():
        code, out, err = cli(*args)
        assert "Traceback" not in err and code in (0, 2), (args, code, err)
        event(f"exit {code}")
        if code == 2:
            lines = err.strip().splitlines()
            assert len(lines) == 1, err
            assert any(f"{v}" in lines[0] for v in options.values()) or "memory limit" in lines[0] \
                or "references" in lines[0], (args, lines[0])
            return
        rec = json.loads(out)
        assert rec["algorithm"] == name
        parsed = SWEEP.measure_parser(name).parse_args(args[1:])
        got = {k[4:]: v for k, v in vars(parsed).items() if k.startswith("opt_")}
        scene, rays = scene_and_rays(name, n, c, seed)
        same_as_brute_force(name, scene, rays, got)


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else ("-inf" if v == -math.inf else repr(v)))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return str(v)


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
@FUZZ
@given(data=st.data(), seed=st.integers(0, 3))
def test_spec_values_answer_like_the_brute_force_or_are_refused_in_one_line(name, data, seed):
    options = data.draw(option_draws(name, cli_text=False), label="options")
    options = {k: v for k, v in options.items() if not (isinstance(v, list) and not v)}
    if "eye" in options:  # the spec's eye is one point, never an axis
        options["eye"] = options["eye"]
    body = "".join(f"{k} = {toml_value(v)}\n" for k, v in options.items())
    origins = "eye" if ALGORITHMS[name].NEEDS_EYE else "volume"
    text = (f'[scene]\nc = 10.0\nn = 30\n[rays]\ncount = 64\norigins = "{origins}"\n[[algorithm]]\nname = "{name}"\n'
            f'[algorithm.options]\nmax_memory = {CAP}\n{body}')
    with guarded():
        try:
            spec = parse_text(text, "fuzz.toml")
        except SpecError as exc:
            event("refused when read")
            msg = str(exc)
            assert "\n" not in msg and msg.startswith("fuzz.toml:"), msg
            assert any(f"{k}" in msg for k in options), (options, msg)
            return
        event("accepted")
        scene = poisson_scene(n=30, c=10.0, seed=seed)
        rays = random_rays(scene, 64, origins, seed=seed)
        for cell in spec.cells:
            opts = {k: tuple(v) if isinstance(v, list) else v for k, v in cell.options.items()}
            try:
                same_as_brute_force(name, scene, rays, opts)
            except (OptionError, ValueError) as exc:  # e.g. the octree's reference cap: one line naming options
                assert "\n" not in str(exc) and any(k in str(exc) for k in opts), str(exc)


@pytest.mark.parametrize("args, needle", [
    (["measure", "--algorithm", "provocative", "--c", "5", "--n", "50", "--rays", "20", "--first-chunk", "0"], "first_chunk='0'"),
    (["measure", "--algorithm", "grid", "--c", "5", "--n", "50", "--rays", "20", "--resolution", "explicit",
      "--cells", "1000", "--max-memory", "1G"], "cells=(1000, 1000, 1000)"),
    (["measure", "--algorithm", "naive", "--c", "5", "--n", "50", "--rays", "20", "--radius", "1e-300"], "r=1e-300"),
    (["measure", "--algorithm", "ray_coherence", "--c", "5", "--n", "50", "--rays", "20", "--lazy", "maybe"], "'maybe'"),
    (["demo", "--c", "nan", "--n", "50", "--rays", "10"], "c=nan"),
])
def test_real_subprocesses_exit_2_with_one_line(args, needle):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "sweep.py"), "--", *args], capture_output=True,
                       text=True, timeout=120, env=env)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and needle in lines[0] and "Traceback" not in p.stderr, p.stderr
