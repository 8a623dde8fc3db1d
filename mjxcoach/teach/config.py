"""Config of the `teach` section: the teaching study (protocol, ZPDES, learners, statistics).

The table, serve range, goal and time limit come from the ``sim`` section (``sim.table``,
``sim.serve``, ``sim.goal``, ``sim.physics.max_time_s``); the simulated person intercepts the
puck on the hitting line of the scripted striker (``mjxcoach.sim.scripted.default_striker``).

Learner population (``teach.learner.*``): each field is ``(median, spread)``; a participant's
value is drawn as ``median * exp(spread * N(0, 1))`` for positive quantities and
``sigmoid(logit(median) + spread * N(0, 1))`` for the fractions in (0, 1) (``trust``,
``naivety``); ``bias`` is ``(mean, sd)`` of a normal in radians. See ``mjxcoach.teach.learners``.
``--set teach.learner=paper_calibrated`` picks the population calibrated toward the paper's
effects (``NAMED`` below; ``mjxcoach.teach.calibration``).
"""

from __future__ import annotations

import ml_collections

from mjxcoach.config import require, require_choice, require_positive, require_range

GROUPS = ("random", "partition", "random_skill", "play_to_coach")
STAGES = ("practice", "trial", "training", "evaluation")

# learner field -> "positive" | "unit" | "normal" (how `(median, spread)` is drawn)
LEARNER_FIELDS = {
    "motor_noise": "positive",  # rad, angular sd of the strike at the reference serve speed
    "speed_noise": "positive",  # log-sd of the strike speed
    "learning_rate": "unit",  # step toward a successful strike, at the trained serve
    "generalisation": "positive",  # kernel width over the normalised serve space
    "trust": "unit",  # initial trust in the instruction (0 ignore, 1 copy the red arrow)
    "trust_gain": "unit",  # trust += gain * (1 - trust) after a followed instruction succeeds
    "trust_loss": "unit",  # trust -= loss * trust after it fails
    "imitation": "unit",  # step toward the shown hitting state, times trust, success or not
    "exploration": "positive",  # rad, deliberate angular exploration sd
    "frustration": "unit",  # failures raise exploration: level += f * (1 - level)
    "fatigue": "positive",  # motor noise grows by this fraction over the whole session
    "naivety": "unit",  # initial strike: mix of 'aim at the goal' (0) and 'send it back' (1)
    "bias": "normal",  # rad, personal offset of the initial aim
    "preferred_speed": "positive",  # m/s, initial strike speed
}


def default_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()

    c.protocol = ml_collections.ConfigDict()
    c.protocol.practice = 5
    c.protocol.trial = 30
    c.protocol.training = 100
    c.protocol.evaluation = 50
    c.protocol.participants_per_group = 7

    c.zpdes = ml_collections.ConfigDict()
    c.zpdes.zone_size = 5  # |Z|
    c.zpdes.window = 4  # d of eq. 6 (even)
    c.zpdes.tau = 3  # exclusion threshold
    c.zpdes.temperature = 1.0  # softmax temperature (the paper: 1)

    c.library = ml_collections.ConfigDict()
    c.library.num_synthetic = 15  # skills of the synthetic library (until the VQ-VAE exists)
    c.library.bank_fraction = 0.4  # fraction of synthetic skills banked off a side rim

    c.rounds = ml_collections.ConfigDict()
    c.rounds.model = "analytic"  # analytic | mjx
    c.rounds.max_bounces = 4  # rim reflections followed by the analytic model, per flight
    # rounds per call of the round model: with L > 1 the model plays every outcome branch of
    # the next L rounds at once (2^L - 1 rounds for L), the same logs in L times fewer
    # sequential calls; for a latency-bound model (MJX on a GPU), not the analytic one on a CPU
    c.rounds.lookahead = 1

    c.learner = ml_collections.ConfigDict()
    c.learner.kernel_grid = 5  # kernel centres per axis of the (|vx|, vy) serve space
    c.learner.motor_noise = (0.05, 0.3)
    c.learner.speed_noise = (0.1, 0.3)
    c.learner.learning_rate = (0.35, 0.5)
    c.learner.generalisation = (0.25, 0.3)
    c.learner.trust = (0.8, 0.5)
    c.learner.trust_gain = (0.1, 0.5)
    c.learner.trust_loss = (0.05, 0.5)
    c.learner.imitation = (0.5, 0.5)
    c.learner.exploration = (0.03, 0.3)
    c.learner.frustration = (0.2, 0.5)
    c.learner.fatigue = (0.1, 0.5)
    c.learner.naivety = (0.9, 0.5)
    c.learner.bias = (0.0, 0.3)
    c.learner.preferred_speed = (1.4, 0.2)

    c.power = ml_collections.ConfigDict()
    c.power.replications = 50  # whole studies simulated for the power table
    c.power.chunk = 25  # replications per compiled call (0: all in one call); memory, not results
    c.power.per_group = (4, 7, 10, 15)  # participants per group to evaluate power at
    c.power.alpha = 0.05
    return c


