"""Config of the `rl` section (the expert): constraints, ATACOM, networks, PPO, evaluation.

Sizes (``num_envs``, ``rollout_length``, ``num_minibatches``, ``hidden_sizes``, ...) fix shapes and
loop lengths; coefficients (``learning_rate``, ``gamma``, ``clip_eps``, ``atacom.gain``, ...)
are passed to the compiled program as arrays.
"""

from __future__ import annotations

import ml_collections

from mjxcoach.config import require, require_choice, require_positive, require_range
from mjxcoach.sim.config import AIMS, SPAWNS


def default_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()

    # c(q, qd) <= 0 for the 3-DoF arm (mjxcoach.rl.constraints).
    c.constraints = ml_collections.ConfigDict()
    c.constraints.joint_margin = 0.05  # rad kept from each joint position limit
    c.constraints.table_margin = 0.02  # m kept between the mallet edge and the rims / max-x line
    c.constraints.max_x = 0.0  # m: the mallet edge stays behind this line (0 = the centre line)
    c.constraints.max_mallet_speed = 3.0  # m/s: human-like bound on the mallet speed
    c.constraints.velocity_margin = 0.05  # commands use (1 - this) of the velocity limits
    c.constraints.tolerance = 0.01  # violation (rad, m or m/s) still counted as "no violation"

    # Velocity-level ATACOM (mjxcoach.rl.atacom).
    c.atacom = ml_collections.ConfigDict()
    c.atacom.enabled = True  # False: the policy commands joint velocities directly (no constraints)
    c.atacom.slack_beta = 10.0  # sharpness of the softplus slack alpha(mu) = softplus(beta mu)/beta
    c.atacom.gain = 25.0  # K_c (1/s): pull back onto the manifold c(q) + alpha(mu) = 0
    c.atacom.min_slope = 1e-3  # d_min: floor of alpha'(mu) in J_c (keeps it full rank)
    c.atacom.damping = 1e-4  # damping of the pseudo-inverse and the null-space projector
    c.atacom.action_scale = 2.0  # u in [-1, 1]^3 is multiplied by this before the projection

    # Policy and value networks (mjxcoach.rl.networks).
    c.network = ml_collections.ConfigDict()
    c.network.policy_hidden = (64, 64)  # hidden layer widths of the policy MLP
    c.network.value_hidden = (64, 64)  # hidden layer widths of the value MLP
    c.network.activation = "tanh"  # tanh | relu | elu | swish
    c.network.init_log_std = -0.5  # initial log standard deviation of the Gaussian policy

    # PPO (mjxcoach.rl.ppo).
    c.ppo = ml_collections.ConfigDict()
    c.ppo.num_envs = 16  # envs stepped in parallel
    c.ppo.rollout_length = 32  # env steps per env per update
    # env steps one pre-drawn restart state (a new serve) serves (ppo.AutoResetEnv): 1 draws one
    # every step (exact, a reset per step); more saves resets, and an env that ends two episodes
    # within that many steps starts both from the same serve (metric reset_reuse)
    c.ppo.reset_every = 1
    c.ppo.total_env_steps = 16 * 32 * 40  # training budget in env steps (all envs together)
    c.ppo.updates_per_chunk = 10  # one jitted call, one checkpoint, one metrics line
    c.ppo.num_epochs = 4  # passes over each rollout batch
    c.ppo.num_minibatches = 4  # minibatches per epoch
    c.ppo.learning_rate = 3e-4  # Adam step size
    c.ppo.anneal_lr = True  # decay the learning rate linearly to 0
    c.ppo.gamma = 0.99  # discount factor
    c.ppo.gae_lambda = 0.95  # lambda of generalised advantage estimation
    c.ppo.clip_eps = 0.2  # clip range of the probability ratio
    c.ppo.vf_coef = 0.5  # weight of the value loss
    c.ppo.ent_coef = 0.0  # weight of the entropy bonus
    c.ppo.max_grad_norm = 0.5  # global gradient-norm clip
    c.ppo.normalize_advantages = True  # standardise advantages per minibatch
    c.ppo.reward_scale = 0.1  # rewards are multiplied by this before the update
    # seeds trained side by side by vmap (per aim of rl.population.aims); the one with the best
    # mean success rate over its last 5 metrics lines is evaluated and saved
    # (rl.population.best_members)
    c.ppo.num_seeds = 1

    # The expert population (the paper: "for each policy trained using ATACOM"): one expert per
    # shot family in `aims` (sim.reward.aim's values: "any", "direct", "bank_left",
    # "bank_right"), x ppo.num_seeds seeds, all trained in one vmapped program; each trains on
    # rounds spawned as `spawn` says (sim.serve.spawn's values; the paper's Fig. 5 spawns the
    # puck anywhere on the opposite half) and is evaluated on the paper's serves.
    c.population = ml_collections.ConfigDict()
    # shot families to train an expert for (any | direct | bank_left | bank_right)
    c.population.aims = ("any",)
    c.population.spawn = "fixed"  # where training rounds start (sim.serve.spawn's values)

    # Final evaluation on held-out serves (mjxcoach.rl.evaluate).
    c.eval = ml_collections.ConfigDict()
    c.eval.num_serves = 64  # held-out serves of the final evaluation
    c.eval.seed = 12345  # held-out: never used for training serves
    c.eval.gif_frames = 60  # frames of the evaluation rollout GIF
    # During training, every member on the same held-out serves after every this many chunks
    # (and after the last): the held-out success curve (heldout.jsonl,
    # figures/heldout_curve.png), the evidence for the PPO budget; 0: the final evaluation only.
    # It runs the final evaluation's compiled program (one call per seed), so it adds no compile.
    c.eval.every_chunks = 0
    # The curve's serves: validation serves of the same distribution drawn with this seed, not
    # the final evaluation's (rl.eval.seed), so a budget read off the curve is chosen on other
    # serves than the ones that report the experts' success.
    c.eval.curve_seed = 54321
    # Stop training once this many evaluated curve points in a row have, for every family, a
    # member at >= 95 % validation success with no violation (rl.population.SUCCESS_BAR): the
    # budget the validation curve says suffices; the final evaluation then reports the experts
    # on the held-out serves. 0: train the whole ppo.total_env_steps. Needs every_chunks > 0.
    c.eval.stop_after = 0

    # "auto": the quick preset on a machine without a GPU starts from the shipped
    # mjxcoach/checkpoints/experts/ when it exists; "never": always train; "always":
    # --from-checkpoint.
    c.shipped = "auto"
    return c


