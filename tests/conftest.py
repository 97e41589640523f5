"""Settings shared by every test lane (tests/core and tests/blender)."""

import os
import tempfile

# Compiled kernels (core/jit) are cached for this run only: shared by the test modules and by the
# scripts the tests start (they inherit the variable), never reused across runs.
if "NUMBA_CACHE_DIR" not in os.environ:
    import atexit
    import shutil

    os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="raycomplex-numba-")
    atexit.register(shutil.rmtree, os.environ["NUMBA_CACHE_DIR"], True)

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
    # "soak": the option fuzz's long run, HYPOTHESIS_PROFILE=soak (about 10^4 examples over its
    # tests: tests/core/test_fuzz_options.py sizes itself from this profile's max_examples).
    settings.register_profile(
        "soak",
        deadline=None,
        max_examples=10_000,
        print_blob=True,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large],
    )
    default = "ci" if os.environ.get("CI", "").lower() in ("1", "true", "yes") else "dev"
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", default))
