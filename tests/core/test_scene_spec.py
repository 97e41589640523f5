"""The one scene spec: validation in one line, stable keys, dict round trips, and make_scene against
the constructions it replaced (runner.make_scene, the Blender engine's scene_from_spec, the CLI's)."""
import json
import textwrap

import numpy as np
import pytest

from raycomplex_addon.core import poisson_scene, user_scene
from raycomplex_addon.core.model.spec import SceneSpec, SceneSpecError, make_scene
from raycomplex_addon.core.model.worst_case_scenes import WORST_CASES, worst_case_scene
from raycomplex_addon.core.sweep import SpecError, builtin_spec, parse_file, parse_text


def same_scene(a, b):
    assert np.array_equal(a.centres, b.centres) and np.array_equal(a.radii, b.radii)
    assert np.array_equal(a.box_lo, b.box_lo) and np.array_equal(a.box_hi, b.box_hi)
    assert a.rho == b.rho and a.model == b.model


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize("kwargs, field, text", [
    (dict(kind="cube", n=10, c=5.0), "kind", "kind must be one of poisson, worst, user, got kind='cube'"),
    (dict(n=-1, c=5.0), "n", "n must be a non-negative integer, got n=-1"),
    (dict(n=2.5, c=5.0), "n", "n must be a non-negative integer, got n=2.5"),
    (dict(kind="worst", case="packed", n=0), "n", "n must be a positive integer, got n=0"),
    (dict(n=10), "c", "give exactly one of c and rho, got c=None, rho=None"),
    (dict(n=10, c=5.0, rho=0.1), "c", "give exactly one of c and rho, got c=5.0, rho=0.1"),
    (dict(n=10, c=150.0), "c", "c must be in (0, 100) per cent, got c=150.0"),
    (dict(n=10, c=float("nan")), "c", "c must be a finite number, got c=nan"),
    (dict(n=10, rho=-0.5), "rho", "rho must be a finite number > 0, got rho=-0.5"),
    (dict(n=10, c=5.0, radii=(1.0, -2.0)), "radii", "radii must be > 0, got radii=[1.0, -2.0]"),
    (dict(n=10, c=5.0, radii=()), "radii", "radii must not be empty"),
    (dict(n=10, c=5.0, radii=(1e-300,)), "radii", "r must be in [1e-100, 1e+100] (scene sizes beyond it leave "
                                                  "floating point), got r=1e-300"),  # one radius: r, as poisson_scene says
    (dict(n=10, c=5.0, radii=(0.0,)), "radii", "r must be a finite number > 0, got r=0.0"),
    (dict(n=10, c=5.0, radii=(1.0, 2.0), proportions=(1.0,)), "proportions",
     "proportions must have one entry per radius (2), got proportions=[1.0]"),
    (dict(n=10, c=5.0, radii=(1.0, 2.0), proportions=(-1.0, 2.0)), "proportions", "proportions must be >= 0"),
    (dict(n=10, c=5.0, count="some"), "count", "count must be 'fixed' or 'poisson', got count='some'"),
    (dict(n=10, c=5.0, extent="sideways"), "extent", "extent must be one of finite, unbounded, got extent='sideways'"),
    (dict(n=10, c=5.0, extent="unbounded"), "n", "n is not used by an unbounded scene"),
    (dict(n=10, c=5.0, seed=-3), "seed", "seed must be an integer >= 0, got seed=-3"),
    (dict(n=10, c=5.0, free_eye="yes"), "free_eye", "free_eye must be true or false, got free_eye='yes'"),
    (dict(n=10, c=5.0, eye=(1.0, 2.0)), "eye", "eye must have shape (3,)"),
    (dict(n=10, c=5.0, eye=(1.0, 2.0, float("inf"))), "eye", "eye must be finite, got inf at index 2"),
    (dict(n=10, c=5.0, origin=(0.0, float("nan"), 0.0)), "origin", "origin must be finite, got nan at index 1"),
    (dict(kind="worst", n=10, case="cube"), "case", "case must be one of common_point"),
    (dict(kind="worst", n=10, case="packed", radii=(2.0,)), "radii", "radii is not used by kind 'worst'"),
    (dict(kind="worst", n=10, case="packed", rho=0.1), "rho", "rho is not used by kind 'worst'"),
    (dict(n=10, c=5.0, case="packed"), "case", "case is only used by kind 'worst', got case='packed'"),
    (dict(kind="user", n=3), "digest", "kind 'user' needs its spheres or their digest"),
    (dict(n=10, c=5.0, digest="abc"), "spheres", "belong to kind 'user'"),
])
def test_a_bad_field_is_one_line_naming_the_field_and_the_value(kwargs, field, text):
    with pytest.raises(SceneSpecError) as err:
        SceneSpec(**kwargs)
    msg = str(err.value)
    assert err.value.field == field and text in msg and "\n" not in msg, msg
    assert isinstance(err.value, ValueError)  # callers catching ValueError (CLI, operators) keep working