# Named alternatives for whole sub-sections (mjxcoach.config.set_value expands them into these
# dotted overrides): `--set teach.learner=paper_calibrated`.
#
# paper_calibrated: the default novice with slower, more serve-specific learning, whose expected
# effects on the improvement match the paper's decomposition effect. Obtained with
# mjxcoach.teach.calibration on the synthetic library (quick config, seed 0, 15 skills, 7 per
# group, analytic rounds): an 8 x 8 grid of learning_rate (0.2 ... 0.55) x generalisation
# (0.12 ... 0.28) medians, 150 replications each (common keys), loss = squared error of the
# mean eta^2 (decomposition, bandit, interaction) against the paper's (0.146, 0.035, 0.100),
# decomposition groups required to improve more, + 1e-3 x squared log/logit distance from the
# default medians (the eta^2 targets alone leave a ridge of equally good candidates). Checked
# on 500 fresh replications (PRNGKey(7); default -> paper_calibrated; paper): mean eta^2
# decomposition 0.068 -> 0.150 (0.146), bandit 0.035 -> 0.034 (0.035), interaction 0.035 ->
# 0.032 (0.100: no population median tried reaches it); Cohen's d decomposition 0.39 -> 0.76
# (0.833); power at p < 0.05 for decomposition 0.17 -> 0.46; skills mastered partition 10.8 ->
# 8.4, Play-to-Coach 14.8 -> 14.7 (Table I: 5.0, 8.0). `python -m mjxcoach.teach.calibration
# --out benchmarks/results/cpu/calibration.json` reruns the search and the check (about 4 min
# on 2 CPU cores); with the shipped skill library the check gives decomposition 0.044 -> 0.103.
NAMED = {
    "learner": {
        "paper_calibrated": {"learner.learning_rate": (0.3, 0.5),
                             "learner.generalisation": (0.18, 0.3)},
    },
}

PRESETS: dict[str, dict] = {
    "quick": {"power.replications": 50, "power.per_group": (4, 7, 10)},
    "paper": {"power.replications": 1000, "power.per_group": (4, 7, 10, 15, 20)},
    "full": {"power.replications": 10000, "power.per_group": (4, 7, 10, 15, 20, 30)},
}


def validate(c: ml_collections.ConfigDict) -> None:
    p = "teach"
    require_positive(c, p, "protocol.training", "protocol.participants_per_group",
                     "zpdes.zone_size", "zpdes.window", "zpdes.tau", "zpdes.temperature",
                     "library.num_synthetic", "learner.kernel_grid", "power.replications")
    require(c.protocol.participants_per_group >= 2, "teach.protocol.participants_per_group",
            c.protocol.participants_per_group,
            "must be >= 2: the 2x2 ANOVA needs 2 per group (stats.MIN_PER_GROUP)")
    require(isinstance(c.power.chunk, int) and c.power.chunk >= 0, "teach.power.chunk",
            c.power.chunk, "must be an integer >= 0: replications per compiled call, 0 = all "
            "in one call")
    for name in ("practice", "trial", "evaluation"):
        require_range(c, p, f"protocol.{name}", 0, None)
    require(c.protocol.trial > 0 and c.protocol.evaluation > 0, "teach.protocol.trial",
            (c.protocol.trial, c.protocol.evaluation),
            "trial and evaluation rounds must both be > 0 (improvement = evaluation - trial)")
    require(c.zpdes.window % 2 == 0, "teach.zpdes.window", c.zpdes.window,
            "must be even (eq. 6 compares two halves of d)")
    require_range(c, p, "library.bank_fraction", 0.0, 1.0)
    require_choice(c, p, "rounds.model", ("analytic", "mjx"))
    require_range(c, p, "rounds.max_bounces", 1, 16)
    require(isinstance(c.rounds.lookahead, int) and 1 <= c.rounds.lookahead <= 8,
            "teach.rounds.lookahead", c.rounds.lookahead,
            "must be an integer in [1, 8]: rounds per call of the round model, which plays "
            "2^L - 1 rounds for L")
    require_range(c, p, "power.alpha", 1e-6, 0.5)
    per_group = tuple(c.power.per_group)
    require(len(per_group) > 0 and all(isinstance(n, int) and n >= 2 for n in per_group),
            "teach.power.per_group", c.power.per_group, "must be integers >= 2")
    for name, kind in LEARNER_FIELDS.items():
        value = tuple(c.learner[name])
        field = f"teach.learner.{name}"
        require(len(value) == 2, field, value, "must be (median, spread)")
        centre, spread = value
        require(spread >= 0, field, value, "the spread (second number) must be >= 0")
        if kind == "positive":
            require(centre > 0, field, value, "the median (first number) must be > 0")
        elif kind == "unit":
            require(0 < centre < 1, field, value, "the median (first number) must be in (0, 1)")
