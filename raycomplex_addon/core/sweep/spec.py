"""Sweep specifications: a TOML file declaring the scenes, rays, algorithms and effects of a sweep.

A spec (``specs/default.toml`` is a commented example) has four parts: ``[sweep]`` (name, seed,
replicates, metrics: :data:`METRICS`), ``[scene]`` (the input model of section 5, or section 2's
worst cases), ``[rays]`` (origin model, ray count or ``target_ci`` stopping rule, wall-time cap) and
``[[algorithm]]`` (a registered algorithm with its options).  Any value given as an array is an axis:
the sweep runs the Cartesian product of all axes.

Invariants: unknown keys, values of the wrong type or out of range, unknown algorithms and options
are a :class:`SpecError` naming the key and the line of the file.  Every key: docs/sweep.md.
"""
from __future__ import annotations

import hashlib
import itertools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

try:
    import tomllib
except ImportError:  # pragma: no cover - Python 3.11+ ships tomllib
    tomllib = None

from ..accelerator import ALGORITHMS, OptionError
from ..measure.loop import CHECK
from ..model.rays import ORIGIN_MODELS
from ..model.spec import SceneSpec, SceneSpecError, canonical
from ..model.worst_case_scenes import WORST_CASES

METRICS = ("N_I", "steps", "hit_rate", "memory", "time", "t_error", "theory")
DEFAULT_METRICS = ("N_I", "steps", "hit_rate", "memory", "time")
EXECUTION_OPTIONS = ("workers", "block", "max_memory")  # options that change how, never what, an algorithm answers


class SpecError(ValueError):
    """A bad spec: the message names the file, the line and the key."""


@dataclass(frozen=True)
class Cell:
    """One measurement: a scene, a ray model, an algorithm with its options.

    ``scene``: the :class:`~..model.spec.SceneSpec`;
    ``rays``: origins, count, target_ci, max_count, batch; ``metrics``: what to compute;
    ``meta``: labels carried into the row (e.g. the paper's table and values), not part of the key."""

    scene: SceneSpec
    rays: dict
    algorithm: str
    options: dict
    metrics: tuple
    meta: dict = field(default_factory=dict)

    @property
    def key(self) -> str:
        """Stable id of the cell: a hash of everything that determines its numbers (the execution
        options ``workers`` and ``block`` and the wall-time cap ``max_seconds`` excluded)."""
        opts = {k: v for k, v in self.options.items() if k not in EXECUTION_OPTIONS}
        rays = {k: v for k, v in self.rays.items() if k != "max_seconds"}  # a cap limits, never changes, a row
        body = canonical({"scene": self.scene.to_dict(), "rays": rays, "algorithm": self.algorithm,
                          "options": opts, "metrics": list(self.metrics), "table": self.meta.get("table")})
        return hashlib.sha256(body.encode()).hexdigest()[:20]

    @property
    def structure_key(self) -> str:
        """What a built structure depends on: the scene and the algorithm's options."""
        opts = {k: v for k, v in self.options.items() if k != "workers"}
        return canonical({"scene": self.scene.key(), "algorithm": self.algorithm, "options": opts})

    def label(self) -> str:
        s = self.scene
        dens = f"c={s.c:g}" if s.c is not None else (f"rho={s.rho:g}" if s.rho is not None else (s.case or ""))
        opts = ",".join(f"{k}={v}" for k, v in self.options.items() if k not in EXECUTION_OPTIONS)
        size = "unbounded" if s.extent == "unbounded" else f"n={s.n}"
        return f"{self.algorithm}[{opts}] {dens} {size} {self.rays['origins']} seed={s.seed}"


@dataclass
class Spec:
    """A validated spec: its ``data`` (the parsed TOML), ``path``, ``text`` and the cells it asks for."""

    data: dict
    path: str
    text: str
    cells: list[Cell]
    skipped: list[str]  # one line per planned-but-unregistered algorithm

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    @property
    def name(self) -> str:
        return self.data.get("sweep", {}).get("name", Path(self.path).stem)


# --------------------------------------------------------------------------- line lookup
_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-\"'. ]+?)\s*=")


