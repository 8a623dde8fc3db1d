"""MJX air-hockey table: table spec, MJCF builder, brax-compatible env, serves, rendering."""

from mjxcoach.sim.config import default_config
from mjxcoach.sim.env import AirHockeyEnv, in_goal
from mjxcoach.sim.mjcf import build_mjcf

__all__ = ["AirHockeyEnv", "build_mjcf", "default_config", "in_goal"]
