"""Cases of issue 4's direction methods: ray coherence (Ohta and Maekawa 1987) and ray
classification (Arvo and Kirk 1987), with the paper's Tables 4 and 5 for comparison (c = 5 %)."""
from __future__ import annotations

from raycomplex_addon.core import build, poisson_scene, random_rays

from benchcases.core import record, timed

TABLE4_C5 = {10000: (3.5, 2.7), 20000: (2.3, 5.3), 50000: (2.0, 14.7), 100000: (1.8, 31.9)}  # N_I, MB
TABLE5_C5 = {10000: (55.7, 24.4), 20000: (89.2, 46.8)}


def _paper(rec, table):
    ni, mb = table.get(rec["n"], (None, None))
    rec.update(paper_N_I=ni, paper_MB=mb, MB=rec["memory_bytes"] / 1e6)
    return rec


def ray_coherence(args):
    """Ray coherence, N = 100, c = 5 %, 'surface' origins at n = 10^5 (targets: <= 31.9 MB, build
    < 60 s, >= 1e6 rays/s) and 'eye' origins; N_I next to Table 4."""
    m = 100000 if args.quick else 1000000
    out = []
    for n in ((20000,) if args.quick else (10000, 100000)):
        scene = poisson_scene(n=n, c=5.0, seed=1)
        for model in ("surface", "eye"):
            rays = random_rays(scene, m, model, seed=1)
            acc = build("ray_coherence", scene, N=100, eye=tuple(scene.centre))
            hits, sec = timed(acc, rays)
            fb = float((hits.steps > 1).mean())
            out.append(_paper(record(acc, scene, rays, hits, sec, continued=fb,
                                     note=f"{model}; {100 * fb:.0f} % continued past the horizon"), TABLE4_C5))
    return out


def ray_classification(args):
    """Ray classification, c = 5 %, n = 20,000, 10^6 'volume' rays, lazy construction inside the
    timed query (targets: <= 46.8 MB after the rays, >= 2e5 rays/s); N_I next to Table 5."""
    m = 100000 if args.quick else 1000000
    out = []
    for n in ((10000,) if args.quick else (10000, 20000)):
        scene = poisson_scene(n=n, c=5.0, seed=1)
        for model in ("volume", "surface"):
            rays = random_rays(scene, m, model, seed=1)
            acc = build("ray_classification", scene)
            hits, sec = timed(acc, rays)
            out.append(_paper(record(acc, scene, rays, hits, sec, leaves=acc.leaf_count(), note=model), TABLE5_C5))
    return out


CASES = {"ray-coherence": ray_coherence, "ray-classification": ray_classification}