# tuple fields of any length (every other tuple keeps its default length: mjxcoach.config)
VARIABLE_LENGTH = ("network.policy_hidden", "network.value_hidden", "population.aims")

PRESETS: dict[str, dict] = {
    # CPU, a few minutes, need not be good.
    "quick": {"ppo.num_envs": 16, "ppo.rollout_length": 32, "ppo.total_env_steps": 16 * 32 * 20,
              "ppo.updates_per_chunk": 5, "eval.num_serves": 16, "eval.gif_frames": 40},
    # The shipped expert: one GPU, <= 10 minutes.
    "paper": {"population.aims": ("direct", "bank_left", "bank_right"),
              "population.spawn": "opposite_half", "ppo.num_seeds": 2,
              "ppo.num_envs": 4096, "ppo.rollout_length": 32, "ppo.reset_every": 32,
              "ppo.total_env_steps": 4096 * 32 * 450, "ppo.updates_per_chunk": 25,
              "ppo.num_minibatches": 16, "ppo.num_epochs": 4, "ppo.learning_rate": 3e-4,
              "network.policy_hidden": (128, 128), "network.value_hidden": (256, 256),
              "eval.num_serves": 1000, "eval.every_chunks": 1, "eval.stop_after": 2},
    # GPU scale.
    "full": {"population.aims": ("direct", "bank_left", "bank_right"),
             "population.spawn": "opposite_half", "ppo.num_seeds": 2,
             "ppo.num_envs": 8192, "ppo.rollout_length": 32, "ppo.reset_every": 32,
             "ppo.total_env_steps": 8192 * 32 * 600, "ppo.updates_per_chunk": 50,
             "ppo.num_minibatches": 32, "ppo.num_epochs": 4,
             "network.policy_hidden": (256, 256), "network.value_hidden": (256, 256),
             "eval.num_serves": 4096},
}


