"""Settings shared by every test lane (tests/core and tests/blender)."""

import os

try:
    from hypothesis import HealthCheck, settings
except ImportError:  # pragma: no cover - both venvs install hypothesis
    settings = None

if settings is not None:
    # "dev": hypothesis defaults without the per-example deadline (the first call of a NumPy
    # kernel is slow, and a 2-core machine under load is slower still).
    settings.register_profile("dev", deadline=None)
    # "ci": the same, derandomized so a CI run is reproducible, and printing the blob that
    # reproduces any failure.
    settings.register_profile(
        "ci",
        deadline=None,
        derandomize=True,
        print_blob=True,
        suppress_health_check=[HealthCheck.too_slow],
    )
    default = "ci" if os.environ.get("CI", "").lower() in ("1", "true", "yes") else "dev"
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", default))
