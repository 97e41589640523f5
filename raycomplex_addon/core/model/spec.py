"""The scene spec: what determines a scene, and the one function from it to a :class:`~.scene.Scene`.

A :class:`SceneSpec` is the paper's input model of section 5 (``kind = "poisson"``: occupancy ``c``
[%] or intensity ``rho`` [1/unit^3], radii and proportions, n, fixed or Poisson count), one of
section 2's worst cases (``kind = "worst"``), or a user's spheres (``kind = "user"``: a digest; the
arrays travel with the spec but stay out of its key).  ``free_eye`` conditions the scene on the eye
(``eye``, default the cube's centre) lying in free space, as the provocative analysis assumes.

Invariants: a spec that constructs is valid (every field checked once, here; a bad one is a
:class:`SceneSpecError` naming the field and its value); ``key()`` is canonical JSON of
``to_dict()``, the cache key of scenes and the scene part of a sweep cell's key, so a field added
later appears in it only when set away from its default; ``make_scene`` depends on the spec only.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field, fields

import numpy as np

from .._validate import as_finite_array, check_positive
from .scene import Scene, check_finite_scalar, check_radii, check_seed, poisson_scene, user_scene
from .worst_case_scenes import WORST_CASES, worst_case_scene

KINDS = ("poisson", "worst", "user")
COUNTS = ("fixed", "poisson")
EXTENTS = ("finite", "unbounded")  # unbounded: the lazily generated Poisson field of model/unbounded.py
EMBEDDED_CLUSTER_C = 5.0  # [%] occupancy of the embedded cluster's Poisson scene when none is given
ORIGIN = (0.0, 0.0, 0.0)
# fields always in the dict and key (today's sweep cells); the others only when not at their default
CORE_FIELDS = ("kind", "c", "rho", "n", "count", "free_eye", "radii", "proportions", "eye", "case", "seed")


class SceneSpecError(ValueError):
    """A bad scene spec; ``field`` names the field (the message names it and the value too)."""

    def __init__(self, field_name: str, message: str):
        super().__init__(message)
        self.field = field_name


def canonical(obj) -> str:
    """Canonical JSON (sorted keys, no spaces; tuples and NumPy arrays as arrays, NumPy scalars as
    numbers): the one key function of scenes, structures (:mod:`..measure.cache`) and sweep cells."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_jsonable)


def _jsonable(x):
    if isinstance(x, tuple):
        return list(x)
    if hasattr(x, "tolist"):  # a NumPy scalar gives its number, an array its nested lists
        return x.tolist()
    raise TypeError(f"not JSON-serialisable: {x!r}")


def sphere_digest(centres: np.ndarray, radii: np.ndarray) -> str:
    """16 hex digits of SHA-256 over the float64 bytes of a user's centres and radii."""
    c = np.ascontiguousarray(centres, dtype=np.float64)
    r = np.ascontiguousarray(radii, dtype=np.float64)
    return hashlib.sha256(c.tobytes() + r.tobytes()).hexdigest()[:16]