def test_user_spec_checks_its_spheres_against_n_and_digest():
    cen, rad = np.arange(9.0).reshape(3, 3), np.ones(3)
    with pytest.raises(SceneSpecError, match="n must be the number of the user's spheres \\(3\\), got n=4"):
        SceneSpec(kind="user", n=4, spheres=(cen, rad))
    with pytest.raises(SceneSpecError, match="digest does not match the spheres"):
        SceneSpec(kind="user", n=3, digest="0" * 16, spheres=(cen, rad))


def test_a_sweep_spec_refuses_through_the_scene_spec_with_key_and_line():
    text = textwrap.dedent("""\
        [scene]
        c = 10.0
        n = 10
        radii = [1.0, 1e200]
        [rays]
        count = 10
        [[algorithm]]
        name = "naive"
        """)
    # the TOML schema passes it (finite, > 0); the scene spec refuses it at parse time, not mid-run
    with pytest.raises(SpecError, match=r"^s.toml:4: scene.radii: radii must be in \[1e-100, 1e\+100\] .*got radii=1e\+200$"):
        parse_text(text, "s.toml")
    with pytest.raises(SpecError, match=r"^s.toml:4: scene.r: r must be in \[1e-100, 1e\+100\] .*got r=1e-200$"):
        parse_text(text.replace("radii = [1.0, 1e200]", "r = 1e-200"), "s.toml")


# --------------------------------------------------------------------------- keys
# Keys of results directories written before the scene spec existed (commit 65005cb): a results
# directory resumes only if its cells keep these keys.  The built-in default spec's cells:
DEFAULT_KEYS = [
    "63eb8c88ca41711a28b6", "acebe1d43f6cb8e770fa", "746288adb4d631225803", "25a0d84caae986fc527a",
    "60a61fd3c6cfee58812b", "4a425d39f6db1b0be546", "a6b7f7c8a02d7f60a412", "d144a7bc7d684fa935bb",
    "380a6d90e0c1979001a2", "424fad912f7d2dcac5c2", "92ad001257d09f9cfe26", "7df54417f3a446225e92",
    "b334b21556c58a8f9a65", "3d6e835ee1c01f3e4d10", "3c75876c80b9166f2f15", "57c1b220f8ec1a4ffc56",
    "4010fd1d98ea25cc5850", "79699db2382ed5cbf4e6"]
# numbers as a TOML file gives them (an integer c, an integer eye), free eye, worst cases:
TYPED = textwrap.dedent("""\
    [sweep]
    seed = 2
    [scene]
    kind = "%s"
    %s
    n = [300, 400]
    [rays]
    count = 100
    origins = "eye"
    [[algorithm]]
    name = "naive"
    """)
