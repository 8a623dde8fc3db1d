"""MJX air-hockey table: table spec, MJCF builder, brax-compatible env, serves, rendering.

The env (and with it JAX, MJX and brax) is imported on first use, so reading the config stays
cheap for the CLI.
"""

from mjxcoach import lazy_exports

_NAMES = {
    "default_config": "config", "build_mjcf": "mjcf",
    "AirHockeyEnv": "env", "in_goal": "env", "scan_until": "env",
    "sample_serves": "serves",
}
__all__ = sorted(_NAMES)
__getattr__, __dir__ = lazy_exports("mjxcoach.sim", _NAMES)
