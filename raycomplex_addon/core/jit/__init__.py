"""Compiled traversal kernels (numba): the ``numba`` backend of every algorithm that declares one.

One module per algorithm (``naive``, ``grid``, ...), each a set of ``@njit`` functions looping over
a chunk of rays and over the structure per ray, as pbrt does, the chunks run in parallel by
:func:`.runtime.parallel_for`; :mod:`.sphere` is the scalar
ray-sphere kernel they share, the same arithmetic as :func:`..geometry.kernel.pair_hits` (same bits);
:mod:`.runtime` imports numba lazily, places its cache and runs the chunks on its thread pool.  Nothing here is
imported unless a ``numba`` backend is used.  Rationale and figures: docs/backends.md.
"""
