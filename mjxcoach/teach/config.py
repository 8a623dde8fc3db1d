"""Config of the `teach` section: the teaching study (protocol, ZPDES, learners, statistics).

The table, serve range, goal and time limit come from the ``sim`` section (``sim.table``,
``sim.serve``, ``sim.goal``, ``sim.physics.max_time_s``); the simulated person intercepts the
puck on the hitting line of the scripted striker (``mjxcoach.sim.scripted.default_striker``).

Learners (``teach.learner``): ``model`` names the learner theory of the study (``THEORIES``:
``strategy`` or ``motor``, see ``mjxcoach.teach.learners``), and ``teach.learner.<model>`` is
its population: each field is ``(median, spread)``; a participant's value is drawn as
``median * exp(spread * N(0, 1))`` for positive quantities and ``sigmoid(logit(median) + spread
* N(0, 1))`` for the fractions in (0, 1); ``bias`` is ``(mean, sd)`` of a normal in radians.
``--set teach.learner.strategy=fitted_to_paper`` picks a strategy population fitted to the
paper's eta^2 (``NAMED`` below; ``mjxcoach.teach.calibration``): it is no evidence for the model
when compared with the paper.
"""

from __future__ import annotations

import re

import ml_collections

from mjxcoach.config import require, require_choice, require_positive, require_range

GROUPS = ("random", "partition", "random_skill", "play_to_coach")
STAGES = ("practice", "trial", "training", "evaluation")

# learner field -> "positive" | "unit" | "normal" (how `(median, spread)` is drawn); what each
# field means is said in default_config, the priors behind the defaults in mjxcoach.teach.learners
STRATEGY_FIELDS = {
    "motor_noise": "positive",
    "speed_noise": "positive",
    "learning_rate": "unit",
    "generalisation": "positive",
    "trust": "unit",
    "trust_gain": "unit",
    "trust_loss": "unit",
    "imitation": "unit",
    "exploration": "positive",
    "frustration": "unit",
    "fatigue": "positive",
    "naivety": "unit",
    "bias": "normal",
    "preferred_speed": "positive",
    "miss": "unit",
    "copying": "unit",
    "reading_noise": "positive",
}
MOTOR_FIELDS = {
    "angle_sd": "positive",
    "angle_sd_floor": "positive",
    "speed_sd": "positive",
    "speed_sd_floor": "positive",
    "miss": "unit",
    "practice_rate": "positive",
    "transfer": "unit",
    "bias": "normal",
    "trust": "unit",
    "trust_gain": "unit",
    "trust_loss": "unit",
    "preferred_speed": "positive",
    "value_rate": "unit",
    "copying": "unit",
    "reading_noise": "positive",
}
THEORIES = {"strategy": STRATEGY_FIELDS, "motor": MOTOR_FIELDS}