@dataclass(frozen=True)
class SceneSpec:
    """What determines a scene (see the module docstring).  Numbers are kept as given (an integer
    ``c = 10`` of a TOML file stays 10), so the key of a spec is the key it always had."""

    kind: str = "poisson"
    n: int = 0
    c: float | None = None
    rho: float | None = None
    radii: tuple[float, ...] = (1.0,)
    proportions: tuple[float, ...] | None = None
    count: str = "fixed"
    extent: str = "finite"
    horizon: float | None = None  # unbounded: how far a ray looks [unit] (default: HORIZON_PATHS mean free paths)
    seed: int = 0
    free_eye: bool = False
    eye: tuple[float, float, float] | None = None
    case: str | None = None
    origin: tuple[float, float, float] = ORIGIN
    collection: str | None = None  # user: the name of what the spheres came from
    digest: str | None = None  # user: sphere_digest of the spheres
    spheres: tuple | None = field(default=None, compare=False, repr=False)  # user: (centres, radii), not in the key

    def __post_init__(self):
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
        if self.kind not in KINDS:
            raise SceneSpecError("kind", f"kind must be one of {', '.join(KINDS)}, got kind={self.kind!r}")
        put("n", _check(self._n, "n"))
        for name in ("c", "rho"):
            value = getattr(self, name)
            put(name, value.item() if isinstance(value, np.generic) else value)
        if self.kind == "poisson" and (self.c is None) == (self.rho is None):
            raise SceneSpecError("c", f"give exactly one of c and rho, got c={self.c!r}, rho={self.rho!r}")
        if self.c is not None:
            _check(lambda: _check_c(self.c), "c")
        if self.rho is not None:
            _check(lambda: check_positive(self.rho, "rho"), "rho")
        put("radii", _check(lambda: _radii(self.radii), "radii"))
        if self.proportions is not None:
            put("proportions", _check(lambda: _proportions(self.proportions, len(self.radii)), "proportions"))
        if self.count not in COUNTS:
            raise SceneSpecError("count", f"count must be 'fixed' or 'poisson', got count={self.count!r}")
        if self.extent not in EXTENTS:
            raise SceneSpecError("extent", f"extent must be one of {', '.join(EXTENTS)}, got extent={self.extent!r}")
        self._check_extent(put)
        put("seed", _check(lambda: (check_seed(self.seed), int(self.seed))[1], "seed"))
        if not isinstance(self.free_eye, (bool, np.bool_)):
            raise SceneSpecError("free_eye", f"free_eye must be true or false, got free_eye={self.free_eye!r}")
        put("free_eye", bool(self.free_eye))
        if self.eye is not None:
            _check(lambda: as_finite_array(self.eye, "eye", shape=(3,)), "eye")
            put("eye", tuple(x.item() if isinstance(x, np.generic) else x for x in self.eye))
        put("origin", tuple(float(x) for x in _check(lambda: as_finite_array(self.origin, "origin", shape=(3,)), "origin")))
        self._check_kind(put)

    def _check_extent(self, put) -> None:
        """An unbounded scene: the Poisson kind with one radius, no n, no count, no cube; a horizon > 0."""
        if self.extent == "finite":
            if self.horizon is not None:
                raise SceneSpecError("horizon", f"horizon belongs to extent 'unbounded', got horizon={self.horizon!r}")
            return
        if self.kind != "poisson":
            raise SceneSpecError("extent", f"extent 'unbounded' is a Poisson scene, got kind={self.kind!r}")
        for name, default in (("n", 0), ("count", "fixed"), ("proportions", None), ("free_eye", False), ("eye", None),
                              ("origin", ORIGIN)):
            if getattr(self, name) != default:
                raise SceneSpecError(name, f"{name} is not used by an unbounded scene (no cube, no count; rays choose "
                                           f"their eyes), got {name}={getattr(self, name)!r}")
        if len(self.radii) != 1:
            raise SceneSpecError("radii", f"an unbounded scene has one radius, got radii={list(self.radii)!r}")
        if self.horizon is not None:
            h = self.horizon
            if isinstance(h, bool) or not isinstance(h, (int, float, np.integer, np.floating)) or not math.isfinite(h) or h <= 0:
                raise SceneSpecError("horizon", f"horizon must be a finite number > 0 (a length), got horizon={h!r}")
            put("horizon", h.item() if isinstance(h, np.generic) else h)

    def _n(self) -> int:
        n, low = self.n, 1 if self.kind == "worst" else 0
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < low:
            what = "a positive integer" if low else "a non-negative integer"
            raise ValueError(f"n must be {what}, got n={n!r}")
        return int(n)

    def _check_kind(self, put) -> None:
        """What each kind needs and what it does not use."""
        if self.kind == "worst":
            if self.case not in WORST_CASES:
                raise SceneSpecError("case", f"case must be one of {', '.join(WORST_CASES)} for kind 'worst', "
                                             f"got case={self.case!r}")
            for name, default in (("rho", None), ("radii", (1.0,)), ("proportions", None), ("count", "fixed")):
                if getattr(self, name) != default:  # the worst-case scenes fix r = 1 (c: the cluster's only)
                    raise SceneSpecError(name, f"{name} is not used by kind 'worst' (its scenes fix their radii), "
                                               f"got {name}={getattr(self, name)!r}")
            if self.case == "embedded_cluster" and self.c is None:
                put("c", EMBEDDED_CLUSTER_C)
        elif self.case is not None:
            raise SceneSpecError("case", f"case is only used by kind 'worst', got case={self.case!r} for kind {self.kind!r}")
        if self.kind == "user":
            if self.spheres is not None:
                cen, rad = self.spheres
                cen = np.ascontiguousarray(cen, dtype=np.float64)
                rad = np.ascontiguousarray(rad, dtype=np.float64)
                if rad.size != self.n:
                    raise SceneSpecError("n", f"n must be the number of the user's spheres ({rad.size}), got n={self.n!r}")
                digest = sphere_digest(cen, rad)
                if self.digest is not None and self.digest != digest:
                    raise SceneSpecError("digest", f"digest does not match the spheres ({digest}), got digest={self.digest!r}")
                put("spheres", (cen, rad))
                put("digest", digest)
            elif self.digest is None:
                raise SceneSpecError("digest", "kind 'user' needs its spheres or their digest, got digest=None")
        elif self.spheres is not None or self.digest is not None or self.collection is not None:
            raise SceneSpecError("spheres", f"spheres, digest and collection belong to kind 'user', got kind={self.kind!r}")

    @classmethod
    def user(cls, centres, radii, collection: str | None = None) -> "SceneSpec":
        """The spec of a user's spheres (centres (n, 3), radii (n,)): digest in the key, arrays beside it."""
        rad = np.ascontiguousarray(radii, dtype=np.float64).ravel()
        return cls(kind="user", n=int(rad.size), collection=collection, spheres=(centres, rad))

    @property
    def r(self) -> float | None:
        """The radius of equal spheres (None for a mix)."""
        return self.radii[0] if len(self.radii) == 1 else None

    def to_dict(self) -> dict:
        """Plain JSON data (what specs and result rows store): :data:`CORE_FIELDS` always, any other
        field when set away from its default; the user's arrays never."""
        out = {}
        for f in fields(self):
            if f.name == "spheres":
                continue
            value = getattr(self, f.name)
            if f.name in CORE_FIELDS or value != f.default:
                out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, data: dict, spheres=None) -> "SceneSpec":
        """The spec of :meth:`to_dict`'s data (also ``r`` for a single radius, the TOML spelling)."""
        d = dict(data)
        known = {f.name for f in fields(cls)} - {"spheres"}
        for k in d:
            if k not in known and k != "r":
                raise SceneSpecError(k, f"unknown scene field {k!r} (value {d[k]!r}); known: {', '.join(sorted(known))}, r")
        if "r" in d:
            r = d.pop("r")
            if "radii" in d and d["radii"] is not None:
                raise SceneSpecError("radii", f"give r or radii, not both, got r={r!r}, radii={d['radii']!r}")
            d["radii"] = (r,)
        for k in ("radii", "proportions", "eye", "origin"):
            if isinstance(d.get(k), list):
                d[k] = tuple(d[k])
        return cls(**d, spheres=spheres)

    def key(self) -> str:
        """The canonical JSON of :meth:`to_dict`: equal keys, equal scenes."""
        return canonical(self.to_dict())