TYPED_KEYS = {
    ("poisson", "c = [1, 10.5]\nfree_eye = [true, false]\neye = [1, 2, 3]"): [
        "080d48680bd9979e2ecb", "d5ef0bb9bc8d8e1b960f", "56cab7b46d143d3e36a1", "1b3d9d9c68bee8f061cf",
        "4e4f80345fb0bb12f0bd", "05f81d3e749a3169a012", "6b46e0909df6600827f5", "06c68903d32d9b68affd"],
    ("poisson", 'rho = 0.01\nradii = [[1.0, 2.0], [1.5, 3.0]]\nproportions = [[0.8, 0.2], [1, 1]]\ncount = "poisson"'): [
        "68b5161b6647d7ce8b90", "81bda27d33b596a4003f", "0e98e4eb5ab17cd32b5e", "5aee3dbc607434acd63e"],
    ("worst", 'case = ["packed", "embedded_cluster", "line"]'): [
        "a94975ea284d4f1db58b", "6ff3913f157c75e4697e", "a6ceef2f9327d04cde37", "2e7be0a88981b2b8f077",
        "f204502fa53b6af62a97", "39a6613b90748a2d06d6"],
}


def test_default_spec_cells_keep_their_keys():
    assert [c.key for c in parse_file(builtin_spec("default")).cells] == DEFAULT_KEYS


@pytest.mark.parametrize("kind, scene", list(TYPED_KEYS))
def test_cells_keep_their_keys_whatever_the_number_types(kind, scene):
    cells = parse_text(TYPED % (kind, scene), "t.toml").cells
    assert [c.key for c in cells] == TYPED_KEYS[(kind, scene)]


def test_the_key_is_the_old_scene_dict_and_new_fields_appear_only_when_set():
    spec = SceneSpec(kind="poisson", c=10, n=300, eye=(1, 2, 3), free_eye=True, seed=2)
    old = {"kind": "poisson", "c": 10, "rho": None, "n": 300, "count": "fixed", "free_eye": True, "radii": [1.0],
           "proportions": None, "eye": [1, 2, 3], "case": None, "seed": 2}  # what spec.py built per cell
    assert spec.key() == json.dumps(old, sort_keys=True, separators=(",", ":"))
    moved = SceneSpec(kind="poisson", c=10, n=300, origin=(1.0, 0.0, 0.0))
    assert moved.to_dict()["origin"] == [1.0, 0.0, 0.0] and moved.key() != SceneSpec(kind="poisson", c=10, n=300).key()
    assert "extent" not in spec.to_dict() and "origin" not in spec.to_dict()


def test_user_key_holds_the_digest_not_the_arrays():
    rng = np.random.default_rng(0)
    cen, rad = rng.random((5, 3)), rng.random(5) + 0.1
    spec = SceneSpec.user(cen, rad, collection="Props")
    d = spec.to_dict()
    assert d["kind"] == "user" and d["collection"] == "Props" and len(d["digest"]) == 16 and "spheres" not in d
    assert SceneSpec.user(cen + 1e-9, rad).digest != spec.digest
    assert SceneSpec.user(cen, rad, collection="Props").key() == spec.key()


# --------------------------------------------------------------------------- round trips
SPECS = [
    SceneSpec(kind="poisson", c=10.0, n=300, seed=4),
    SceneSpec(kind="poisson", rho=0.02, n=50, radii=(1.0, 2.5), proportions=(0.7, 0.3), count="poisson",
              origin=(1.0, 2.0, 3.0), seed=9),
    SceneSpec(kind="poisson", c=5, n=80, free_eye=True, eye=(1, 2, 3)),
    SceneSpec(kind="worst", case="embedded_cluster", n=40, seed=1),
    SceneSpec(kind="worst", case="line", n=7),
]


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.kind + ":" + (s.case or str(s.c or s.rho)))
def test_to_dict_from_dict_round_trip_through_json(spec):
    data = json.loads(json.dumps(spec.to_dict()))
    back = SceneSpec.from_dict(data)
    assert back == spec and back.key() == spec.key() and back.to_dict() == data


