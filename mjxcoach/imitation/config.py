"""Config of the `imitation` section (RUBI apprenticeship learning).

* ``cohort``: the simulated teaching triads (8 children, about 4 minutes each, as in the paper).
* ``child`` / ``teacher`` / ``robot``: the triad simulator's child model, the ground-truth teacher
  policy (timing rules) and the robot's hand-made fixed-frequency reminder (the paper's baseline).
* ``direct``: temporal-kernel features + multinomial ridge logistic regression.
* ``indirect``: action-conditioned HMM (EM), eq. 2 reward, policy iteration, the deployed
  Boltzmann policy (its planning settings by nested cross-validation).
* ``evaluate``: Table I / II, Fig. 5, rhythm.
* ``loop``: closing the loop (record, retrain, redeploy).
* ``sweep``: optionally, Table I / II over many simulated cohorts (a distribution, not one draw),
  the cohort axis sharded over ``--devices``.
"""

from __future__ import annotations

import ml_collections

from mjxcoach.config import require, require_choice, require_positive, require_range

SOLVERS = ("auto", "lbfgs", "newton")  # direct.solver (logistic.solver_name resolves auto)
SCANS = ("auto", "sequential", "parallel")  # indirect.scan (iohmm.parallel_scan resolves auto)


def default_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()

    c.cohort = ml_collections.ConfigDict()
    c.cohort.num_children = 8  # children simulated, one session each (the paper: 8)
    c.cohort.session_seconds = (210, 270)  # each child's session length is uniform in this range

    # Child model (one draw per child: knowledge ~ uniform(knowledge range)).
    c.child = ml_collections.ConfigDict()
    c.child.knowledge = (0.35, 0.8)  # P(touch is right | touching, no hint), per child
    c.child.touch_rate = 0.06  # P(touch) per second when not prompted
    c.child.prompt_boost = 0.45  # extra P(touch) right after a prompt, decays with 3 s
    c.child.hint_boost = 0.35  # extra P(right) right after a hint, decays with 5 s
    c.child.wander = 0.01  # P(go far away) per second
    c.child.come_back = 0.15  # P(come back) per second when far
    c.child.after_right = 0.25  # P(touch again) per second after having answered right
    c.child.learn = 0.05  # knowledge += learn * (1 - knowledge) after feedback

    # Ground-truth teacher: the action she wants the triad to take, by a priority cascade.
    c.teacher = ml_collections.ConfigDict()
    c.teacher.feedback_prob = 0.85  # feedback the second after a correct touch
    c.teacher.hint_after_s = 12  # hint when no correct answer for this long (s) ...
    c.teacher.hint_prob = 0.25  # ... with this probability per second ...
    c.teacher.hint_gap_s = 6  # ... and no hint in the last hint_gap_s seconds
    c.teacher.double_repeat_prob = 0.35  # repeat the name again right after a repeat
    c.teacher.ask_after_wrong_prob = 0.4  # ask the question again after a wrong touch
    c.teacher.repeat_prob = 0.03  # spontaneous repeat per second
    c.teacher.ask_prob = 0.03  # spontaneous question per second

    c.robot = ml_collections.ConfigDict()
    c.robot.reminder_period_s = 10  # RUBI says the name every this many seconds (random phase)

    c.direct = ml_collections.ConfigDict()
    c.direct.num_scales = 16  # kernels of 1..16 s over 8 channels -> 128 features
    # kernel shape: box (mean over the last w s: the paper's "bank of filters") or any (was the
    # channel on in the last w s: Table II's "in the last 1 second, 2 seconds, ...")
    c.direct.kernel = "box"
    c.direct.ridge = 1.0  # lambda of sum(cross-entropy) + lambda/2 |W|^2 (sklearn C = 1/lambda)
    c.direct.ridges = (0.1, 1.0, 10.0, 100.0)  # ridge sweep reported beside Table I
    # the fit: lbfgs (optax L-BFGS to tol, at most max_iter iterations), newton (newton_iters
    # Newton steps; the same minimiser, a few large matrix products instead of many small steps)
    # or auto (newton where JAX's default backend is not the CPU, lbfgs on the CPU: the faster
    # of the two on each, measured by the imitation_sweep benchmarks)
    c.direct.solver = "auto"
    c.direct.max_iter = 300  # L-BFGS iterations (stops earlier at tol)
    c.direct.tol = 1e-5  # gradient-norm tolerance of the per-sample objective
    c.direct.newton_iters = 10  # Newton steps (the sweep's gradient norms are near 1e-7 after 8)

    c.indirect = ml_collections.ConfigDict()
    c.indirect.num_states = 4  # hidden states of the action-conditioned HMM
    c.indirect.emission = "bernoulli"  # bernoulli: independent per child channel; categorical: 2^4
    c.indirect.em_iters = 60  # EM iterations per restart
    c.indirect.restarts = 4  # EM restarts from random parameters (best likelihood kept)
    # the forward-backward passes: sequential (lax.scan over seconds), parallel (associative
    # scans, log-depth for K times the arithmetic: for small batches on a GPU), auto (parallel
    # unless JAX runs on the CPU)
    c.indirect.scan = "sequential"
    c.indirect.gamma = 0.9  # discount of the plain MDP and of planning = fixed (cv: cv_gammas)
    # eq. 2's reading: no_intervention (the text's: high reward where the teacher did nothing)
    # or as_printed (1 - that: high reward where she acted)
    c.indirect.reward = "no_intervention"
    # the state a teacher action is paired with: same_second (V_t with Omega_t, eq. 2's index)
    # or before (V_{t-1}: the state in which she decided to act)
    c.indirect.pairing = "same_second"
    # pseudo-seconds pulling each action's transition rows toward the no-action rows before
    # planning (an action does what doing nothing does until the data shows otherwise); 0 = the
    # EM estimates as they are (a state-action never seen keeps its random start); with
    # planning = fixed and in the sweep (planning = cv picks it from cv_priors)
    c.indirect.transition_prior = 10.0
    # reward units charged for every second of acting: the robot acts where that buys more
    # teacher-idle time than the estimates' noise (0 = the paper's MDP, no cost); with
    # planning = fixed and in the sweep (planning = cv picks it from cv_costs)
    c.indirect.action_cost = 0.05
    # the deployed policy: softmax(Q(s, .) / temperature) in each hidden state (reward units, as
    # action_cost), drawn under the robot's belief; 0 = the deterministic policy (policy
    # iteration's); with planning = fixed and in the sweep (planning = cv picks it from
    # cv_temperatures)
    c.indirect.temperature = 0.0
    # the deployable policy's planning settings: cv (transition prior x action cost x discount
    # from the cv_* grids, chosen by nested leave-one-child-out on the likelihood of the
    # teacher's held-out actions: mjxcoach.imitation.planning_cv) or fixed (transition_prior,
    # action_cost, gamma as set); the paper's plain MDP (prior 0, cost 0) is reported beside it
    c.indirect.planning = "cv"
    c.indirect.cv_priors = (0.0, 1.0, 10.0, 100.0)  # transition priors the cross-validation tries
    c.indirect.cv_costs = (0.0, 0.02, 0.05, 0.1)  # action costs it tries
    c.indirect.cv_gammas = (0.5, 0.9)  # discounts it tries
    # temperatures it tries (0 = deterministic, the policy without a temperature)
    c.indirect.cv_temperatures = (0.0, 0.003, 0.01, 0.03, 0.1)

    c.evaluate = ml_collections.ConfigDict()
    # the label the direct model is fitted to and Table I / II, Fig. 5 and the rhythm score:
    # teacher (her own actions, the paper's "actual actions of the teacher") or merged (teacher
    # or robot: the robot's reminder counts as a repeat)
    c.evaluate.target = "teacher"
    c.evaluate.smooth_width_s = 2.0  # Table I's "Gaussian kernel of width 2 seconds" (s)
    # what that width is: sigma (the kernel's standard deviation) or fwhm (its full width at
    # half maximum, sigma = width / 2.355)
    c.evaluate.smooth_width = "sigma"
    c.evaluate.rhythm_window_s = 120  # non-overlapping 2-minute windows
    c.evaluate.rhythm_samples = 32  # sampled action sequences per model for its spectrum
    # ridge of the one-vs-rest models of Table II's group selection
    c.evaluate.selection_ridge = 1.0
    c.evaluate.selection_newton_iters = 10  # Newton steps of each one-vs-rest group model
    # fits run lax.map over folds/ridges/groups in vmapped batches of this size; 0 = one vmap
    # over everything (the GPU choice)
    c.evaluate.batch_size = 4
    # fresh simulated cohorts (the seed's own stream) on which the direct LOCO and the indirect
    # nested cross-validation run again, for their spread (simulated data only; 0 = none)
    c.evaluate.fresh_cohorts = 5

    c.loop = ml_collections.ConfigDict()
    c.loop.iterations = 3  # record -> retrain -> redeploy cycles
    # learned policies deployed as the robot (direct, indirect)
    c.loop.models = ("direct", "indirect")
    c.loop.aggregate = True  # retrain on all sessions recorded so far (else the latest only)

    # `train.py imitation --data sessions.csv` (mjxcoach.imitation.data.load_sessions)
    c.data = ml_collections.ConfigDict()
    c.data.strict = False  # True: a second with two teacher actions is an error, not a fix

    c.sweep = ml_collections.ConfigDict()
    c.sweep.num_cohorts = 0  # simulated cohorts (0 = no sweep); a multiple of the devices
    c.sweep.cohort_batch = 10  # cohorts vmapped at once per device (lax.map); 0 = all at once
    return c