def default_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()

    c.protocol = ml_collections.ConfigDict()
    c.protocol.practice = 5  # rounds of free practice (the paper: 5)
    c.protocol.trial = 30  # rounds before teaching, the baseline (the paper: 30)
    c.protocol.training = 100  # rounds taught by the group's curriculum (the paper: 100)
    c.protocol.evaluation = 50  # rounds after teaching (the paper: 50)
    c.protocol.participants_per_group = 7  # the paper: 7 in each of the four groups

    c.coach = ml_collections.ConfigDict()
    # rounds of a real participant in the browser coach (`train.py coach`): practice, trial,
    # training, evaluation (the paper: 5, 30, 100, 50); separate from teach.protocol, the
    # simulated study's, so a pilot can be short
    c.coach.rounds = (5, 30, 100, 50)
    c.coach.rest_between_stages_s = 300.0  # s of rest between stages (the paper: 5 min)
    c.coach.rest_in_training_s = 120.0  # s of the rest within training (the paper: 2 min)
    # training rounds before the rest within training: the paper gives one 2-minute rest
    # "during the training stage" and not where; 0 = half way, -1 = no rest within training
    c.coach.rest_in_training_after = 0
    c.coach.serve_delay_s = 1.0  # s the page shows the coming serve before the robot strikes
    c.coach.frames_per_control_step = 2  # state frames sent to the page per control step
    # the study's entry and exit (docs/coach.md): the consent text is this file of the study
    # folder (plain text, paragraphs split by blank lines; without it the page shows a
    # generic text and the server's log says so); "" = the generic text
    c.coach.consent_file = "consent.md"
    c.coach.comprehension = True  # check the instructions were understood before round 1
    # device check before round 1: the display's measured refresh rate must reach this
    # (frames/s; 0 = record only)
    c.coach.min_refresh_hz = 50.0
    c.coach.pointer_types = ("mouse", "pen", "touch")  # device check: the pointers allowed
    c.coach.fullscreen = True  # ask the browser for fullscreen when the rounds begin
    # online studies: `/join?PARAM=ID` makes a participant (balanced group) whose ID is the
    # first of participant_id_params present; False: only the experimenter adds participants
    c.coach.open_enrolment = False
    # URL parameters a participant's ID is read from (Prolific passes PROLIFIC_PID); a
    # participant's link carrying one records it as their external ID
    c.coach.participant_id_params = ("PROLIFIC_PID", "participant_id")
    # shown when the questionnaires are done: a fixed code (a recruitment platform's), or
    # "" for a random code per participant
    c.coach.completion_code = ""
    # where the page then sends the participant ("{code}" is replaced by the code; "" = the
    # page stays)
    c.coach.completion_url = ""
    c.zpdes = ml_collections.ConfigDict()
    c.zpdes.zone_size = 5  # |Z|
    c.zpdes.window = 4  # d of eq. 6 (even)
    c.zpdes.tau = 3  # exclusion threshold
    c.zpdes.temperature = 1.0  # softmax temperature (the paper: 1)

    c.library = ml_collections.ConfigDict()
    c.library.num_synthetic = 15  # skills of the synthetic library (where no skills.json is found)
    c.library.bank_fraction = 0.4  # fraction of synthetic skills banked off a side rim

    c.rounds = ml_collections.ConfigDict()
    c.rounds.model = "analytic"  # analytic | mjx
    c.rounds.max_bounces = 4  # rim reflections followed by the analytic model, per flight
    # rounds per call of the round model: with L > 1 the model plays every outcome branch of
    # the next L rounds at once (2^L - 1 rounds for L), the same logs in L times fewer
    # sequential calls; for a latency-bound model (MJX on a GPU), not the analytic one on a CPU
    c.rounds.lookahead = 1

    c.learner = ml_collections.ConfigDict()
    c.learner.model = "strategy"  # the study's learner theory: strategy | motor
    c.learner.kernel_grid = 5  # strategy: kernel centres per axis of the (|vx|, vy) serve space
    s = c.learner.strategy = ml_collections.ConfigDict()
    s.motor_noise = (0.05, 0.3)  # rad, angular sd of the strike at the reference serve speed
    s.speed_noise = (0.1, 0.3)  # log-sd of the strike speed
    s.learning_rate = (0.35, 0.5)  # step toward a successful strike, at the trained serve
    s.generalisation = (0.25, 0.3)  # kernel width over the normalised serve space
    s.trust = (0.8, 0.5)  # initial trust in the instruction (0 ignore, 1 copy the red arrow)
    s.trust_gain = (0.1, 0.5)  # trust += gain * (1 - trust) after a followed instruction succeeds
    s.trust_loss = (0.05, 0.5)  # trust -= loss * trust after it fails
    s.imitation = (0.5, 0.5)  # step toward the shown hitting state, times trust, success or not
    s.exploration = (0.03, 0.3)  # rad, deliberate angular exploration sd
    s.frustration = (0.2, 0.5)  # failures raise exploration: level += f * (1 - level)
    s.fatigue = (0.1, 0.5)  # motor noise grows by this fraction over the whole session
    s.naivety = (0.9, 0.5)  # initial strike: mix of 'aim at the goal' (0) and 'send it back' (1)
    s.bias = (0.0, 0.3)  # rad, personal offset of the initial aim
    s.preferred_speed = (1.4, 0.2)  # m/s, initial strike speed
    s.miss = (0.05, 0.5)  # probability of missing the interception (constant: strategy theory)
    # reading the instruction picture: 0 plays the drawn family from one's own contact point,
    # 1 copies the drawn arrow's direction (sim.analytic.picture_angle); a mix in between
    s.copying = (0.5, 1.0)
    s.reading_noise = (0.03, 0.5)  # rad, sd of the angle read off the picture, per round
    m = c.learner.motor = ml_collections.ConfigDict()
    m.angle_sd = (0.3, 0.3)  # rad, initial angular sd of the strike at the reference serve speed
    m.angle_sd_floor = (0.06, 0.3)  # rad, the sd it tends to with practice
    m.speed_sd = (0.25, 0.3)  # initial log-sd of the strike speed
    m.speed_sd_floor = (0.1, 0.3)  # the log-sd it tends to with practice
    m.miss = (0.1, 0.5)  # initial probability of missing the interception
    m.practice_rate = (0.4, 0.3)  # exponent of the power law of practice
    m.transfer = (0.3, 0.5)  # fraction of a trial of one family that counts for the others
    m.bias = (0.0, 0.1)  # rad, initial constant aiming error (shrinks with practice)
    m.trust = (0.8, 0.5)  # initial trust in the instruction (probability of following it)
    m.trust_gain = (0.1, 0.5)  # trust += gain * (1 - trust) after a followed instruction succeeds
    m.trust_loss = (0.05, 0.5)  # trust -= loss * trust after it fails
    m.preferred_speed = (1.4, 0.2)  # m/s, strike speed when playing its own way
    m.value_rate = (0.2, 0.5)  # step of its success estimate of a family after trying it
    m.copying = (0.5, 1.0)  # reading the picture: 0 play the drawn family, 1 copy the arrow
    m.reading_noise = (0.03, 0.5)  # rad, sd of the angle read off the picture, per round

    c.fit = ml_collections.ConfigDict()  # learner theories fitted to rounds (teach.fit)
    c.fit.held_out_every = 5  # every n-th round is held out of the fit and scores it (0: none)
    c.fit.steps = 300  # Adam steps per restart
    c.fit.learning_rate = 0.05  # Adam step size, in the population's z units
    c.fit.restarts = 4  # starts per participant (the first at the population median)
    c.fit.particles = 64  # particle-filter states per participant (outcome-only rounds)
    c.fit.directions = 8  # evolution-strategies antithetic pairs per step (outcome-only fits)
    c.fit.sigma = 0.3  # evolution-strategies perturbation, in z units
    # simulated participants per group in the protocol's recovery (x 4 groups); 0 skips it
    c.fit.recovery_per_group = 50

    c.power = ml_collections.ConfigDict()
    c.power.replications = 50  # whole studies simulated for the power table
    c.power.chunk = 25  # replications per compiled call (0: all in one call); memory, not results
    c.power.per_group = (4, 7, 10, 15)  # participants per group to evaluate power at
    c.power.alpha = 0.05  # significance level of every test
    # learner variants of the power and sensitivity sweep: a theory (teach.learner.model's
    # choices), optionally ":" one of its NAMED populations ("strategy:fitted_to_paper")
    c.power.learners = ("strategy", "motor")
    # ZPDES settings swept besides teach.zpdes: (zone_size, window, tau, temperature) each
    c.power.zpdes = ()
    return c


