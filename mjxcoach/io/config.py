"""Config of the ``io`` section: what a run writes besides its results, and the compile cache.

Nothing here changes what a run computes, so a run resumes under other ``io`` values
(:data:`mjxcoach.config.OUTPUT_ONLY`).
"""

from __future__ import annotations

import ml_collections

from mjxcoach.config import require


def default_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    # TensorBoard scalars (tensorboardX event files under the run's tensorboard/ folder) next to
    # every numeric field of metrics.jsonl; needs the tensorboard extra
    # (pip install 'mjxcoach[tensorboard]')
    c.tensorboard = False
    # the command line turns on JAX's persistent compilation cache, so that a second run of the
    # same programs skips XLA compiling; False leaves JAX's own setting
    c.compilation_cache = True
    # "" = <the user's cache directory>/mjxcoach/jax ($XDG_CACHE_HOME or ~/.cache)
    c.compilation_cache_dir = ""
    return c


def validate(c: ml_collections.ConfigDict) -> None:
    for name in ("tensorboard", "compilation_cache"):
        require(isinstance(c[name], bool), f"io.{name}", c[name], "must be true or false")
    require(isinstance(c.compilation_cache_dir, str), "io.compilation_cache_dir",
            c.compilation_cache_dir, "must be a folder path (\"\" = the user's cache directory)")