# tuple fields of any length (every other tuple keeps its default length: mjxcoach.config)
VARIABLE_LENGTH = ("direct.ridges", "loop.models", "indirect.cv_priors", "indirect.cv_costs",
                   "indirect.cv_gammas", "indirect.cv_temperatures")

PRESETS: dict[str, dict] = {
    # two fresh cohorts on a CPU (each repeats the whole evaluation); five from the paper preset
    "quick": {"evaluate.fresh_cohorts": 2},
    # one GPU: every fold's fit in one vmap (in batches, each batch's EM loops wait on the last)
    "paper": {"loop.iterations": 5, "evaluate.batch_size": 0},
    "full": {"loop.iterations": 8, "indirect.restarts": 16, "indirect.em_iters": 200},
}


def _numbers(value, length: int | None = None, whole: bool = False) -> bool:
    """``value`` is a tuple/list of real numbers (of ``length``; whole numbers if ``whole``)."""
    if not isinstance(value, (tuple, list)) or (length is not None and len(value) != length):
        return False
    real = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    return real and (not whole or all(float(v).is_integer() for v in value))


def validate(c: ml_collections.ConfigDict) -> None:
    p = "imitation"
    require_positive(c, p, "cohort.num_children", "child.touch_rate", "direct.num_scales",
                     "direct.max_iter", "direct.tol", "direct.newton_iters",
                     "indirect.num_states", "indirect.em_iters",
                     "indirect.restarts", "evaluate.smooth_width_s", "evaluate.rhythm_window_s",
                     "evaluate.rhythm_samples", "evaluate.selection_ridge",
                     "evaluate.selection_newton_iters", "loop.iterations",
                     "robot.reminder_period_s", "teacher.hint_after_s")
    require(c.cohort.num_children >= 2, f"{p}.cohort.num_children", c.cohort.num_children,
            "must be >= 2 (leave-one-child-out)")
    require(_numbers(c.cohort.session_seconds, 2, whole=True), f"{p}.cohort.session_seconds",
            c.cohort.session_seconds, "must be (min, max): two whole numbers of seconds")
    lo, hi = c.cohort.session_seconds
    require(0 < lo <= hi, f"{p}.cohort.session_seconds", c.cohort.session_seconds,
            "must be (min, max) seconds with 0 < min <= max")
    require(lo >= c.evaluate.rhythm_window_s, f"{p}.cohort.session_seconds",
            c.cohort.session_seconds, f"min must be >= evaluate.rhythm_window_s "
            f"({c.evaluate.rhythm_window_s})")
    require(_numbers(c.child.knowledge, 2), f"{p}.child.knowledge", c.child.knowledge,
            "must be (lo, hi): two numbers in [0, 1]")
    k_lo, k_hi = c.child.knowledge
    require(0 <= k_lo <= k_hi <= 1, f"{p}.child.knowledge", c.child.knowledge,
            "must be (lo, hi) with 0 <= lo <= hi <= 1")
    for name in ("prompt_boost", "hint_boost", "wander", "come_back", "after_right", "learn"):
        require_range(c, p, f"child.{name}", 0.0, 1.0)
    require_range(c, p, "child.touch_rate", 0.0, 1.0)
    for name in ("feedback_prob", "hint_prob", "double_repeat_prob", "ask_after_wrong_prob",
                 "repeat_prob", "ask_prob"):
        require_range(c, p, f"teacher.{name}", 0.0, 1.0)
    require_range(c, p, "teacher.hint_gap_s", 0, None)
    require_range(c, p, "direct.ridge", 0.0, None)
    require(_numbers(c.direct.ridges) and len(c.direct.ridges) > 0
            and all(r >= 0 for r in c.direct.ridges),
            f"{p}.direct.ridges", c.direct.ridges, "must be a non-empty tuple of ridges >= 0")
    require_range(c, p, "evaluate.batch_size", 0, None)
    require_range(c, p, "sweep.num_cohorts", 0, None)
    require_range(c, p, "sweep.cohort_batch", 0, None)
    require_choice(c, p, "direct.solver", SOLVERS)
    require_choice(c, p, "indirect.emission", ("bernoulli", "categorical"))
    require_choice(c, p, "indirect.scan", SCANS)
    require_choice(c, p, "indirect.reward", ("no_intervention", "as_printed"))
    require_choice(c, p, "indirect.pairing", ("same_second", "before"))
    require_range(c, p, "indirect.transition_prior", 0.0, None)
    require_range(c, p, "indirect.action_cost", 0.0, None)
    require_range(c, p, "indirect.temperature", 0.0, None)
    require_choice(c, p, "indirect.planning", ("cv", "fixed"))
    for name, hi in (("cv_priors", None), ("cv_costs", None), ("cv_gammas", 0.999),
                     ("cv_temperatures", None)):
        v = c.indirect[name]
        require(_numbers(v) and len(v) > 0 and all(x >= 0 and (hi is None or x <= hi) for x in v),
                f"{p}.indirect.{name}", v, "must be a non-empty tuple of numbers >= 0"
                + ("" if hi is None else f" and <= {hi}"))
    require_range(c, p, "evaluate.fresh_cohorts", 0, None)
    require_choice(c, p, "direct.kernel", ("box", "any"))
    require_choice(c, p, "evaluate.target", ("teacher", "merged"))
    require_choice(c, p, "evaluate.smooth_width", ("sigma", "fwhm"))
    require_range(c, p, "indirect.gamma", 0.0, 0.999)
    require(c.indirect.num_states >= 2, f"{p}.indirect.num_states", c.indirect.num_states,
            "must be >= 2")
    require(isinstance(c.loop.models, (tuple, list)) and len(c.loop.models) > 0
            and all(m in ("direct", "indirect") for m in c.loop.models),
            f"{p}.loop.models", c.loop.models, "must be a tuple of direct, indirect")