# Named alternatives for whole sub-sections (mjxcoach.config.set_value expands them into these
# dotted overrides): `--set teach.learner.strategy=fitted_to_paper`.
#
# fitted_to_paper: FITTED TO THE PAPER'S OWN ETA^2, so a comparison with the paper made with it
# is no evidence for the model (mjxcoach.teach.compare); it shows what the strategy learner
# needs to reproduce the paper's effect sizes: slower, more serve-specific learning. Found by
# mjxcoach.teach.calibration (grid search over the learning_rate x generalisation medians, loss
# = squared error of the expected eta^2 against the paper's; the module docstring says how);
# `python scripts/fit_to_paper.py --out FILE` reruns it and its check.
# tuple fields of any length (every other tuple keeps its default length: mjxcoach.config)
VARIABLE_LENGTH = ("power.per_group", "power.learners", "power.zpdes",
                   "coach.pointer_types", "coach.participant_id_params")

NAMED = {
    "learner.strategy": {
        "fitted_to_paper": {"learner.strategy.learning_rate": (0.35, 0.5),
                            "learner.strategy.generalisation": (0.14, 0.3)},
    },
}

PRESETS: dict[str, dict] = {
    "quick": {"power.replications": 50, "power.per_group": (4, 7, 10),
              "fit.steps": 60, "fit.restarts": 2, "fit.particles": 32,
              "fit.recovery_per_group": 8,
              "coach.rounds": (2, 4, 8, 4), "coach.rest_between_stages_s": 10.0,
              "coach.rest_in_training_s": 5.0},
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
    rounds = tuple(c.coach.rounds)
    require(len(rounds) == 4 and all(isinstance(n, int) and n >= 0 for n in rounds)
            and min(rounds[1:]) > 0, "teach.coach.rounds", c.coach.rounds,
            "must be 4 integers (practice, trial, training, evaluation), practice >= 0 and "
            "the others > 0")
    require_range(c, p, "coach.rest_between_stages_s", 0.0, None)
    require_range(c, p, "coach.rest_in_training_s", 0.0, None)
    require(isinstance(c.coach.rest_in_training_after, int)
            and -1 <= c.coach.rest_in_training_after < rounds[2],
            "teach.coach.rest_in_training_after", c.coach.rest_in_training_after,
            f"must be an integer in [-1, {rounds[2] - 1}]: training rounds before the rest "
            "(0: half way, -1: none)")
    require_range(c, p, "coach.serve_delay_s", 0.0, 10.0)
    require(isinstance(c.coach.frames_per_control_step, int)
            and c.coach.frames_per_control_step >= 1, "teach.coach.frames_per_control_step",
            c.coach.frames_per_control_step, "must be an integer >= 1")
    for name in ("steps", "restarts", "particles", "directions"):
        value = c.fit[name]
        require(isinstance(value, int) and value >= 1, f"teach.fit.{name}", value,
                "must be an integer >= 1")
    require(isinstance(c.fit.recovery_per_group, int)
            and (c.fit.recovery_per_group == 0 or c.fit.recovery_per_group >= 2),
            "teach.fit.recovery_per_group", c.fit.recovery_per_group,
            "must be 0 (no recovery) or an integer >= 2 (the 2x2 needs 2 per group)")
    require(isinstance(c.fit.held_out_every, int) and c.fit.held_out_every >= 0,
            "teach.fit.held_out_every", c.fit.held_out_every,
            "must be an integer >= 0 (0: no held-out rounds)")
    require_range(c, p, "fit.learning_rate", 1e-6, 10.0)
    require_range(c, p, "fit.sigma", 1e-4, 10.0)
    _validate_coach_entry(c.coach)
    require_range(c, p, "power.alpha", 1e-6, 0.5)
    require(len(c.power.learners) > 0 and all(isinstance(v, str) for v in c.power.learners),
            "teach.power.learners",
            c.power.learners, "must be names like 'strategy', 'motor', 'strategy:fitted_to_paper'")
    for variant in c.power.learners:
        model, _, population = variant.partition(":")
        require(model in THEORIES, "teach.power.learners", c.power.learners,
                f"{variant!r}: the theory must be one of {', '.join(THEORIES)}")
        named = NAMED.get(f"learner.{model}", {})
        require(not population or population in named, "teach.power.learners",
                c.power.learners, f"{variant!r}: the {model} learner's named populations are "
                f"{', '.join(named) or 'none'}")
    for setting in c.power.zpdes:
        require(isinstance(setting, tuple) and len(setting) == 4
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in setting),
                "teach.power.zpdes", c.power.zpdes,
                "must be (zone_size, window, tau, temperature) tuples")
        require(int(setting[1]) % 2 == 0, "teach.power.zpdes", c.power.zpdes,
                f"{setting!r}: the window (second number) must be even (eq. 6)")
    per_group = tuple(c.power.per_group)
    require(len(per_group) > 0 and all(isinstance(n, int) and n >= 2 for n in per_group),
            "teach.power.per_group", c.power.per_group, "must be integers >= 2")
    require_choice(c, p, "learner.model", tuple(THEORIES))
    for theory, fields in THEORIES.items():
        for name, kind in fields.items():
            _require_prior(c.learner[theory][name], f"teach.learner.{theory}.{name}", kind)