def make_field(spec: SceneSpec):
    """The :class:`~.unbounded.PoissonField` of an unbounded spec (the road make_scene is for finite ones)."""
    from .scene import rho_from_c
    from .unbounded import PoissonField

    if spec.extent != "unbounded":
        raise ValueError(f"make_field needs extent 'unbounded', got extent={spec.extent!r} (use make_scene)")
    rho = spec.rho if spec.rho is not None else rho_from_c(spec.c, spec.radii[0])
    return PoissonField(rho, spec.radii[0], spec.seed, spec.horizon)


def make_scene(spec: SceneSpec) -> Scene:
    """The scene of ``spec``: the only road from a spec to a :class:`Scene` (free-eye conditioning
    included).  A user spec needs its spheres (``spec.spheres``)."""
    if spec.extent == "unbounded":
        raise ValueError("an unbounded scene has no finite list of spheres: use make_field (model/unbounded.py), "
                         "or extent = 'finite'")
    if spec.kind == "poisson":
        scene = poisson_scene(n=spec.n, c=spec.c, rho=spec.rho, radii=spec.radii, proportions=spec.proportions,
                              count=spec.count, seed=spec.seed, origin=spec.origin)
    elif spec.kind == "worst":
        kwargs = {"c": spec.c} if spec.case == "embedded_cluster" else {}
        scene = worst_case_scene(spec.case, spec.n, seed=spec.seed, **kwargs)
    else:
        if spec.spheres is None:
            raise ValueError(f"the user scene {spec.collection or spec.digest!r} has no spheres in its spec "
                             f"(they are kept out of its key): pass them with SceneSpec.user(centres, radii)")
        scene = user_scene(*spec.spheres)
    if spec.free_eye:
        scene = scene.without_spheres_containing(scene.centre if spec.eye is None else spec.eye)
    return scene


# --------------------------------------------------------------------------- field checks
def _check(fn, name: str):
    """``fn()``, its ValueError made a :class:`SceneSpecError` of field ``name``."""
    try:
        return fn()
    except SceneSpecError:
        raise
    except (TypeError, ValueError) as exc:
        raise SceneSpecError(name, str(exc)) from None


def _check_c(c) -> None:
    check_finite_scalar(c, "c")
    if not 0.0 < c < 100.0:
        raise ValueError(f"c must be in (0, 100) per cent, got c={c!r}")


def _radii(radii) -> tuple[float, ...]:
    """The radius mix as floats; one radius is named ``r`` in messages (as the CLI, TOML and panel spell it)."""
    mix = as_finite_array(radii, "radii").ravel()
    if mix.size == 0:
        raise ValueError(f"radii must not be empty, got radii={radii!r}")
    if mix.size == 1:
        check_positive(float(mix[0]), "r")
        check_radii(mix, "r")
    if np.any(mix <= 0):
        raise ValueError(f"radii must be > 0, got radii={mix.tolist()!r}")
    check_radii(mix, "radii")
    return tuple(float(x) for x in mix)


def _proportions(proportions, k: int) -> tuple[float, ...]:
    p = as_finite_array(proportions, "proportions").ravel()
    if p.size != k:
        raise ValueError(f"proportions must have one entry per radius ({k}), got proportions={p.tolist()!r}")
    if np.any(p < 0) or p.sum() <= 0 or not math.isfinite(float(p.sum())):
        raise ValueError(f"proportions must be >= 0 with a positive sum, got proportions={p.tolist()!r}")
    return tuple(float(x) for x in p)


__all__ = ["SceneSpec", "SceneSpecError", "make_scene", "make_field", "canonical", "sphere_digest", "KINDS", "COUNTS", "EXTENTS"]