def key_lines(text: str) -> dict[str, int]:
    """Line (1-based) of every table header and ``key =`` line of a TOML text, by dotted path;
    array-of-tables entries are numbered ``name[0]``, ``name[1]``... (a scan of the text, since
    tomllib keeps no positions)."""
    lines: dict[str, int] = {}
    counts: dict[str, int] = {}
    current = ""
    for no, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0] if '"' not in raw and "'" not in raw else raw
        m = _HEADER.match(line)
        if m:
            name = m.group(2).replace('"', "").replace("'", "").replace(" ", "")
            if m.group(1) == "[[":
                counts[name] = counts.get(name, -1) + 1
                current = _under_arrays(name, counts) + f"[{counts[name]}]"
            else:
                current = _under_arrays(name, counts)
            lines.setdefault(current, no)
            continue
        m = _KEY.match(line)
        if m and not line.lstrip().startswith(("[", "]")):
            key = m.group(1).replace('"', "").replace("'", "").replace(" ", "")
            lines.setdefault(f"{current}.{key}" if current else key, no)
    return lines


def _under_arrays(name: str, counts: dict[str, int]) -> str:
    """``algorithm.options`` -> ``algorithm[k].options`` for the last entry k of [[algorithm]]."""
    parts = name.split(".")
    out = []
    for i, part in enumerate(parts):
        prefix = ".".join(parts[: i + 1])
        out.append(part + (f"[{counts[prefix]}]" if prefix in counts and i < len(parts) - 1 else ""))
    return ".".join(out)


class _Where:
    def __init__(self, path: str, text: str):
        self.path, self.lines = path, key_lines(text)

    def line(self, key: str) -> int | None:
        k = key
        while k:
            if k in self.lines:
                return self.lines[k]
            k = re.sub(r"(\[\d+\]|\.[^.\[\]]+)$", "", k) if ("." in k or "[" in k) else ""
        return None

    def error(self, key: str, message: str) -> SpecError:
        line = self.line(key)
        return SpecError(f"{self.path}:{line if line else '?'}: {key}: {message}")


# --------------------------------------------------------------------------- schema
def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _axis(v) -> list:
    return list(v) if isinstance(v, list) else [v]


SCHEMA = {
    "sweep": {"name": "str", "description": "str", "seed": "int>=0", "replicates": "int>=1", "metrics": "metrics"},
    "scene": {"kind": "kind", "c": "c", "rho": "num>0", "n": "int>=1", "r": "num>0", "radii": "radii",
              "proportions": "proportions", "count": "count", "free_eye": "bool", "eye": "point",
              "extent": "extent", "horizon": "num>0", "width": "num>0", "case": "case"},
    "rays": {"origins": "origins", "count": "int>=1", "target_ci": "frac", "max_count": "int>=1", "batch": "int>=1",
             "max_seconds": "num>0"},
}
AXES = {("scene", "c"), ("scene", "rho"), ("scene", "n"), ("scene", "count"), ("scene", "free_eye"),
        ("scene", "case"), ("scene", "extent"), ("rays", "origins"), ("rays", "count"), ("rays", "target_ci")}
UNBOUNDED_ORIGINS = ("outside", "volume", "eye")  # model/unbounded.py's origin models
# [scene] keys of the finite cube only; under extent = "unbounded" they are an error, and the unbounded
# cells of an extent axis leave them out (so do they the finite-only algorithms, options and origins)
FINITE_ONLY = ("n", "count", "free_eye", "eye")


