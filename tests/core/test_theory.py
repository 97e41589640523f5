"""The Poisson-model analysis (raycomplex_addon/core/theory): closed forms against integrals, the
paper's printed formulas against their corrections, and the predictions against simulation."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad

from raycomplex_addon.core import ALGORITHMS, build, make_rays, poisson_scene, random_rays, rho_from_c, theory
from raycomplex_addon.core.model.rays import unit_vectors
from raycomplex_addon.core.measure.stats import mean_ci
from raycomplex_addon.core.theory import grid as tgrid
from raycomplex_addon.core.theory import mixed, provocative as tp, voronoi

TABLE_C = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0)
ROOT = Path(__file__).resolve().parents[2]


# -- eq. 18 and the gamma function -----------------------------------------------------------------
@pytest.mark.parametrize("z", [0.001, 0.0375, 0.375, 1.0, 3.7, 12.0])
def test_upper_gamma_closed_form(z):
    direct = quad(lambda t: t**3 * math.exp(-t), z, math.inf, epsrel=1e-12)[0]
    assert theory.upper_gamma4(z) == pytest.approx(direct, rel=1e-10)
    assert theory.upper_gamma(4.0, z) == pytest.approx(direct, rel=1e-10)
    assert theory.upper_gamma(2.5, z) == pytest.approx(quad(lambda t: t**1.5 * math.exp(-t), z, math.inf, epsrel=1e-12)[0], rel=1e-9)


@pytest.mark.parametrize("c", TABLE_C)
def test_eq18_reduces_to_closed_form(c):
    rho = rho_from_c(c)
    a = theory.alpha(rho)
    assert theory.eq18_main(rho) == pytest.approx(8 / a**2 + 8 / a + 4 + 4 * a / 3, rel=1e-12)
    lo, hi = theory.eq18_bounds(rho)
    assert lo == pytest.approx(8 / a**2 + 8 / a + 4 + a / 3, rel=1e-12)
    assert hi == pytest.approx(8 / a**2 + 8 / a + 4 + 19 * a / 3 + 74 * a * a, rel=1e-12)


def test_eq18_matches_the_notes_values():
    # notes/algorithms.md: c = 0.5 % -> 571,026; 1 % -> 143,293; 5 % -> 5,906; 50 % -> 82.3 to 95.0
    for c, want in ((0.5, 571026), (1.0, 143293), (5.0, 5906)):
        assert round(theory.eq18_bounds(rho_from_c(c))[0]) == want
    lo, hi = theory.eq18_bounds(rho_from_c(50.0))
    assert (round(lo, 1), round(hi, 1)) == (82.3, 95.0)


@pytest.mark.parametrize("c", TABLE_C)
def test_eq19_lower_gamma_gives_no_bound(c):
    lo, hi = theory.eq18_bounds_lower_gamma(rho_from_c(c))
    assert lo < 0 and hi < theory.provocative_expected_tests(rho_from_c(c)) / 5


# -- the exact value against eq. 18, eqs. 16/17 ----------------------------------------------------
@pytest.mark.parametrize("c", TABLE_C)
def test_exact_integral_equals_closed_form(c):
    rho = rho_from_c(c)
    exact = theory.provocative_expected_tests(rho)
    assert theory.provocative_expected_tests_integral(rho, tol=1e-11) == pytest.approx(exact, rel=1e-9)
    assert theory.provocative_expected_tests_integral(rho, r=0.5, tol=1e-11) == pytest.approx(
        theory.provocative_expected_tests(rho, 0.5), rel=1e-9)


@pytest.mark.parametrize("c", TABLE_C)
def test_exact_value_is_alpha_third_below_eq18_lower_bound(c):
    """The true relation: exact = eq. 18 lower - alpha/3 < eq. 18 upper; the corrected bounds hold."""
    rho = rho_from_c(c)
    a = theory.alpha(rho)
    exact = theory.provocative_expected_tests(rho)
    lo, hi = theory.eq18_bounds(rho)
    assert lo - exact == pytest.approx(a / 3, rel=1e-6, abs=1e-9)
    assert exact < lo < hi
    clo, chi = theory.eq18_corrected(rho)
    assert clo == pytest.approx(exact, rel=1e-12) and exact < chi


@pytest.mark.parametrize("c", TABLE_C)
def test_eqs_16_17_as_printed_carry_the_free_eye_probability(c):
    rho = rho_from_c(c)
    a = theory.alpha(rho)
    exact = theory.provocative_expected_tests(rho)
    p17, p16 = theory.eq16_17_printed(rho, tol=1e-11)
    assert p17 == pytest.approx(math.exp(-4 * a / 3) * exact, rel=1e-8)
    assert p16 == pytest.approx(74 * a * a + 6 * a + math.exp(-4 * a / 3) * theory.eq18_main(rho), rel=1e-8)
    assert p17 < exact  # eq. 17 is a lower bound only because of the dropped mass


# -- eq. 13, 15 and V(R) ---------------------------------------------------------------------------
def test_eq13_printed_branches_do_not_meet_and_the_corrections_do():
    r = 1.3
    e = 1e-9
    printed = tp.v_eq13_printed(np.array([2 * r - e, 2 * r + e]), r)
    assert printed[0] == pytest.approx(5 * math.pi / 3 * r**3, rel=1e-6)
    assert printed[1] == pytest.approx(10 * math.pi / 3 * r**3, rel=1e-6)
    vol = theory.v(np.array([2 * r - e, 2 * r + e]), r, "volume")
    assert vol[0] == pytest.approx(vol[1], rel=1e-6)
    R = np.linspace(0, 5, 11)
    assert np.allclose(theory.v(R, r, "capsule"), 4 / 3 * math.pi * r**3 + math.pi * r * r * R)
    assert np.allclose(theory.v(R, r, "free"), math.pi * r * r * R)
    assert theory.v(0.0, r, "volume") == pytest.approx(0.0, abs=1e-12)


def test_volume_model_v_by_monte_carlo():
    """capsule minus lens: centres whose sphere the ray enters or leaves within [0, R]."""
    rng = np.random.default_rng(5)
    r, R = 1.0, 1.2
    p = rng.uniform(-r, R + r, (400000, 3)) * np.array([1, 1, 1])
    p[:, :2] = rng.uniform(-r, r, (p.shape[0], 2))
    box = (R + 2 * r) * (2 * r) ** 2
    rays = make_rays(np.zeros((p.shape[0], 3)), np.tile([0.0, 0.0, 1.0], (p.shape[0], 1)))
    from raycomplex_addon.core.geometry.kernel import pair_hits

    t = pair_hits(rays.origins, rays.directions, p, np.full(p.shape[0], r))
    est = box * np.mean(t <= R)
    se = box * math.sqrt(np.mean(t <= R) * (1 - np.mean(t <= R)) / p.shape[0])
    assert abs(est - float(theory.v(R, r, "volume"))) < 4 * se


@pytest.mark.parametrize("origin", ["free", "volume", "capsule"])
def test_f_t_is_the_density(origin):
    rho, r = rho_from_c(20.0), 1.0
    mass = quad(lambda R: float(theory.f_t(R, rho, r, origin)), 0, 2 * r)[0] + quad(
        lambda R: float(theory.f_t(R, rho, r, origin)), 2 * r, math.inf)[0]
    assert mass + tp.atom_at_zero(rho, r, origin) == pytest.approx(1.0, rel=1e-9)
    R, h = np.array([0.3, 1.1, 2.7]), 1e-6
    deriv = -(tp.survival(R + h, rho, r, origin) - tp.survival(R - h, rho, r, origin)) / (2 * h)
    assert np.allclose(theory.f_t(R, rho, r, origin), deriv, rtol=1e-6)
    printed = tp.f_t_eq15_printed(np.array([3.0]), rho, r)
    assert printed[0] == pytest.approx(float(theory.f_t(3.0, rho, r, "capsule")), rel=1e-12)


def test_V_is_the_ball_minus_the_capsule():
    for R in (0.05, 0.7, 2.0, 4.5):
        u = np.linspace(0, R + 1.0, 200001)
        area = mixed.outside_area(u, R, 1.0)
        integral = float(np.sum((area[1:] + area[:-1]) / 2 * np.diff(u)))
        assert integral == pytest.approx(float(theory.V(R, 1.0)), rel=1e-4)  # trapezoid at a sqrt edge
        assert float(mixed.outside_volume(R + 1.0, R, 1.0)) == pytest.approx(float(theory.V(R)), rel=1e-12)
        cum = np.concatenate([[0.0], np.cumsum((area[1:] + area[:-1]) / 2 * np.diff(u))])
        assert np.max(np.abs(mixed.outside_volume(u, R, 1.0) - cum)) < 1e-4 * float(theory.V(R))


# -- Monte Carlo of the model and of the core's provocative algorithm -----------------------------
def test_monte_carlo_agrees_with_exact_value():
    rho = rho_from_c(50.0)
    n, t = theory.simulate_provocative(rho, 1.0, m=60000, seed=11)
    mean, ci = mean_ci(n)
    exact = theory.provocative_expected_tests(rho)
    assert abs(mean - exact) <= ci, (mean, ci, exact)
    # the first hit is exponential with the mean free path, and eq. 9 holds given R
    tm, tci = mean_ci(t)
    assert abs(tm - 1 / (rho * math.pi)) <= tci
    sel = (t > 2.0) & (t < 2.5)
    cond, cci = mean_ci(n[sel])
    assert abs(cond - float(np.mean(tp.expected_tests_given_R(t[sel], rho)))) <= cci


def test_core_provocative_agrees_with_exact_value():
    """Independent Poisson scenes (side 24 mean free paths), eye conditioned free, c = 50 %."""
    c = 50.0
    rho = rho_from_c(c)
    side = 24.0 / (rho * math.pi)
    n = int(round(rho * side**3))
    means = []
    for seed in range(12):
        scene = poisson_scene(n=n, c=c, count="poisson", seed=300 + seed)
        scene = scene.without_spheres_containing(scene.centre)
        hits = build("provocative", scene).intersect(random_rays(scene, 1500, "eye", seed=seed))
        means.append(hits.tests.mean())
    mean, ci = mean_ci(np.array(means))
    assert abs(mean - theory.provocative_expected_tests(rho)) <= ci, (mean, ci)


# -- mixed radii -----------------------------------------------------------------------------------
@pytest.mark.parametrize("c", [1.0, 50.0])
def test_mixed_with_one_radius_is_the_closed_form(c):
    rho = rho_from_c(c)
    assert mixed.mixed_expected_tests(rho, [1.0]) == pytest.approx(theory.provocative_expected_tests(rho), rel=1e-9)
    assert mixed.mixed_expected_tests(rho, [1.0, 1.0], [0.3, 0.7]) == pytest.approx(theory.provocative_expected_tests(rho), rel=1e-9)


def test_mixed_radii_agree_with_monte_carlo():
    radii, p = [0.6, 1.2], [0.6, 0.4]
    rho = rho_from_c(40.0, radii, p)
    exact = mixed.mixed_expected_tests(rho, radii, p)
    assert mixed.mixed_expected_tests(rho, radii, p, n_R=96, n_w=24, n_s=1024) == pytest.approx(exact, rel=1e-4)
    n, _ = theory.simulate_provocative(rho, radii, p, m=30000, seed=4)
    mean, ci = mean_ci(n)
    assert abs(mean - exact) <= ci, (mean, ci, exact)
    # the mix counts more than equal spheres of the same mean free path would
    r_eq = math.sqrt(float(np.dot(p, np.square(radii))))
    assert exact > theory.provocative_expected_tests(rho, r_eq)


def test_mixed_radii_core_provocative_counts_what_the_theory_counts():
    """The core's suffix-minimum stop rule, on a mixed Poisson scene, against the exact integral."""
    radii, p = [0.6, 1.2], [0.6, 0.4]
    c = 40.0
    rho = rho_from_c(c, radii, p)
    side = 20.0 / (math.pi * rho * float(np.dot(p, np.square(radii))))
    n = int(round(rho * side**3))
    means = []
    for seed in range(10):
        scene = poisson_scene(n=n, c=c, radii=radii, proportions=p, count="poisson", seed=500 + seed)
        scene = scene.without_spheres_containing(scene.centre)
        means.append(build("provocative", scene).intersect(random_rays(scene, 1500, "eye", seed=seed)).tests.mean())
    mean, ci = mean_ci(np.array(means))
    assert abs(mean - mixed.mixed_expected_tests(rho, radii, p)) <= ci, (mean, ci)


