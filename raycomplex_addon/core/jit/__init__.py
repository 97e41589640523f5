"""Compiled traversal kernels (numba): the ``numba`` backend of every algorithm that declares one.

One module per algorithm (``naive``, ``grid``, ...), each a set of ``@njit`` functions looping over
rays in parallel and over the structure per ray, as pbrt does; :mod:`.sphere` is the scalar
ray-sphere kernel they share, the same arithmetic as :func:`..geometry.kernel.pair_hits` (same bits);
:mod:`.runtime` imports numba lazily, places its cache and serialises launches.  Nothing here is
imported unless a ``numba`` backend is used.  Rationale and figures: docs/backends.md.
"""
