"""Optional libraries: scipy is the field's standard for KD-trees and Qhull, but Blender ships numpy
only (the extension carries scipy as a wheel).  A missing scipy gives an error naming who needs it."""
from __future__ import annotations


def scipy_spatial(user: str):
    """``scipy.spatial``, or an ImportError saying that ``user`` needs it and what works without."""
    try:
        import scipy.spatial as spatial
    except ImportError as exc:
        raise ImportError(f"{user} needs scipy (scipy.spatial); install scipy, or use an algorithm that "
                          "needs numpy only (naive, provocative, grid, octree, ray_classification)") from exc
    return spatial
