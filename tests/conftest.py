"""Test settings: deterministic CPU JAX, one compilation cache for every test's workdir, quiet third-party
warnings."""

import atexit
import gc
import os
import shutil
import tempfile
import warnings

import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
if "GCPI_JAX_CACHE" not in os.environ:  # the trials of every test compile the same programs: once
    os.environ["GCPI_JAX_CACHE"] = tempfile.mkdtemp(prefix="gcpi-tests-jax-cache-")
    atexit.register(shutil.rmtree, os.environ["GCPI_JAX_CACHE"], True)
warnings.filterwarnings("ignore", message=".*AdroitHand.*")


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Drop JAX's compiled programs after each test module. Every XLA:CPU executable holds its own memory
    maps (measured: ~2,500 more per 20 s of the goal tests), so one process running the whole suite reached
    the kernel's 65,530 (vm.max_map_count) and LLVM segfaulted mid-compile; later modules recompile what
    they share (the persistent cache above keeps that cheap)."""
    yield
    import jax

    jax.clear_caches()
    gc.collect()
