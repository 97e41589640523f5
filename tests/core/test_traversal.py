"""The shared traversal pieces (core/traversal.py): named per-ray state retired by one take, and the
working set refilled at half, used by the grid, the octree and the Voronoi walk."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from raycomplex_addon.core import build, poisson_scene, random_rays
from raycomplex_addon.core.algorithms import grid as grid_module
from raycomplex_addon.core.algorithms import voronoi as voronoi_module
from raycomplex_addon.core.traversal import RayState, WorkingSet


@dataclass(eq=False)
class Toy(RayState):
    RAY_AXIS: ClassVar[dict] = {"rows": 0}
    ray: np.ndarray
    xyz: np.ndarray
    rows: np.ndarray
    extra: np.ndarray | None = None


def toy(ids):
    return Toy(ray=ids, xyz=np.stack([ids, 10 * ids, 100 * ids]), rows=np.stack([ids, -ids], axis=1))


def test_take_and_concat_keep_every_field_in_step():
    s = toy(np.arange(5)).concat(toy(np.arange(5, 8)))
    assert len(s) == 8 and s.extra is None
    t = s.take(s.ray % 3 == 0)  # a mask
    assert t.ray.tolist() == [0, 3, 6]
    assert t.xyz[2].tolist() == [0, 300, 600] and t.rows[:, 1].tolist() == [0, -3, -6]
    assert s.take(np.array([7, 1])).xyz[1].tolist() == [70, 10]  # indices


def test_working_set_refills_at_half_and_steps_every_ray_until_it_retires():
    admitted, sizes_at_admission = [], []
    work = WorkingSet(np.arange(10), 4, None)

    def enter(ids):
        sizes_at_admission.append(0 if work.state is None else len(work.state))
        admitted.append(ids.tolist())
        return Toy(ray=ids, xyz=np.stack([ids % 3 + 1] * 3), rows=np.zeros((ids.size, 2)))  # xyz[0]: steps to live

    work.enter = enter
    steps = np.zeros(10, int)
    while work.refill():
        s = work.state
        assert np.all(np.diff(s.ray) > 0) and len(s) <= 4  # ids stay sorted, at most width rays
        steps[s.ray] += 1
        s.xyz[0] -= 1
        work.keep(s.xyz[0] > 0)
    assert admitted[0] == [0, 1, 2, 3] and all(k <= 2 for k in sizes_at_admission)
    assert sorted(sum(admitted, [])) == list(range(10))  # every pending ray admitted once
    assert steps.tolist() == (np.arange(10) % 3 + 1).tolist()  # stepped until it retired


@pytest.mark.parametrize("name", ["grid", "octree", "voronoi"])
def test_tiny_working_sets_give_the_same_answers_and_counters(name, monkeypatch):
    """Refilling after nearly every step (working sets of 2 or 3 rays) changes nothing: the answers
    and counters are per ray, whatever rays share the set."""
    if name == "voronoi":
        pytest.importorskip("scipy")
    scene = poisson_scene(n=300, c=10.0, seed=21)
    rays = random_rays(scene, 300, "surface", seed=22)
    for mailbox in (False, True):
        ref = build(name, scene, mailbox=mailbox).intersect(rays)
        if name == "octree":
            acc = build(name, scene, mailbox=mailbox, in_flight=2)
        else:
            monkeypatch.setattr(grid_module if name == "grid" else voronoi_module.Voronoi, "WORKING_SET", 3)
            acc = build(name, scene, mailbox=mailbox)
        got = acc.intersect(rays)
        monkeypatch.undo()
        for k in ("index", "tests", "steps"):
            assert np.array_equal(getattr(got, k), getattr(ref, k)), (name, mailbox, k)
        assert got.t.tobytes() == ref.t.tobytes()
