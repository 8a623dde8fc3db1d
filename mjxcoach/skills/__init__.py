"""Sub-skills: expert rollouts -> (s0, s_h) pairs -> a VQ-VAE -> a teachable skill library.

Modules: :mod:`~mjxcoach.skills.collect` (batched expert rollouts), :mod:`~mjxcoach.skills.vqvae`
(the Flax VQ-VAE, eqs. 3-5), :mod:`~mjxcoach.skills.discover` (decode, merge, select),
:mod:`~mjxcoach.skills.library` (the library, its JSON file, executing a skill from a learner's
contact point), :mod:`~mjxcoach.skills.stage` (``python train.py skills``).
"""

from mjxcoach import lazy_exports

_NAMES = {
    "make_serves": "collect", "make_collect": "collect", "collect_population": "collect",
    "Repels": "collect",
    "fit_vqvae": "vqvae:fit", "VQVAE": "vqvae",
    "build_library": "discover",
    "SkillLibrary": "library", "load_library": "library:load_json",
    "save_library": "library:save_json", "synthetic_library": "library",
    "learner_hitting_states": "library", "skill_paths": "library",
    "reading_misses": "library",
}
__all__ = sorted(_NAMES)
__getattr__, __dir__ = lazy_exports("mjxcoach.skills", _NAMES)
