"""The expert: arm constraints, velocity-level ATACOM, PPO (make_train), networks, evaluation.

``python train.py expert`` trains it (``mjxcoach.rl.stage``); later stages load it with
``mjxcoach.rl.networks.load_expert(folder)`` and ``mjxcoach.rl.stage.build_env(config)``.
Names are imported lazily so that ``mjxcoach.rl.config`` stays cheap (no brax/flax import).
"""

import importlib

_NAMES = {
    "AtacomEnv": "atacom", "ConstraintMonitor": "atacom",
    "Expert": "networks", "expert_policy": "networks", "load_expert": "networks",
    "save_expert": "networks",
    "make_train": "ppo", "make_trainer": "ppo", "ppo_loss": "ppo", "fit": "ppo",
}
__all__ = sorted(_NAMES)


def __getattr__(name):
    if name in _NAMES:
        return getattr(importlib.import_module(f"mjxcoach.rl.{_NAMES[name]}"), name)
    raise AttributeError(f"module 'mjxcoach.rl' has no attribute {name!r}")