def test_user_round_trip_keeps_the_arrays_beside_the_dict():
    cen, rad = np.arange(12.0).reshape(4, 3), np.full(4, 0.5)
    spec = SceneSpec.user(cen, rad, collection="C")
    back = SceneSpec.from_dict(json.loads(json.dumps(spec.to_dict())), spheres=(cen, rad))
    assert back == spec and back.key() == spec.key()
    bare = SceneSpec.from_dict(spec.to_dict())  # the digest alone: a key, not a scene
    assert bare.key() == spec.key()
    with pytest.raises(ValueError, match="has no spheres in its spec"):
        make_scene(bare)


def test_from_dict_reads_r_and_refuses_unknown_fields():
    assert SceneSpec.from_dict({"kind": "poisson", "n": 5, "c": 1.0, "r": 2.0}).radii == (2.0,)
    with pytest.raises(SceneSpecError, match="unknown scene field 'width' \\(value 3\\)"):
        SceneSpec.from_dict({"kind": "poisson", "n": 5, "c": 1.0, "width": 3})
    with pytest.raises(SceneSpecError, match="give r or radii, not both"):
        SceneSpec.from_dict({"kind": "poisson", "n": 5, "c": 1.0, "r": 2.0, "radii": [1.0]})


# --------------------------------------------------------------------------- make_scene
def test_poisson_scenes_equal_the_old_constructions():
    # the sweep runner's and the CLI's call
    same_scene(make_scene(SceneSpec(kind="poisson", c=10.0, n=500, seed=3)), poisson_scene(n=500, c=10.0, seed=3))
    same_scene(make_scene(SceneSpec(kind="poisson", rho=0.01, n=400, radii=(1.0, 2.0), proportions=(0.8, 0.2),
                                    count="poisson", seed=5)),
               poisson_scene(n=400, rho=0.01, radii=[1.0, 2.0], proportions=[0.8, 0.2], count="poisson", seed=5))
    # the Blender engine's: r and origin as the panel gave them (an old spheres object's JSON)
    old = {"kind": "poisson", "n": 300, "count": "fixed", "seed": 2, "origin": [1.0, -2.0, 0.5], "c": 5.0, "r": 1.5}
    same_scene(make_scene(SceneSpec.from_dict(old)),
               poisson_scene(n=300, count="fixed", seed=2, origin=[1.0, -2.0, 0.5], c=5.0, r=1.5))


@pytest.mark.parametrize("case", WORST_CASES)
def test_worst_scenes_equal_the_old_constructions(case):
    same_scene(make_scene(SceneSpec(kind="worst", case=case, n=60, seed=7)), worst_case_scene(case, 60, seed=7))


def test_embedded_cluster_takes_its_occupancy():
    same_scene(make_scene(SceneSpec(kind="worst", case="embedded_cluster", n=60, c=20.0, seed=7)),
               worst_case_scene("embedded_cluster", 60, seed=7, c=20.0))
    assert SceneSpec(kind="worst", case="embedded_cluster", n=60).c == 5.0  # the generator's default, spelled out


def test_user_scene_equals_the_old_construction():
    rng = np.random.default_rng(1)
    cen, rad = rng.random((20, 3)) * 10, rng.random(20) + 0.2
    same_scene(make_scene(SceneSpec.user(cen, rad, "C")), user_scene(cen, rad))


def test_free_eye_removes_the_spheres_containing_the_eye():
    base = poisson_scene(n=2000, c=50.0, seed=1)
    centred = make_scene(SceneSpec(kind="poisson", c=50.0, n=2000, seed=1, free_eye=True))
    same_scene(centred, base.without_spheres_containing(base.centre))
    eye = tuple(base.centres[0] + 0.1)  # inside sphere 0
    given = make_scene(SceneSpec(kind="poisson", c=50.0, n=2000, seed=1, free_eye=True, eye=eye))
    same_scene(given, base.without_spheres_containing(eye))
    assert np.all(np.sum((given.centres - eye) ** 2, axis=1) > given.radii ** 2)
    assert given.n < base.n
    # the eye alone, without free_eye, leaves the scene as drawn
    same_scene(make_scene(SceneSpec(kind="poisson", c=50.0, n=2000, seed=1, eye=eye)), base)
