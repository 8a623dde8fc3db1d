"""A sweep over simulated cohorts: how well the direct and indirect approaches recover a known
teacher, as a distribution over cohorts rather than one draw.

Per cohort (one key): simulate a cohort with the fixed-frequency robot and the configured teacher
(``triad``), then the evaluation of :func:`mjxcoach.imitation.evaluate.evaluate` restricted to its
jittable core: direct LOCO (ridge ``direct.ridge``), indirect LOCO, Table II's sequential group
selection, and Table I for both models and for the simulator's ground-truth policy (the ceiling),
all against the target ``evaluate.target``.
The indirect LOCO plans with the configured settings (``indirect.transition_prior``,
``action_cost``, ``gamma``), not a cross-validated choice. The key splits exactly as ``evaluate``
splits it, so with ``indirect.planning = fixed`` one cohort of the sweep equals
``evaluate(imitation, simulate_cohort(imitation, k_sim), k_eval)`` to float rounding (the sweep
pads its sessions to the longest allowed, not to a multiple of 60 s: the same sessions, less
padding to compute over).

The cohort axis runs ``lax.map`` in vmapped batches of ``cohort_batch`` on each device (padded to a
whole number of batches, so the cohort program is traced and compiled once), and is
split over a 1-D mesh of ``devices`` devices with ``jax.shard_map``: each device runs the same
per-device program on its slice of the keys (no communication), so one device is the same code.
(GSPMD, i.e. ``jit`` with a sharded cohort axis, would have to partition the ``lax.map`` scan
over that axis; ``shard_map`` compiles the single-device program once.)
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec

from mjxcoach import sharding as sharding_lib
from mjxcoach.imitation import evaluate as evaluate_lib
from mjxcoach.imitation import features as features_lib
from mjxcoach.imitation import logistic, planning, triad
from mjxcoach.io.rundir import json_safe

FIELD = "imitation.sweep.num_cohorts"


class SweepMetrics(NamedTuple):
    """One cohort's results ([K, 5] each once swept over K cohorts); columns in ACTIONS order."""

    table1_direct: jax.Array  # LOCO correlation of the direct model (Table I)
    table1_indirect: jax.Array  # LOCO correlation of the indirect model (Table I)
    table1_truth: jax.Array  # the ground-truth teaching policy's own correlation (the ceiling)
    table2_first: jax.Array  # first feature group per action (Table II), features.GROUP_LABELS
    table2_second: jax.Array  # second feature group per action


def make_cohort_eval(imitation):
    """``one(key) -> SweepMetrics`` for one simulated cohort (pure; ``imitation`` is the
    imitation section). Shapes and loop lengths are fixed here."""
    d, ind, ev = imitation.direct, imitation.indirect, imitation.evaluate
    C = int(imitation.cohort.num_children)
    S = int(d.num_scales)
    bs = int(ev.batch_size)
    sigma = evaluate_lib.config_sigma(ev)
    # padded to the longest session allowed, not to a multiple of 60 s: the same sessions
    simulate = triad.make_simulate(imitation, triad.fixed_frequency_robot(), tight=True)
    # the held-out folds alone: the sweep scores no deployable (all-children) model
    direct = evaluate_lib._direct_loco_fn(C, logistic.Solver.from_config(d), bs, full=False)
    indirect = evaluate_lib._indirect_loco_fn(C, evaluate_lib.IndirectSpec.from_config(ind), bs,
                                              full=False)
    select = evaluate_lib._selection_fn(C, S, int(ev.selection_newton_iters), bs, sigma)
    period = jnp.float32(imitation.robot.reminder_period_s)
    ridge = jnp.asarray([d.ridge], jnp.float32)
    plan = planning.Planning.from_config(ind)
    selection_ridge = jnp.float32(ev.selection_ridge)

    def one(key):
        k_sim, k_eval = jax.random.split(key)
        s, truth = simulate(k_sim, period)
        feats = features_lib.session_features(s, S, d.kernel)
        target = evaluate_lib.target_action(s, ev.target)
        p_dir, _, _ = direct(feats, target, s.mask, s.child, ridge)
        k_ind, _ = jax.random.split(k_eval)  # as evaluate.evaluate splits its key
        p_ind, _, _, _ = indirect(k_ind, s.observations, s.action, s.teacher_action, s.mask,
                                  s.child, plan)
        first, second, _ = select(feats, target, s.mask, s.child, selection_ridge)
        t1 = lambda p: evaluate_lib.table1_jax(p, target, s.mask, sigma)
        oracle = evaluate_lib.truth_probs(truth, ev.target)
        return SweepMetrics(t1(p_dir[0]), t1(p_ind), t1(oracle), first, second)

    return one


