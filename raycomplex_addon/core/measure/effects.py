"""The effects that move a measured N_I away from the Poisson model's value, named in one place.

Section 5.3 names two deviations (the finite scene at low c, the weak cell criterion at high c) and
one artefact (Table 3's sawtooth from the power-of-two resolution); the implementation adds three
more choices a result depends on.  The reference all of them are measured against is the unbounded
scene, the exact cell criterion, float64, mailboxing on, a cell width fixed in units of rho^(-1/3),
and origins in free space: :data:`REFERENCE`.  :func:`effects_on` says which a record had switched on.
"""
from __future__ import annotations

EFFECTS = {
    "finite_scene": "n spheres in a cube: rays leave it without a hit (section 5.3, first deviation)",
    "cell_criterion": "the weak criterion lists a sphere when no face plane separates it from the cell (second deviation)",
    "resolution_rule": "cells per axis a power of two proportional to n, so the width jumps at n = 8^k (Table 3's sawtooth)",
    "mailbox": "without a mailbox a sphere listed in several cells is tested once per cell",
    "float32": "single-precision kernel (the float32 brute force's answer, not the exact one)",
    "origin_model": "origins not uniform in free space (the paper does not say; eq. 11 assumes a free eye)",
}
REFERENCE = {"extent": "unbounded", "cell_test": "exact", "resolution": "width", "mailbox": True, "dtype": "float64",
             "origins": ("outside", "eye", "unbounded-outside", "unbounded-eye")}


def effects_on(record: dict) -> list[str]:
    """The names of :data:`EFFECTS` a measure record had on (absent keys: that effect does not apply)."""
    opts = record.get("options") or {}
    on = []
    if record.get("extent", "finite") != "unbounded":
        on.append("finite_scene")
    if opts.get("cell_test") == "weak":
        on.append("cell_criterion")
    if record.get("algorithm") in ("grid", "octree") and (opts.get("pow2_n") is not None if record.get("extent") == "unbounded"
                                                          else opts.get("resolution", "pow2") == "pow2"):
        on.append("resolution_rule")  # unbounded: pow2_n, the rule's width for n spheres without their cube
    if "mailbox" in opts and not opts["mailbox"]:
        on.append("mailbox")
    if opts.get("dtype") == "float32":
        on.append("float32")
    if record.get("origins") not in REFERENCE["origins"]:
        on.append("origin_model")
    return on


__all__ = ["EFFECTS", "REFERENCE", "effects_on"]