# -- the grid --------------------------------------------------------------------------------------
def test_grid_weak_mailbox_closed_form_and_bounds():
    rho = rho_from_c(10.0)
    a, r = 5.0, 1.0
    et = tgrid.mean_first_hit(rho, r, "volume")
    got = tgrid.grid_expected_tests(rho, r, a, "weak", True)
    assert got["N_I"] == pytest.approx(rho * (a + 2 * r) ** 2 * ((a + 2 * r) + 1.5 * et), rel=1e-12)
    for ct in ("exact", "weak"):
        lo = tgrid.grid_expected_tests(rho, r, a, ct, True)["N_I"]
        nm = tgrid.grid_expected_tests(rho, r, a, ct, False)
        assert lo == pytest.approx(nm["lower"]) and lo < nm["N_I"] < nm["upper"]
    assert tgrid.grid_expected_tests(rho, r, a, "exact", True)["N_I"] < got["N_I"]
    assert tgrid.mean_first_hit(rho, r, "volume") == pytest.approx(
        quad(lambda t: float(tgrid.survival(t, rho, r)), 0, 2)[0] + quad(lambda t: float(tgrid.survival(t, rho, r)), 2, math.inf)[0], rel=1e-9)


def test_grid_rejects_bad_arguments():
    rho = rho_from_c(10.0)
    with pytest.raises(ValueError, match="a >= 2r"):
        tgrid.grid_expected_tests(rho, 1.0, 1.5)
    with pytest.raises(ValueError, match="cell_test"):
        tgrid.grid_expected_tests(rho, 1.0, 3.0, "loose")
    with pytest.raises(ValueError, match="rho"):
        tgrid.grid_expected_tests(-1.0, 1.0, 3.0)
    with pytest.raises(ValueError, match="origin"):
        theory.v(1.0, 1.0, "eye")


