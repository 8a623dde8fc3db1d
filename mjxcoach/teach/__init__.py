"""Adaptive teaching: ZPDES, the four curricula, simulated learners, the study, statistics.

Modules: :mod:`~mjxcoach.teach.zpdes` (Algorithm 1), :mod:`~mjxcoach.teach.curricula` (the four
variants), :mod:`~mjxcoach.teach.learners`, :mod:`~mjxcoach.sim.analytic` (analytic round model),
:mod:`~mjxcoach.teach.study` (protocol, batched rollout), :mod:`~mjxcoach.teach.data`
(``rounds.csv``: written, read and checked),
:mod:`~mjxcoach.teach.stats` (ANOVA, Tukey, power), :mod:`~mjxcoach.teach.questionnaires`,
:mod:`~mjxcoach.teach.stage` (``python train.py study``) with its report's text in
:mod:`~mjxcoach.teach.report`.
"""

from mjxcoach import lazy_exports

_NAMES = {
    # a study: simulate it, or analyse real rounds
    "make_study": "study", "Protocol": "study", "protocol_from_config": "study",
    "outcomes": "study", "logs_to_frame": "data", "participant_table": "study",
    "learning_curves": "study", "load_rounds": "data", "load_study_rounds": "data",
    "simulate_replications": "stage",
    # learner theories
    "Learner": "learners", "make_learner": "learners", "make_strategy_learner": "learners",
    "make_motor_learner": "learners",
    # the paper's statistics, power and sensitivity
    "anova_2x2": "stats", "tukey_hsd": "stats", "group_summary": "stats",
    "run_sweep": "power", "power_table": "power", "n_for_power": "power",
    "sensitivity": "power",
}
__all__ = sorted(_NAMES)
__getattr__, __dir__ = lazy_exports("mjxcoach.teach", _NAMES)
