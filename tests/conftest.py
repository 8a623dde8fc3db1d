"""Shared test setup: CPU JAX, float32, and JAX's persistent compilation cache.

The cache (``.jax_cache/`` at the repo root, ignored by git) makes a second run of the suite skip
most XLA compilations; the suite must still pass within its time budget on a cold cache.
Compiled functions that several tests need live in session-scoped fixtures.
"""

import os
import pathlib

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

# MJXCOACH_JAX_CACHE=/tmp/empty-dir times the suite on a cold cache.
_CACHE = os.environ.get(
    "MJXCOACH_JAX_CACHE", pathlib.Path(__file__).resolve().parents[1] / ".jax_cache"
)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
