"""Per-ray traversal state and the working set shared by the grid, the octree and the Voronoi walk.

A traversal keeps its rays' state as a :class:`RayState`, a dataclass of arrays with one entry per
active ray (pbrt's ``KdToDo`` with named fields, vectorised): retiring rays is one :meth:`RayState.take`.
A :class:`WorkingSet` steps a bounded set of active rays together (every loop iteration works on
large arrays), retires them as they finish and refills it from the block's pending rays when it has
shrunk to half.  Pending ids ascend, so the active ids stay sorted (the mailboxes rely on it).
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Callable, ClassVar

import numpy as np


@dataclass(eq=False)
class RayState:
    """Base of a traversal's state: every field an array whose ray axis is the last one (or the
    axis named in ``RAY_AXIS``), or None for a quantity the traversal does not need."""

    RAY_AXIS: ClassVar[dict[str, int]] = {}

    def __len__(self) -> int:
        return int(self.ray.size)

    def take(self, keep: np.ndarray) -> "RayState":
        """The state of the rays ``keep`` (indices, or a bool mask over the active rays)."""
        idx = np.flatnonzero(keep) if keep.dtype == bool else keep
        return type(self)(**{f.name: None if (v := getattr(self, f.name)) is None
                             else v.take(idx, axis=self.RAY_AXIS.get(f.name, -1)) for f in fields(self)})

    def concat(self, other: "RayState") -> "RayState":
        """This state followed by ``other``'s rays (fields present in both, or absent in both)."""
        return type(self)(**{f.name: None if (v := getattr(self, f.name)) is None
                             else np.concatenate([v, getattr(other, f.name)], axis=self.RAY_AXIS.get(f.name, -1))
                             for f in fields(self)})


class WorkingSet:
    """At most ``width`` active rays of a block, from the ``pending`` ray ids (ascending).

    ``enter(ids, *args)`` returns the :class:`RayState` of fresh rays.  :meth:`refill` admits pending
    rays when the set holds at most width // 2 (and first when it is empty); :meth:`keep` retires
    the others.  The traversal reads and updates :attr:`state` between the two."""

    def __init__(self, pending: np.ndarray, width: int, enter: Callable[..., RayState]):
        self.pending, self.width, self.enter = pending, int(width), enter
        self.head = 0
        self.state: RayState | None = None

    def refill(self, *args) -> bool:
        """Admit pending rays if the set has shrunk to half; False when no ray is left to step."""
        k = 0 if self.state is None else len(self.state)
        if k <= self.width // 2 and self.head < self.pending.size:
            new = self.pending[self.head:self.head + self.width - k]
            self.head += new.size
            fresh = self.enter(new, *args)
            self.state = fresh if self.state is None or k == 0 else self.state.concat(fresh)
        return self.state is not None and len(self.state) > 0

    def keep(self, go: np.ndarray) -> RayState:
        """Retire the active rays where ``go`` is False; the remaining state."""
        if not go.all():
            self.state = self.state.take(np.flatnonzero(go))
        return self.state
