"""Tests run in float64; float32 paths are compared against it explicitly."""

import contextlib
import gc
import os
import pathlib
import shutil
import sys
import tempfile

# The same programs compile in many modules (each module drops its
# executables, see below), in both test workers and in the command-line
# tests' subprocesses: one on-disk cache for the whole run serves the
# repeats. Set before jax is imported, so that subprocesses inherit it.
# The workers inherit the first process's environment, so it owns the cache.
_OWN_CACHE = "JAX_COMPILATION_CACHE_DIR" not in os.environ
if _OWN_CACHE:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="pidjax-tests-xla-")
# Every program, however quick to compile: the small ones add up over the
# many modules that compile them again.
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

import jax  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

jax.config.update("jax_enable_x64", True)

# Property-based tests: a few examples each by default (every new shape
# compiles); --hypothesis-profile=thorough for 25, heavy for the full search.
settings.register_profile("pidjax", max_examples=3)
settings.register_profile("thorough", max_examples=25)
settings.register_profile("heavy", max_examples=200)
settings.load_profile("pidjax")

sys.path.insert(0, str(pathlib.Path(__file__).parent))

PAPER = pathlib.Path(__file__).resolve().parents[1] / "pidjax" / "data"
PAPER_DELAYS = (0.01, 0.025, 0.05, 0.075, 0.1, 0.25, 0.5, 0.75, 1.0)


@pytest.fixture(autouse=True, scope="module")
def _fresh_compilation_caches():
    """Each module's compiled functions are dropped after it: a single
    process that kept every test's executables has crashed inside XLA's
    compiler late in the suite."""
    yield
    jax.clear_caches()
    gc.collect()


# What JAX records for every program it compiles (or loads from the on-disk
# cache); a call served by a compiled executable records nothing.
BACKEND_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


@contextlib.contextmanager
def compilations():
    """``with compilations() as count:`` counts the programs compiled (or
    loaded from the on-disk cache) inside the block, ``count[0]``, from every
    thread: a second call with the same shapes must compile none."""
    count = [0]

    def listener(event, duration, **kwargs):
        if event == BACKEND_COMPILE_EVENT:
            count[0] += 1

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield count
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


def pytest_unconfigure(config):
    if _OWN_CACHE:
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)


def sampled_options(integral, derivative, limits, antiwindup):
    """The sampled controller that the simulation and the discrete and
    exported controllers are compared on: Ts = 0.05 s, a filter of 0.03 s,
    both setpoint weights, the methods, limits and anti-windup given."""
    import pidjax

    return pidjax.PIDOptions(
        filter_time=0.03,
        sample_time=0.05,
        integral_method=integral,
        derivative_method=derivative,
        output_limits=limits,
        antiwindup=antiwindup,
        setpoint_weight=0.7,
        derivative_setpoint_weight=0.2,
    )
