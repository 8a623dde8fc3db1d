"""The expert: arm constraints, velocity-level ATACOM, PPO (make_train), networks, evaluation.

``python train.py expert`` trains it (``mjxcoach.rl.stage``); later stages load it with
``mjxcoach.rl.networks.load_expert(folder)`` and ``mjxcoach.rl.atacom.build_env(config)``.
Names are imported lazily so that ``mjxcoach.rl.config`` stays cheap (no brax/flax import).
"""

from mjxcoach import lazy_exports

_NAMES = {
    "AtacomEnv": "atacom", "ConstraintMonitor": "atacom", "build_env": "atacom",
    "Expert": "networks", "expert_policy": "networks", "load_expert": "networks",
    "save_expert": "networks",
    "make_train": "ppo", "make_trainer": "ppo", "ppo_loss": "ppo", "fit": "ppo",
    "make_evaluate": "evaluate", "make_rollout": "evaluate", "held_out_serves": "evaluate",
    "brax_compat": "brax_ppo", "brax_train": "brax_ppo:train",
}
__all__ = sorted(_NAMES)
__getattr__, __dir__ = lazy_exports("mjxcoach.rl", _NAMES)
