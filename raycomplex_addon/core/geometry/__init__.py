"""Geometric kernels every algorithm shares: ray-sphere test, slab clip, direction cube, tessellation."""