def schedule(c: ml_collections.ConfigDict) -> tuple[int, int, int]:
    """(num_updates, updates_per_chunk, num_chunks) of the `rl` section ``c``.

    total_env_steps is rounded down to whole updates, then to whole chunks (at least one).
    """
    total = max(1, c.ppo.total_env_steps // (c.ppo.num_envs * c.ppo.rollout_length))
    per_chunk = min(int(c.ppo.updates_per_chunk), total)
    chunks = total // per_chunk
    return chunks * per_chunk, per_chunk, chunks


def validate(c: ml_collections.ConfigDict) -> None:
    p = "rl"
    require_positive(
        c, p, "constraints.max_mallet_speed", "atacom.slack_beta", "atacom.gain",
        "atacom.damping", "atacom.action_scale", "atacom.min_slope", "ppo.num_envs",
        "ppo.rollout_length", "ppo.reset_every",
        "ppo.total_env_steps", "ppo.updates_per_chunk", "ppo.num_epochs", "ppo.num_minibatches",
        "ppo.learning_rate", "ppo.max_grad_norm", "ppo.reward_scale", "ppo.num_seeds",
        "eval.num_serves", "eval.gif_frames",
    )
    require_choice(c, p, "shipped", ("auto", "never", "always"))
    aims = c.population.aims
    require(isinstance(aims, tuple) and len(aims) >= 1 and all(a in AIMS for a in aims)
            and len(set(aims)) == len(aims), "rl.population.aims", aims,
            f"must be a non-empty tuple of distinct values from {', '.join(AIMS)}")
    require_choice(c, p, "population.spawn", SPAWNS)
    require(isinstance(c.eval.every_chunks, int) and c.eval.every_chunks >= 0,
            "rl.eval.every_chunks", c.eval.every_chunks,
            "must be an integer >= 0 (0: no held-out evaluation during training)")
    require(isinstance(c.eval.stop_after, int) and c.eval.stop_after >= 0
            and (c.eval.stop_after == 0 or c.eval.every_chunks > 0), "rl.eval.stop_after",
            c.eval.stop_after, "must be an integer >= 0, and 0 unless rl.eval.every_chunks > 0 "
            "(the stop reads the validation curve)")
    require(isinstance(c.eval.curve_seed, int) and c.eval.curve_seed != c.eval.seed,
            "rl.eval.curve_seed", c.eval.curve_seed,
            f"must be an integer other than rl.eval.seed = {c.eval.seed} (the curve's "
            "validation serves are not the final evaluation's)")
    require_range(c, p, "constraints.joint_margin", 0.0, None)
    require_range(c, p, "constraints.table_margin", 0.0, None)
    require_range(c, p, "constraints.tolerance", 0.0, None)
    require_range(c, p, "constraints.velocity_margin", 0.0, 0.5)
    require_range(c, p, "ppo.gamma", 0.0, 1.0)
    require_range(c, p, "ppo.gae_lambda", 0.0, 1.0)
    require_range(c, p, "ppo.clip_eps", 0.0, 1.0)
    require_range(c, p, "ppo.vf_coef", 0.0, None)
    require_range(c, p, "ppo.ent_coef", 0.0, None)
    require(c.network.activation in ("tanh", "relu", "elu", "swish"), "rl.network.activation",
            c.network.activation, "must be one of tanh, relu, elu, swish")
    for name in ("policy_hidden", "value_hidden"):
        sizes = c.network[name]
        require(len(sizes) >= 1 and all(int(s) > 0 for s in sizes), f"rl.network.{name}", sizes,
                "must be a non-empty tuple of positive layer sizes")
    require(c.ppo.rollout_length % c.ppo.reset_every == 0, "rl.ppo.reset_every",
            c.ppo.reset_every, f"must divide rl.ppo.rollout_length = {c.ppo.rollout_length}")
    batch = c.ppo.num_envs * c.ppo.rollout_length
    require(batch % c.ppo.num_minibatches == 0, "rl.ppo.num_minibatches", c.ppo.num_minibatches,
            f"must divide rl.ppo.num_envs * rl.ppo.rollout_length = {batch}")
    require(c.ppo.total_env_steps >= batch, "rl.ppo.total_env_steps", c.ppo.total_env_steps,
            f"must be >= one update (rl.ppo.num_envs * rl.ppo.rollout_length = {batch})")
