"""Panels of the RayComplex tab; ``classes`` in registration order (parents before children)."""

from .panels import classes  # noqa: F401
