"""RayComplex core: Poisson sphere scenes, rays, and the ray-shooting algorithms, in NumPy only.

Never imports Blender.  Layout: :mod:`.model` (scenes, rays, worst-case scenes), :mod:`.geometry`
(shared kernels), :mod:`.algorithms` (one module per algorithm, behind :mod:`.accelerator`),
:mod:`.measure`, :mod:`.sweep`, :mod:`.theory`, :mod:`.worstcase`.
"""
from .accelerator import ALGORITHMS, Accelerator, Hits, Option, Trace, build
from .model.rays import ORIGIN_MODELS, Rays, make_rays, random_rays
from .model.scene import Scene, c_from_rho, mean_free_path, poisson_scene, rho_from_c, side_length, user_scene
from . import algorithms  # noqa: F401  (imports, and so registers, every algorithm)

__all__ = ["ALGORITHMS", "Accelerator", "Hits", "Option", "Trace", "build", "ORIGIN_MODELS", "Rays", "make_rays",
           "random_rays", "Scene", "c_from_rho", "mean_free_path", "poisson_scene", "rho_from_c",
           "side_length", "user_scene"]
