"""``scripts/sweep.py -- stability``: the reduced hard-case catalogue, run in-process as CI runs it,
and the scoring it rests on (exact reference, ambiguity, mismatch counting)."""
import importlib.util
import json
from decimal import Context, Decimal, localcontext
from pathlib import Path

import numpy as np
import pytest

from raycomplex_addon.core import Hits, build, make_rays, user_scene
from raycomplex_addon.core.measure import exact, stability
from raycomplex_addon.core.model.hard_cases import FAMILIES, catalogue

ROOT = Path(__file__).resolve().parents[2]


def sweep_main(args):
    spec = importlib.util.spec_from_file_location("sweep_script", ROOT / "scripts" / "sweep.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    try:
        return module.main(["sweep.py", "--", *args])
    except SystemExit as exc:
        return exc.code


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("stability")
    code = sweep_main(["stability", "--reduced", "--out", str(out)])
    return code, json.loads((out / "results.json").read_text()), (out / "report.md").read_text(), out


CASES = [(f, dt) for f in FAMILIES for dt in stability.DTYPES]


@pytest.mark.parametrize("family,dtype", CASES)
def test_reduced_catalogue_has_no_mismatch(report, family, dtype):
    _, results, _, _ = report
    rows = [r for r in results["rows"] if r["family"] == family and r["dtype"] == dtype]
    assert len(rows) == sum(len(v) for v in stability.OPTION_SETS.values())
    assert all(r["rays"] > 0 for r in rows if not r["error"])
    bad = stability.failed(rows)
    assert not bad, [(r["algorithm"], r["label"], r["mismatches"], r["error"], r.get("bad_rays")) for r in bad]


def test_command_outputs_and_exit_code(report):
    code, results, md, out = report
    assert code == (1 if stability.failed(results["rows"]) else 0)
    assert [f["family"] for f in results["families"]] == list(FAMILIES)
    for f in FAMILIES:
        assert f"### {f}\n" in md
    assert md.count("| naive | default | float64 |") == len(FAMILIES)
    assert sorted(p.name for p in out.iterdir()) == ["report.md", "results.json"]  # no temporary file left


def test_bad_arguments_exit_2_with_one_line(capsys, tmp_path):
    for args in (["--algorithms", "nope"], ["--dtype", "float16"], ["--families", "x"], ["--bogus"]):
        assert sweep_main(["stability", *args]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error:") and "\n" not in err
    f = tmp_path / "file"
    f.write_text("")
    assert sweep_main(["stability", "--reduced", "--out", str(f)]) == 2


def one_sphere(o, d, c=(0.0, 0.0, 0.0), r=1.0, origin_sphere=-1):
    return user_scene(np.array([c], float), r), make_rays([o], [d], [origin_sphere])


def closed_form(expr):
    with localcontext(Context(prec=80)):
        return float(expr())


def test_reference_agrees_with_closed_forms():
    D = lambda x: Decimal(float(x))  # noqa: E731  (the exact value of a float)
    cases = [  # (origin, direction, centre, radius, exact t)
        ((-5.0, 0.6, 0.0), (1, 0, 0), (0, 0, 0), 1.0, lambda: 5 - (1 - D(0.6) ** 2).sqrt()),
        ((0.0, 0.0, 0.0), (1, 0, 0), (1e7, 0, 0), 1.0, lambda: D(1e7) - 1),
        ((0.0, 0.0, 0.0), (1, 0, 0), (1, 0, 0), 1e-6, lambda: 1 - D(1e-6)),
        ((0.25, 0.0, 0.0), (1, 0, 0), (0, 0, 0), 1.0, lambda: Decimal("0.75")),  # inside: the exit
        ((-1.0, 0.0, 0.0), (1, 0, 0), (0, 0, 0), 1.0, lambda: Decimal(2)),  # on the surface going in: the exit
        ((1e9 - 3, 1e9, 1e9), (1, 0, 0), (1e9, 1e9, 1e9), 1.0, lambda: Decimal(2)),
    ]
    for o, d, c, r, t in cases:
        sc, rays = one_sphere(o, d, c, r)
        ref = exact.reference(sc, rays)
        assert ref.index[0] == 0 and ref.t[0] == closed_form(t), (o, d, ref.t[0])
        assert not ref.ambiguous[0]
    # going out from the surface: the touch at t = 0 is no hit; the sphere it leaves is excluded by index
    for leaves in (-1, 0):
        ref = exact.reference(*one_sphere((1.0, 0, 0), (1, 0, 0), origin_sphere=leaves))
        assert ref.index[0] == -1 and not ref.ambiguous[0]
    ref = exact.reference(*one_sphere((-1.0, 0, 0), (1, 0, 0), origin_sphere=0))
    assert ref.index[0] == -1
    # a direction that is not of unit length: t in units of |d| = 1 (make_rays normalises it)
    ref = exact.reference(*one_sphere((-5.0, 0.0, 0.0), (3.0, 0.0, 0.0)))
    assert ref.t[0] == 4.0


def test_ambiguous_cases_are_classified():
    tangent = exact.reference(*one_sphere((-5.0, 1.0, 0.0), (1, 0, 0)))  # disc = 0 exactly
    assert tangent.ambiguous[0] and set(tangent.acceptable[0]) == {0, -1} and tangent.reason[0] == 1
    control = exact.reference(*one_sphere((-5.0, 1 + 1e-6, 0.0), (1, 0, 0)))
    assert not control.ambiguous[0] and control.index[0] == -1
    graze = exact.reference(*one_sphere((-5.0, 1 - 1e-13, 0.0), (1, 0, 0)))
    assert graze.ambiguous[0] and graze.index[0] == 0
    # two spheres touching inside at x = -2, entered there together: a tie between different spheres
    sc = user_scene(np.array([[-3.0, 0, 0], [-2.5, 0, 0]]), np.array([1.0, 0.5]))
    tie = exact.reference(sc, make_rays([[-1.5, 0, 0]], [[-1, 0, 0]]))
    assert tie.ambiguous[0] and set(tie.acceptable[0]) == {0, 1} and tie.reason[0] == 2 and tie.index[0] == 0
    # identical spheres: the lowest index, decided
    dup = user_scene(np.zeros((3, 3)), 1.0)
    ref = exact.reference(dup, make_rays([[-5.0, 0, 0]], [[1, 0, 0]], [-1]))
    assert ref.index[0] == 0 and not ref.ambiguous[0]
    ref = exact.reference(dup, make_rays([[-1.0, 0, 0]], [[1, 0, 0]], [0]))  # leaves 0: its twin 1 at its exit
    assert ref.index[0] == 1 and ref.t[0] == 2.0
    # one ulp outside a surface, going out: either the touch or nothing
    ulp = exact.reference(*one_sphere((np.nextafter(1.0, 2.0), 0.0, 0.0), (1, 0, 0)))
    assert ulp.ambiguous[0] and ulp.index[0] == -1 and 0 in ulp.acceptable[0] and ulp.reason[0] == 4


def test_scoring_counts_a_wrong_answer():
    case, = catalogue(True, ["duplicates"])
    ref = exact.reference(case.scene, case.rays)
    ids = np.arange(len(case.rays))
    naive = build("naive", case.scene, workers=1).intersect(case.rays)
    row = stability.score(ref, ids, naive, naive, "float64", case.scene.radii)
    assert row["mismatches"] == 0 and row["ambiguous"] == int(ref.ambiguous.sum()) > 0
    clear = np.flatnonzero(~ref.ambiguous & (ref.index >= 0))
    wrong = Hits(naive.t.copy(), naive.index.copy(), naive.tests, naive.steps)
    wrong.index[clear[0]] = (wrong.index[clear[0]] + 1) % case.scene.n  # another sphere
    wrong.t[clear[1]] *= 1 + 1e-6  # the right sphere, t off by 1e-6
    wrong.index[clear[2]], wrong.t[clear[2]] = -1, np.inf  # a miss
    amb = np.flatnonzero(ref.ambiguous)[0]
    wrong.index[amb] = next(j for j in range(case.scene.n) if j not in ref.acceptable[amb])  # not an acceptable one
    got = stability.score(ref, ids, wrong, naive, "float64", case.scene.radii)
    assert got["mismatches"] == 4 and got["vs_naive"] == 3 and got["vs_exact"] == 2
    # float32: the float32 brute force is the reference
    n32 = build("naive", case.scene, dtype="float32", workers=1).intersect(case.rays)
    w32 = Hits(n32.t, n32.index.copy(), n32.tests, n32.steps)
    w32.index[:2] = -3
    assert stability.score(ref, ids, w32, n32, "float32", case.scene.radii)["mismatches"] == 2


def test_the_prefilter_keeps_every_pair_that_matters():
    rng = np.random.default_rng(4)
    c = rng.uniform(-3, 3, (30, 3))
    sc = user_scene(c, rng.uniform(0.2, 1.0, 30))
    o = rng.uniform(-4, 4, (60, 3))
    target = c[rng.integers(0, 30, 60)] + sc.radii[rng.integers(0, 30, 60), None] * np.array([1.0, 0, 0])
    rays = make_rays(o, np.where(rng.random((60, 1)) < 0.5, target - o, rng.normal(size=(60, 3))))
    ri, si = exact.candidate_pairs(sc, rays)
    kept = set(zip(ri.tolist(), si.tolist()))
    ctx = Context(prec=exact.DIGITS)
    for i in range(60):
        for j in range(30):
            e, alts = exact.pair_outcomes(rays.origins[i].tolist(), rays.directions[i].tolist(), c[j].tolist(), float(sc.radii[j]), ctx)
            if e < np.inf or alts:
                assert (i, j) in kept
    assert len(kept) < 0.5 * 60 * 30