def check_num_cohorts(num_cohorts: int, devices: int | None = None, field: str = FIELD):
    """The mesh of ``devices`` devices, after checking that ``num_cohorts`` splits evenly over
    it (the error names ``field``); cheap, so a stage can fail before its long work."""
    mesh = sharding_lib.make_mesh(devices)
    sharding_lib.check_divisible(int(num_cohorts), mesh, field)
    return mesh


def make_sweep(imitation, num_cohorts: int, cohort_batch: int = 10, devices: int | None = None,
               field: str = FIELD):
    """``sweep(keys [num_cohorts]) -> SweepMetrics [num_cohorts, 5]``, the cohort axis split
    over ``devices`` devices (default all visible; ``num_cohorts`` must be a multiple of them,
    the error names ``field``). On each device ``lax.map`` runs its cohorts in vmapped batches
    of ``cohort_batch`` (0 = all at once; capped at the cohorts per device; a last partial batch
    is padded with repeats of the first cohort, whose results are dropped).
    ``sweep.compile(keys)`` compiles without running and returns the compiled sweep."""
    mesh = check_num_cohorts(num_cohorts, devices, field)
    local = int(num_cohorts) // mesh.devices.size
    batch = local if cohort_batch <= 0 else min(int(cohort_batch), local)
    one = make_cohort_eval(imitation)

    def per_device(keys):
        return sharding_lib.padded_map(one, keys, batch)

    spec = PartitionSpec(sharding_lib.AXIS)
    split = sharding_lib.batch_sharding(mesh)
    # no collectives in the body, so nothing for the varying-axis check to protect; it would
    # only ask every scan carry initialised from constants (the simulator's, EM's) to be pcast
    body = jax.shard_map(per_device, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)
    sharded = jax.jit(body, in_shardings=split, out_shardings=split)

    def place(keys):
        if keys.shape != (num_cohorts,):
            raise ValueError(f"sweep built for {num_cohorts} keys, got shape {keys.shape}")
        return sharding_lib.shard_batch(keys, mesh)

    def sweep(keys):
        return sharded(place(keys))

    def compile_sweep(keys):
        """Compile ahead of time, without running: a function of keys like ``sweep``."""
        executable = sharded.lower(place(keys)).compile()
        return lambda keys: executable(place(keys))

    sweep.compile = compile_sweep
    return sweep


def run_sweep(imitation, num_cohorts: int, key, devices: int | None = None,
              cohort_batch: int = 10, field: str = FIELD) -> SweepMetrics:
    """``num_cohorts`` simulated cohorts from ``key`` (split into one key per cohort) -> numpy
    SweepMetrics [num_cohorts, 5]."""
    sweep = make_sweep(imitation, num_cohorts, cohort_batch, devices, field)
    out = sweep(jax.random.split(key, num_cohorts))
    return SweepMetrics(*(np.asarray(x) for x in jax.device_get(out)))


def summarize(metrics: SweepMetrics) -> dict:
    """Mean and standard deviation over cohorts of each Table I column, and per action how often
    the most frequent first group of Table II was chosen."""
    out = {}
    for name in ("table1_direct", "table1_indirect", "table1_truth"):
        x = np.asarray(getattr(metrics, name), np.float64)
        with warnings.catch_warnings():  # an action no cohort coded: NaN (JSON null), no warning
            warnings.simplefilter("ignore", RuntimeWarning)
            avg = np.nanmean(x, 1)
            out[name] = json_safe({"mean": np.nanmean(x, 0), "std": np.nanstd(x, 0),
                                   "average_mean": np.nanmean(avg),
                                   "average_std": np.nanstd(avg)})
    first = np.asarray(metrics.table2_first)  # -1: no group chosen (the action never coded)
    modes = [np.bincount(col[col >= 0], minlength=features_lib.NUM_CHANNELS) for col in first.T]
    out["table2_first_mode"] = [int(m.argmax()) if m.sum() else -1 for m in modes]
    out["table2_first_mode_share"] = [float(m.max() / len(first)) for m in modes]
    out["num_cohorts"] = int(first.shape[0])
    return out