def _check_value(where: _Where, key: str, kind: str, v) -> None:
    """Check one spec value ``v`` of key ``key`` against its ``kind`` (``str``, ``bool``,
    ``int>=K``, ``num>0``, ``c`` (occupancy in (0, 100) per cent), ``frac`` (in (0, 1)), ``count``, ...).

    Returns None; raises the :class:`SpecError` of ``where.error`` naming the key, its line in the
    file, what the value must be and the value given ("..., got 5.0").  Invariant: a value that passes is
    of the kind's type and in its range, so nothing downstream re-checks it."""
    bad = lambda msg: where.error(key, f"{msg}, got {v!r}")  # noqa: E731
    if kind == "str":
        if not isinstance(v, str):
            raise bad("must be a string")
    elif kind == "bool":
        if not isinstance(v, bool):
            raise bad("must be true or false")
    elif kind.startswith("int>="):
        if not _is_int(v):
            raise bad("must be an integer")
        if v < int(kind[5:]):
            raise bad(f"must be >= {kind[5:]} (out of range)")
    elif kind == "num>0":
        if not _is_num(v):
            raise bad("must be a finite number")
        if v <= 0:
            raise bad("must be > 0 (out of range)")
    elif kind == "c":
        if not _is_num(v):
            raise bad("must be a finite number (occupancy in per cent)")
        if not 0 < v < 100:
            raise bad("must be in (0, 100) per cent (out of range)")
    elif kind == "frac":
        if not _is_num(v):
            raise bad("must be a finite number")
        if not 0 < v < 1:
            raise bad("must be in (0, 1): a relative half-width (out of range)")
    elif kind == "count":
        if v not in ("fixed", "poisson"):
            raise bad("must be 'fixed' or 'poisson'")
    elif kind == "kind":
        if v not in ("poisson", "worst"):
            raise bad("must be 'poisson' or 'worst'")
    elif kind == "extent":
        if v not in ("finite", "unbounded"):
            raise bad("must be 'finite' or 'unbounded'")
    elif kind == "case":
        if v not in WORST_CASES:
            raise bad(f"must be one of {', '.join(WORST_CASES)}")
    elif kind == "origins":
        if v not in ORIGIN_MODELS:
            raise bad(f"must be one of {', '.join(ORIGIN_MODELS)}")
    elif kind == "point":
        if not (isinstance(v, list) and len(v) == 3 and all(_is_num(x) for x in v)):
            raise bad("must be an array of three finite numbers")
    elif kind == "metrics":
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise bad("must be an array of strings")
        for x in v:
            if x not in METRICS:
                raise where.error(key, f"unknown metric {x!r}; known: {', '.join(METRICS)}")
    elif kind in ("radii", "proportions"):
        mixes = v if isinstance(v, list) and v and all(isinstance(x, list) for x in v) else [v]
        for mix in mixes:
            if not isinstance(mix, list) or not mix or not all(_is_num(x) for x in mix):
                raise bad("must be a non-empty array of finite numbers (or an array of such arrays)")
            if kind == "radii" and min(mix) <= 0:
                raise bad("radii must be > 0 (out of range)")
            if kind == "proportions" and (min(mix) < 0 or sum(mix) <= 0):
                raise bad("proportions must be >= 0 with a positive sum (out of range)")
    else:  # pragma: no cover - schema typo
        raise AssertionError(kind)


def _check_table(where: _Where, data: dict, section: str) -> dict:
    table = data.get(section, {})
    if not isinstance(table, dict):
        raise where.error(section, "must be a table")
    for key, v in table.items():
        full = f"{section}.{key}"
        if key not in SCHEMA[section]:
            raise where.error(full, f"unknown key; known in [{section}]: {', '.join(SCHEMA[section])}")
        kind = SCHEMA[section][key]
        if (section, key) in AXES and isinstance(v, list):
            if not v:
                raise where.error(full, "an axis must not be empty")
            for x in v:
                _check_value(where, full, kind, x)
        else:
            _check_value(where, full, kind, v)
    return table


def _coerce_option(where: _Where, key: str, name: str, opt, v):
    """A TOML value for algorithm option ``opt``, parsed and range-checked by its declaration
    (:meth:`accelerator.Option.parse`): a bad value is a SpecError naming the key and the line."""
    try:
        parsed = opt.parse(name, key.rsplit(".", 1)[-1], v)
    except OptionError as exc:
        raise where.error(key, f"{exc.detail}, got {v!r}") from None
    return list(parsed) if isinstance(parsed, tuple) else parsed