@pytest.mark.skipif("grid" not in ALGORITHMS, reason="core/algorithms/grid.py is not there: no grid to check against")
def test_grid_prediction_agrees_with_the_core_grid():
    """c = 50 %, a = 1.5 rho^(-1/3); origins uniform in the interior (8 mean free paths from the
    walls), Poisson scenes; means over scenes with a Student interval."""
    c, r = 50.0, 1.0
    rho = rho_from_c(c)
    mfp = 1 / (rho * math.pi)
    a = 1.5 * rho ** (-1 / 3)
    cells = int(math.ceil((16 * mfp + 20 + 2 * r) / a))
    S = cells * a - 2 * r
    n = int(round(rho * S**3))
    got = {}
    for seed in range(6):
        scene = poisson_scene(n=n, rho=rho, count="poisson", seed=700 + seed)
        rng = np.random.default_rng(seed)
        m = 6000
        rays = make_rays(8 * mfp + (S - 16 * mfp) * rng.random((m, 3)), unit_vectors(rng.random((m, 2))))
        for ct in ("exact", "weak"):
            for mb in (True, False):
                h = build("grid", scene, resolution="explicit", cells=cells, cell_test=ct, mailbox=mb).intersect(rays)
                got.setdefault((ct, mb), []).append(h.tests.mean())
                got.setdefault("cells", []).append(h.steps.mean())
    mean, ci = mean_ci(np.array(got["cells"]))
    assert abs(mean - tgrid.cells_visited(rho, r, a)) <= ci
    for (ct, mb), vals in ((k, v) for k, v in got.items() if k != "cells"):
        mean, ci = mean_ci(np.array(vals))
        pred = tgrid.grid_expected_tests(rho, r, a, ct, mb)
        if mb:  # exact prediction
            assert abs(mean - pred["N_I"]) <= ci, (ct, mb, mean, ci, pred["N_I"])
        else:   # approximate: within 2 %, and the exact bounds hold
            assert abs(mean - pred["N_I"]) <= 0.02 * mean + ci, (ct, mb, mean, ci, pred["N_I"])
            assert pred["lower"] - ci <= mean <= pred["upper"] + ci


