"""Adaptive teaching: ZPDES, the four curricula, simulated learners, the study, statistics.

Modules: :mod:`~mjxcoach.teach.zpdes` (Algorithm 1), :mod:`~mjxcoach.teach.curricula` (the four
variants), :mod:`~mjxcoach.teach.learners`, :mod:`~mjxcoach.sim.analytic` (analytic round model),
:mod:`~mjxcoach.teach.study` (protocol, batched rollout, rounds.csv),
:mod:`~mjxcoach.teach.stats` (ANOVA, Tukey, power), :mod:`~mjxcoach.teach.questionnaires`,
:mod:`~mjxcoach.teach.stage` (``python train.py study``).
"""
