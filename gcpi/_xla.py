"""XLA settings gcpi applies before JAX starts its backend (they are read once, at the first computation).

On CPU, XLA's default matmul path (YNNPACK fusions) runs the TQC update 15-25% slower than XNNPACK
dots on the 2-core machines we measure on (interleaved runs, `benchmarks/`). These are CPU-only
flags: GPU and TPU backends ignore them. Opt out with ``GCPI_XLA_DEFAULTS=0``; a flag the user
already sets in ``XLA_FLAGS`` is never overridden.
"""

from __future__ import annotations

import os

CPU_FLAGS = {
    "--xla_cpu_experimental_ynn_fusion_type": "",
    "--xla_cpu_use_xnnpack": "true",
    "--xla_cpu_experimental_xnn_fusion_type": "LIBRARY_FUSION_TYPE_INDIVIDUAL_DOT",
}


def apply_defaults(environ: dict[str, str] | None = None) -> str:
    """Add gcpi's CPU flags to ``XLA_FLAGS`` (keeping the user's); returns the resulting value."""
    env = os.environ if environ is None else environ
    current = env.get("XLA_FLAGS", "")
    if env.get("GCPI_XLA_DEFAULTS", "1") == "0":
        return current
    present = {item.split("=", 1)[0] for item in current.split()}
    extra = [f"{k}={v}" for k, v in CPU_FLAGS.items() if k not in present]
    value = " ".join([current, *extra]).strip()
    env["XLA_FLAGS"] = value
    return value
