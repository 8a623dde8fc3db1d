"""MJX air-hockey table: table spec, MJCF builder, brax-compatible env, serves, rendering.

The env (and with it JAX, MJX and brax) is imported on first use, so reading the config stays
cheap for the CLI.
"""

from mjxcoach.sim.config import default_config
from mjxcoach.sim.mjcf import build_mjcf

__all__ = ["AirHockeyEnv", "build_mjcf", "default_config", "in_goal"]


def __getattr__(name):
    if name in ("AirHockeyEnv", "in_goal"):
        from mjxcoach.sim import env

        return getattr(env, name)
    raise AttributeError(f"module 'mjxcoach.sim' has no attribute {name!r}")
