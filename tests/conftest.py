"""Test settings: deterministic CPU JAX, quiet third-party warnings."""

import os
import warnings

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
warnings.filterwarnings("ignore", message=".*AdroitHand.*")