# -- Voronoi ---------------------------------------------------------------------------------------
def test_voronoi_line_crossing_rate():
    """1.455 rho^(1/3) cell boundaries per unit length (S_V / 2), by nearest-site labels along lines."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(3)
    rho, side = 2.0, 16.0
    sites = rng.random((rng.poisson(rho * side**3), 3)) * side
    tree = cKDTree(sites)
    m, length, step = 150, 6.0, 0.002
    o = 5.0 + rng.random((m, 3)) * (side - 10.0 - length / 2)
    d = unit_vectors(rng.random((m, 2)))
    s = np.arange(0.0, length, step)
    pts = o[:, None, :] + s[None, :, None] * d[:, None, :]
    _, idx = tree.query(pts.reshape(-1, 3))
    idx = idx.reshape(m, -1)
    per_length = np.count_nonzero(np.diff(idx, axis=1), axis=1) / length
    mean, ci = mean_ci(per_length)
    assert abs(mean - voronoi.CROSSINGS * rho ** (1 / 3)) <= max(ci, 0.01 * mean)
    assert voronoi.SURFACE == pytest.approx(5.821, abs=1e-3)


def test_voronoi_estimate_is_inside_the_papers_intervals():
    table6 = {0.5: (7.5, 5571.7), 1.0: (4.7, 2218.4), 5.0: (1.6, 266.7), 10.0: (1.1, 110.1), 50.0: (0.4, 20.8)}
    for c, (lo, hi) in table6.items():
        est = voronoi.voronoi_expected_tests(rho_from_c(c))
        assert lo < est["N_I"] < hi and est["N_I"] > 1 and est["exact"] is False


# -- the CLI ---------------------------------------------------------------------------------------
def _cli(*args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "theory.py"), "--", *args], capture_output=True, text=True)


def test_cli_provocative_json():
    p = _cli("provocative", "--c", "50", "--format", "json")
    assert p.returncode == 0, p.stderr
    rec = json.loads(p.stdout)
    rho = rho_from_c(50.0)
    assert rec["exact"] == pytest.approx(theory.provocative_expected_tests(rho))
    assert (rec["eq18_lower"], rec["eq18_upper"]) == pytest.approx(theory.eq18_bounds(rho))


def test_cli_grid_and_voronoi():
    p = _cli("grid", "--c", "10", "--a", "4", "--cell-test", "weak", "--no-mailbox", "--format", "json")
    assert p.returncode == 0, p.stderr
    rec = json.loads(p.stdout)
    assert rec["N_I"] == pytest.approx(tgrid.grid_expected_tests(rho_from_c(10.0), 1.0, 4.0, "weak", False)["N_I"])
    p = _cli("voronoi", "--c", "5")
    assert p.returncode == 0 and "E[N_I]" in p.stdout


@pytest.mark.parametrize("args", [("grid", "--c", "10"), ("grid", "--c", "10", "--a", "1"), ("provocative", "--c", "0"),
                                  ("provocative", "--c", "x"), ("bogus",)])
def test_cli_bad_arguments(args):
    p = _cli(*args)
    assert p.returncode != 0 and p.stderr.strip().count("\n") == 0 and p.stderr.startswith("error:")
