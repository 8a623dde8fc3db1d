"""Teacher imitation (RUBI apprenticeship learning): learn a teaching policy from coded sessions.

Modules: :mod:`~mjxcoach.imitation.data` (coded-sessions schema, the 5 actions, validating CSV
loader), :mod:`~mjxcoach.imitation.triad` (teacher-child-robot simulator, ground-truth teacher),
:mod:`~mjxcoach.imitation.features` (128 temporal-kernel history features, Fig. 4),
:mod:`~mjxcoach.imitation.logistic` (direct approach: multinomial ridge logistic regression),
:mod:`~mjxcoach.imitation.iohmm` (indirect approach: action-conditioned HMM, EM, Viterbi),
:mod:`~mjxcoach.imitation.planning` (eq. 2 reward, policy / value iteration),
:mod:`~mjxcoach.imitation.evaluate` (Table I, Table II, Fig. 5, rhythm),
:mod:`~mjxcoach.imitation.loop` (closing the loop), :mod:`~mjxcoach.imitation.sweep` (Table I / II
over many simulated cohorts, the cohort axis sharded over devices),
:mod:`~mjxcoach.imitation.stage` (``python train.py imitation``) with its report's text in
:mod:`~mjxcoach.imitation.report`.
"""

from mjxcoach import lazy_exports

_NAMES = {
    # coded sessions
    "Sessions": "data", "load_sessions": "data", "write_sessions": "data",
    "ACTIONS": "data", "simulate_cohort": "triad",
    # the direct and the indirect model, and the paper's evaluation
    "session_features": "features", "fit_direct": "logistic:fit",
    "predict_proba": "logistic", "fit_em": "iohmm", "viterbi_paths": "iohmm",
    "fit_indirect": "evaluate", "evaluate_cohort": "evaluate:evaluate",
    "table1_correlations": "evaluate", "close_the_loop": "loop",
}
__all__ = sorted(_NAMES)
__getattr__, __dir__ = lazy_exports("mjxcoach.imitation", _NAMES)
