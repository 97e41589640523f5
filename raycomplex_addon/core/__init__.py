"""RayComplex core: Poisson sphere scenes, rays, and the ray-shooting algorithms, in NumPy only.

Never imports Blender.  Algorithms share one interface (:mod:`accelerator`); each lives in its own
module and registers itself in :data:`ALGORITHMS` when imported here.
"""
from .accelerator import ALGORITHMS, Accelerator, Hits, Option, build
from .rays import ORIGIN_MODELS, Rays, make_rays, random_rays
from .scene import Scene, c_from_rho, mean_free_path, poisson_scene, rho_from_c, side_length, user_scene
from . import grid, naive, octree, provocative, ray_classification, ray_coherence, voronoi  # noqa: F401  (register the algorithms)

__all__ = ["ALGORITHMS", "Accelerator", "Hits", "Option", "build", "ORIGIN_MODELS", "Rays", "make_rays",
           "random_rays", "Scene", "c_from_rho", "mean_free_path", "poisson_scene", "rho_from_c",
           "side_length", "user_scene"]