# --------------------------------------------------------------------------- parse
def parse_text(text: str, path: str = "<spec>") -> Spec:
    """Parse and validate a spec's TOML text (``path`` only names it in messages).

    Checks the four parts (``[sweep]``, ``[scene]``, ``[rays]``, ``[[algorithm]]``), the scene kind's
    keys (exactly one of c [%] and rho [1/unit^3] for Poisson scenes; a ``case`` for worst ones), r or
    radii (with proportions, one mix per radius mix), count or target_ci, every algorithm name and
    option; then expands every array-valued key as an axis into the Cartesian product of cells.
    Returns the :class:`Spec` (cells in spec order, ``skipped`` lines for planned algorithms).  Raises
    :class:`SpecError` naming the key and its line at the first bad value; nothing is run before."""
    if tomllib is None:  # pragma: no cover
        raise SpecError("reading a spec needs Python 3.11+ (tomllib)")
    where = _Where(path, text)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: not valid TOML: {exc}") from None
    known = ("sweep", "scene", "rays", "algorithm")
    for key in data:
        if key not in known:
            raise where.error(key, f"unknown key; known top-level keys: {', '.join(known)}")
    sweep = _check_table(where, data, "sweep")
    scene = _check_table(where, data, "scene")
    rays = _check_table(where, data, "rays")
    algs = data.get("algorithm")
    if not isinstance(algs, list) or not algs:
        raise where.error("algorithm", "the spec needs at least one [[algorithm]] table")

    kind = scene.get("kind", "poisson")
    if kind == "poisson":
        if ("c" in scene) == ("rho" in scene):
            raise where.error("scene", "give exactly one of c and rho")
    else:
        if "case" not in scene:
            raise where.error("scene.case", f"kind = 'worst' needs a case (one of {', '.join(WORST_CASES)})")
        for key in ("c", "rho", "radii", "proportions", "count", "r"):
            if key in scene and key != "c":
                raise where.error(f"scene.{key}", "not used by kind = 'worst' (the worst-case scenes fix their radii)")
    extents = _axis(scene.get("extent", "finite"))
    finite, unbounded = "finite" in extents, "unbounded" in extents
    if "n" not in scene and finite:
        raise where.error("scene.n", "required: the number of spheres (or an array of them)")
    for key in ("horizon", "width"):
        if key in scene and not unbounded:
            raise where.error(f"scene.{key}", f"belongs to extent = 'unbounded' (the field's horizon, the unbounded "
                                              f"grid's cell width), got {key} = {scene[key]!r} with extent = 'finite'")
    if "width" in scene and not any(isinstance(a, dict) and a.get("name") == "grid" for a in algs):
        raise where.error("scene.width", "is the unbounded grid's cell width [rho^(-1/3)]; the spec has no grid")
    if "r" in scene and "radii" in scene:
        raise where.error("scene.radii", "give r or radii, not both")
    if "proportions" in scene and "radii" not in scene:
        raise where.error("scene.proportions", "proportions need radii")
    radii_axis = _mix_axis(scene.get("radii"))
    props_axis = _mix_axis(scene.get("proportions"))
    if props_axis != [None]:
        if len(props_axis) != len(radii_axis):
            raise where.error("scene.proportions", f"needs one mix per radius mix ({len(radii_axis)}), got {len(props_axis)}")
        for rr, pp in zip(radii_axis, props_axis):
            if len(rr) != len(pp):
                raise where.error("scene.proportions", f"needs one entry per radius, got radii={rr!r}, proportions={pp!r}")
    if "target_ci" not in rays and "count" not in rays:
        raise where.error("rays", "give count (rays per cell) or target_ci (a relative half-width)")
    if "target_ci" in rays and "count" in rays:
        raise where.error("rays.count", "give count or target_ci, not both (max_count caps target_ci)")
    if "max_count" in rays and "target_ci" not in rays:
        raise where.error("rays.max_count", "max_count only applies with target_ci")

    metrics = tuple(sweep.get("metrics", DEFAULT_METRICS))
    seed, reps = sweep.get("seed", 0), sweep.get("replicates", 1)
    alg_axes, skipped = [], []
    for i, entry in enumerate(algs):
        base = f"algorithm[{i}]"
        if not isinstance(entry, dict):
            raise where.error(base, "must be a table")
        for key in entry:
            if key not in ("name", "options", "origins"):
                raise where.error(f"{base}.{key}", "unknown key; known in [[algorithm]]: name, options, origins")
        if "origins" in entry:
            for x in _axis(entry["origins"]):
                _check_value(where, f"{base}.origins", "origins", x)
        name = entry.get("name")
        if not isinstance(name, str):
            raise where.error(f"{base}.name", f"required: a string naming the algorithm, got {name!r}")
        options = entry.get("options", {})
        if not isinstance(options, dict):
            raise where.error(f"{base}.options", "must be a table")
        if name not in ALGORITHMS:
            raise where.error(f"{base}.name", f"unknown algorithm {name!r}; known: {', '.join(sorted(ALGORITHMS))}")
        spec_opts = ALGORITHMS[name].all_options()
        axes = {}
        for key, v in options.items():
            full = f"{base}.options.{key}"
            if key not in spec_opts:
                raise where.error(full, f"unknown option for {name}; known: {', '.join(spec_opts)}")
            values = v if isinstance(v, list) and key not in ("eye",) else [v]
            if isinstance(v, list) and not v:
                raise where.error(full, "an axis must not be empty")
            axes[key] = [_coerce_option(where, full, name, spec_opts[key], x) for x in values]
        origins = _axis(entry["origins"]) if "origins" in entry else None
        cls = ALGORITHMS[name]
        for o in (origins or _axis(rays.get("origins", "volume"))) if finite else ():
            if o not in cls.ORIGINS:
                key = f"{base}.origins" if origins else "rays.origins"
                raise where.error(key, f"{name} answers rays of origin model(s) {', '.join(cls.ORIGINS)} only, "
                                       f"got {o!r} (set origins in its [[algorithm]] table)")
        for combo in itertools.product(*axes.values()):
            opts = dict(zip(axes, combo))
            try:  # checks across options (no scene, nothing built: the memory check is the cell's)
                cls.resolve_options({k: tuple(v) if isinstance(v, list) else v for k, v in opts.items()})
            except OptionError as exc:
                bad = next((k for k in opts if k in str(exc)), None)
                raise where.error(f"{base}.options.{bad}" if bad else f"{base}.options", str(exc)) from None
            unb = _unbounded_entry(where, base, name, opts, origins or _axis(rays.get("origins", "volume")),
                                   f"{base}.origins" if origins else "rays.origins", finite, skipped) if unbounded else None
            alg_axes.append((name, opts, origins, unb))

    cells = []
    scene_axes = dict(
        extent=extents,
        density=[("c", x) for x in _axis(scene["c"])] if "c" in scene else ([("rho", x) for x in _axis(scene["rho"])] if "rho" in scene else [("c", None)]),
        n=_axis(scene.get("n", 0)), count=_axis(scene.get("count", "fixed")), free_eye=_axis(scene.get("free_eye", False)),
        case=_axis(scene.get("case")), mix=list(zip(radii_axis, props_axis)), seed=list(range(seed, seed + reps)),
    )
    ray_axes = dict(origins=_axis(rays.get("origins", "volume")), count=_axis(rays.get("count")),
                    target=_axis(rays.get("target_ci")))
    for ext, d, n, count, free_eye, case, (rr, pp), s in itertools.product(*scene_axes.values()):
        extra = {"eye": scene.get("eye")}
        if ext == "unbounded":
            extra = {"horizon": scene.get("horizon")}
            if finite:  # an extent axis: the unbounded cells leave the cube's keys out (duplicates dropped below)
                n, count, free_eye = 0, "fixed", False
            else:
                extra["eye"] = scene.get("eye")  # refused by the scene spec, naming scene.eye
        sc = _scene_spec(where, "r" in scene, kind=kind, **{d[0]: d[1]}, n=n, count=count, free_eye=free_eye,
                         radii=rr if rr is not None else [float(scene.get("r", 1.0))], proportions=pp,
                         case=case, seed=s, extent=ext, **extra)
        for name, opts, own_origins, unb in alg_axes:
            if ext == "unbounded":
                if unb is None:
                    continue
                opts, own_origins = unb
                if name == "grid" and "width" in scene:
                    opts = dict(opts, width=scene["width"])
            for origins, m, target in itertools.product(own_origins or ray_axes["origins"], ray_axes["count"],
                                                        ray_axes["target"]):
                ry = {"origins": origins, "count": m, "target_ci": target,
                      "max_count": rays.get("max_count", 1_000_000 if "target_ci" in rays else None),
                      "batch": rays.get("batch", 65536)}
                if target is not None:  # the stop is checked every CHECK rays (part of the key: it moves the stop)
                    ry["check"] = CHECK
                if "max_seconds" in rays:
                    ry["max_seconds"] = float(rays["max_seconds"])
                cells.append(Cell(sc, ry, name, opts, metrics))
    unique = {}
    for c in cells:
        unique.setdefault(c.key, c)
    return Spec(data, path, text, list(unique.values()), skipped)


