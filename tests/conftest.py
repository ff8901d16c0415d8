"""Test settings: deterministic CPU JAX, one compilation cache for every test's workdir, quiet third-party
warnings."""

import atexit
import os
import shutil
import tempfile
import warnings

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
if "GCPI_JAX_CACHE" not in os.environ:  # the trials of every test compile the same programs: once
    os.environ["GCPI_JAX_CACHE"] = tempfile.mkdtemp(prefix="gcpi-tests-jax-cache-")
    atexit.register(shutil.rmtree, os.environ["GCPI_JAX_CACHE"], True)
warnings.filterwarnings("ignore", message=".*AdroitHand.*")