def _require_prior(value, field: str, kind: str) -> None:
    value = tuple(value)
    require(len(value) == 2, field, value, "must be (median, spread)")
    centre, spread = value
    require(spread >= 0, field, value, "the spread (second number) must be >= 0")
    if kind == "positive":
        require(centre > 0, field, value, "the median (first number) must be > 0")
    elif kind == "unit":
        require(0 < centre < 1, field, value, "the median (first number) must be in (0, 1)")


POINTER_TYPES = ("mouse", "pen", "touch")
URL_PARAMETER = re.compile(r"[A-Za-z0-9_.-]{1,64}")
COMPLETION_CODE = re.compile(r"[A-Za-z0-9_-]{1,64}")


def _validate_coach_entry(c) -> None:
    """The entry and exit keys of teach.coach."""
    f = "teach.coach."
    name = c.consent_file
    require(isinstance(name, str) and (name == "" or (
        "/" not in name and "\\" not in name and name not in (".", ".."))),
        f + "consent_file", name, "must be a file name in the study folder (no folders) or "
        "'' for the generic text")
    for key in ("comprehension", "fullscreen", "open_enrolment"):
        require(isinstance(c[key], bool), f + key, c[key], "must be True or False")
    require(isinstance(c.min_refresh_hz, int | float) and not isinstance(c.min_refresh_hz, bool)
            and 0 <= c.min_refresh_hz <= 500, f + "min_refresh_hz", c.min_refresh_hz,
            "must be a number of frames per second in [0, 500] (0: record only)")
    kinds = tuple(c.pointer_types)
    require(len(kinds) > 0 and all(k in POINTER_TYPES for k in kinds), f + "pointer_types",
            kinds, f"must be a non-empty tuple of {', '.join(POINTER_TYPES)}")
    params = tuple(c.participant_id_params)
    require(all(isinstance(v, str) and URL_PARAMETER.fullmatch(v) for v in params),
            f + "participant_id_params", params, "must be URL parameter names (letters, "
            "digits, '_', '.', '-'), e.g. ('PROLIFIC_PID',)")
    require(not c.open_enrolment or params, f + "participant_id_params", params,
            "must name at least one URL parameter when teach.coach.open_enrolment is True")
    code = c.completion_code
    require(isinstance(code, str) and (code == "" or COMPLETION_CODE.fullmatch(code)),
            f + "completion_code", code, "must be '' (a random code per participant) or 1-64 "
            "letters, digits, '_' or '-'")
    url = c.completion_url
    require(isinstance(url, str) and (url == "" or re.fullmatch(r"https?://[^\s<>\"']+", url)),
            f + "completion_url", url, "must be '' or an http(s):// address without spaces "
            "or quotes ('{code}' in it is replaced by the completion code)")