def _unbounded_entry(where: _Where, base: str, name: str, opts: dict, origins: list, origins_key: str,
                     finite: bool, skipped: list) -> tuple[dict, list] | None:
    """The options and origins of an [[algorithm]] entry's unbounded cells (:mod:`..measure.unbounded`),
    or None when it does not run there.  What the field cannot take is an error naming the key under
    ``extent = "unbounded"`` alone; with an extent axis (``finite`` too) it is left out of the unbounded
    cells, a line in ``skipped`` saying so."""
    from ..measure.unbounded import IGNORED, OPTIONS, UnboundedError, check_algorithm, resolve_options

    def refuse(key: str, message: str):
        if not finite:
            raise where.error(key, message)
        line = f"{name}: left out of the unbounded cells: {message}"
        if line not in skipped:
            skipped.append(line)

    try:
        check_algorithm(name)
    except UnboundedError as exc:
        refuse(f"{base}.name", str(exc))
        return None
    allowed = ("eye",) if name == "octree" else UNBOUNDED_ORIGINS  # the octree: over one eye's horizon ball
    keep = [o for o in origins if o in allowed]
    for o in origins:
        if name == "octree" and o != "eye":
            refuse(origins_key, f"octree on an unbounded scene answers origins 'eye' only (one octree over the eye's "
                                f"horizon ball), got {o!r}")
        elif o not in UNBOUNDED_ORIGINS:
            refuse(origins_key,
                   f"origins {o!r} do not exist on an unbounded scene (no cube, no surfaces): use "
                   f"{', '.join(UNBOUNDED_ORIGINS)}")
    if not keep:
        return None
    own = {}
    for k, v in opts.items():
        if k in OPTIONS[name] or k in IGNORED:
            own[k] = v
        else:
            refuse(f"{base}.options.{k}", f"option {k} is not used by {name} on an unbounded scene (it takes "
                                          f"{', '.join(OPTIONS[name])}; no n, no resolution rule)")
    try:
        resolve_options(name, own)
    except UnboundedError as exc:
        raise where.error(f"{base}.options", str(exc)) from None
    return own, keep


