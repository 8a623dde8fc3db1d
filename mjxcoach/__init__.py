"""mjxcoach: robot coaches in JAX (Play-to-Coach air hockey, RUBI apprenticeship learning)."""

__version__ = "0.1.0"
