"""The memory limit a structure or a scene is checked against before it is allocated.

Default: half of the memory the kernel reports available (``MemAvailable`` of /proc/meminfo), else
half of the physical memory, else 4 GiB: a share that leaves the machine usable when the estimate
is low by a factor of two, and several processes of a sweep run side by side.
"""
from __future__ import annotations

import os

FALLBACK = 4 << 30  # [bytes] where the machine's memory cannot be read


class MemoryLimitError(ValueError):
    """A structure or scene whose estimated memory is above the limit (nothing was allocated)."""


def default_limit() -> int:
    """Half of the machine's available memory [bytes] (see the module docstring)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024 // 2
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 2
    except (AttributeError, ValueError, OSError):
        return FALLBACK


def limit(max_memory: int | None) -> int:
    """The limit in force: ``max_memory`` [bytes] if given, else :func:`default_limit`."""
    return default_limit() if max_memory is None else int(max_memory)


def human(nbytes: float) -> str:
    """Bytes in binary units, e.g. "3.2 GiB"."""
    x = float(nbytes)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(x) < 1024 or unit == "PiB":
            return f"{x:.0f} {unit}" if unit == "B" else f"{x:.3g} {unit}"
        x /= 1024
    return f"{x:.3g} EiB"  # pragma: no cover