def _scene_spec(where: _Where, spelled_r: bool, **fields) -> SceneSpec:
    """The cell's :class:`SceneSpec`; what it refuses is a SpecError naming ``scene.<field>`` (``scene.r``
    where the file spells the radius so) and its line."""
    try:
        return SceneSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})
    except SceneSpecError as exc:
        key = "r" if exc.field == "radii" and spelled_r else exc.field
        raise where.error(f"scene.{key}", str(exc)) from None


def _mix_axis(v) -> list:
    if v is None:
        return [None]
    if v and all(isinstance(x, list) for x in v):
        return [[float(y) for y in x] for x in v]
    return [[float(y) for y in v]]


def parse_file(path) -> Spec:
    """Read, parse and validate the spec file ``path``."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise SpecError(f"cannot read spec {str(p)!r}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise SpecError(f"{p}: not UTF-8 text (byte {exc.start}: {exc.object[exc.start:exc.start + 1]!r}); "
                        f"a spec is a UTF-8 TOML file") from None
    return parse_text(text, str(p))


def builtin_spec(name: str = "default") -> Path:
    """Path of a spec shipped in ``specs/``."""
    p = Path(__file__).with_name("specs") / f"{name}.toml"
    if not p.is_file():
        raise SpecError(f"no built-in spec {name!r}; built-in: {', '.join(q.stem for q in p.parent.glob('*.toml'))}")
    return p
