"""Teaching-study throughput: simulated participant-rounds per second.

Side by side in one run:

* **analytic** - ``mjxcoach.teach.study.make_study`` (analytic round model), ``jax.vmap`` over R
  replications of the 28-participant study (5,180 rounds each), one jit-compiled call per R;
* **mjx** - the same study with MJX rounds (``mjxcoach.teach.mjx_rounds``: the hand mallet in
  ``AirHockeyEnv`` strikes the puck), R replications, for each ``--mjx-lookahead`` L
  (``teach.rounds.lookahead``: L rounds per call of the round model, every outcome branch
  played at once; the same outcomes, L times fewer sequential MJX rollouts);
* **numpy** - a plain NumPy + Python-loop implementation of the same protocol, ZPDES teacher,
  learner and analytic round model (written here, for this comparison), one participant-round at
  a time;
* **power** - ``mjxcoach.teach.power.make_sweep``: R replications of the 28-participant study
  for every learner theory (``teach.power.learners``) in one compiled function, ``--power-chunk``
  replications per call, reduced to each participant's improvement and skills mastered (what
  the power and sensitivity tables need); the time of all R, after compilation;
* **agreement** - how often the analytic and MJX round models give the same outcome on
  learner-like rounds: ``--agreement`` rounds of a simulated study per learner theory
  (``mjx_rounds.learner_rounds``), and as many random ones (``mjx_rounds.sample_rounds``).

Times are after compilation (best of ``--repeats``); compile times are reported separately.
The 1,000-replication figure is the time of the analytic call with R = 1000.

    python benchmarks/study_throughput.py                  # table
    python benchmarks/study_throughput.py --json           # + JSON lines
    python benchmarks/study_throughput.py --replications 1 10 --skip-mjx --agreement 0   # CPU
    python benchmarks/study_throughput.py --replications 1 --mjx-replications 0 --agreement 256
        # CPU: the analytic-vs-MJX agreement without a whole MJX study
    python benchmarks/study_throughput.py --replications 1 --skip-mjx --power 100000
        # the power sweep: 100,000 replications x both learner theories
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from suite import write_rows  # noqa: E402  (beside this script)

from mjxcoach.config import get_config  # noqa: E402
from mjxcoach.sim import analytic  # noqa: E402
from mjxcoach.skills.library import synthetic_library  # noqa: E402
from mjxcoach.teach import curricula, learners, power, study  # noqa: E402
from mjxcoach.teach.config import STRATEGY_FIELDS  # noqa: E402

# ---------------------------------------------------------------- NumPy + Python-loop reference


class NumpyStudy:
    """The study of ``mjxcoach.teach.study`` one round at a time in NumPy/Python (same model)."""

    def __init__(self, config, library, seed=0):
        self.c = config
        self.spec = analytic.table_spec(config.sim, config.teach.rounds.max_bounces)
        self.serves = curricula.serve_range(config.sim)
        self.num_bins = int(config.sim.serve.num_bins)
        self.bins = curricula.partition_bins(self.serves, self.num_bins)
        self.skill_serve = np.asarray(library.s0)[:, 2:4]
        self.skill_s_h = np.asarray(library.s_h)
        self.num_skills = len(self.skill_serve)
        self.rng = np.random.default_rng(seed)
        g = (np.arange(config.teach.learner.kernel_grid) + 0.5) / config.teach.learner.kernel_grid
        self.centres = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
        (lo, hi), (ylo, yhi) = self.serves
        cs = np.stack([-(lo + (hi - lo) * self.centres[:, 0]),
                       ylo + (yhi - ylo) * self.centres[:, 1]], -1)
        self.ref_speed = float(np.mean(np.linalg.norm(cs, axis=-1)))
        self.ideal, self.aim_back, self.naive_bank = [], [], []
        for s in cs:
            pos, vel, _ = self.serve_to_hit(s)
            self.ideal.append(self.strategy_angles(pos))
            self.aim_back.append(math.atan2(-vel[1], -vel[0]))
            e = self.spec.restitution
            self.naive_bank.append([self.bank_angle(pos, 1, 1.0), self.bank_angle(pos, -1, 1.0)])
            assert e > 0
        self.ideal, self.aim_back = np.array(self.ideal), np.array(self.aim_back)
        self.naive_bank = np.array(self.naive_bank)

    # analytic round model -------------------------------------------------------------------
    def fly(self, p, v, sigma):
        x, y, vx, vy = p[0], p[1], v[0], v[1]
        remaining = sigma
        for _ in range(self.spec.max_bounces):
            wall = self.spec.wall_y if vy >= 0 else -self.spec.wall_y
            to_wall = math.inf if vy == 0 else max((wall - y) / vy, 0.0)
            if to_wall < remaining:
                x, y, vy, remaining = x + vx * to_wall, wall, -self.spec.restitution * vy, (
                    remaining - to_wall)
            else:
                x, y, remaining = x + vx * remaining, y + vy * remaining, 0.0
        return (x, min(max(y, -self.spec.wall_y), self.spec.wall_y)), (vx, vy)

    def sigma_to_time(self, sigma):
        k = self.spec.damping
        if k == 0:
            return sigma
        return -math.log(1 - k * sigma) / k if k * sigma < 1 else math.inf

    def serve_to_hit(self, serve):
        sigma = (self.spec.hit_x - self.spec.serve_x) / serve[0]
        pos, vel = self.fly((self.spec.serve_x, 0.0), serve, sigma)
        t = self.sigma_to_time(sigma)
        d = math.exp(-self.spec.damping * t)
        return pos, (vel[0] * d, vel[1] * d), t

    @staticmethod
    def _entry(y, vy, lo, hi):
        if lo <= y <= hi:
            return 0.0
        border = hi if y > hi else lo
        t = math.inf if vy == 0 else (border - y) / vy
        return t if t >= 0 else math.inf

    def strike_outcome(self, pos, t_hit, strike):
        s = self.spec
        vx = strike[0]
        if vx <= 0:
            return False
        x_lo, x_hi = s.goal_lo[0], min(s.goal_hi[0], s.end_x)
        sigma_in = max((x_lo - pos[0]) / vx, 0.0)
        length_in = (x_hi - max(pos[0], x_lo)) / vx
        p_in, v_in = self.fly(pos, strike, sigma_in)
        enter = self._entry(p_in[1], v_in[1], s.goal_lo[1], s.goal_hi[1])
        if enter <= length_in:
            sigma = sigma_in + enter
        else:
            y_wall = p_in[1] + v_in[1] * length_in
            back = self._entry(y_wall, v_in[1], s.goal_lo[1], s.goal_hi[1])
            ok = (s.goal_hi[0] >= s.end_x and back <= (x_hi - x_lo) / (s.restitution * vx)
                  and abs(y_wall) <= s.wall_y)
            sigma = sigma_in + length_in + back if ok else math.inf
        return t_hit + self.sigma_to_time(sigma) <= s.time_limit

    def direct_angle(self, pos):
        s = self.spec
        gx = 0.5 * (s.goal_lo[0] + min(s.goal_hi[0], s.end_x))
        return math.atan2(0.5 * (s.goal_lo[1] + s.goal_hi[1]) - pos[1], gx - pos[0])

    def bank_angle(self, pos, side, restitution=None):
        s = self.spec
        e = s.restitution if restitution is None else restitution
        gx = 0.5 * (s.goal_lo[0] + min(s.goal_hi[0], s.end_x))
        gy = 0.5 * (s.goal_lo[1] + s.goal_hi[1])
        run_y = (s.wall_y - side * pos[1]) + (s.wall_y - side * gy) / e
        return side * math.atan2(run_y, gx - pos[0])

    def strategy_angles(self, pos):
        return np.array([self.direct_angle(pos), self.bank_angle(pos, 1), self.bank_angle(pos, -1)])

    # teacher ---------------------------------------------------------------------------------
    def zpdes_init(self, num_valid):
        z = self.c.teach.zpdes
        depth = max(z.window, z.tau)
        order = list(self.rng.permutation(num_valid)[:z.zone_size])
        return {"tries": np.zeros(num_valid, int), "hist": np.zeros((num_valid, depth)),
                "r": np.zeros(num_valid), "omega": set(range(num_valid)), "zone": order}

    def zpdes_select(self, st):
        if not st["zone"]:
            return -1
        logits = st["r"][st["zone"]] / self.c.teach.zpdes.temperature
        p = np.exp(logits - logits.max())
        return st["zone"][self.rng.choice(len(p), p=p / p.sum())]

    def zpdes_update(self, st, arm, c):
        z = self.c.teach.zpdes
        st["tries"][arm] += 1
        st["hist"][arm] = np.append(st["hist"][arm][1:], c)
        recent = st["hist"][arm][-z.window:]
        half = z.window // 2
        st["r"][arm] = 2.0 / z.window * (recent[half:].sum() - recent[:half].sum())  # eq. 6
        if st["tries"][arm] > z.tau and st["hist"][arm][-z.tau:].sum() == z.tau:
            st["omega"].discard(arm)
            outside = sorted(st["omega"] - set(st["zone"]))
            i = st["zone"].index(arm)
            if outside:
                st["zone"][i] = outside[self.rng.integers(len(outside))]
            else:
                st["zone"].pop(i)

    # learner -----------------------------------------------------------------------------------
    def sample_params(self, n):
        out = []
        pop = self.c.teach.learner.strategy
        draws = {name: self.rng.standard_normal(n) for name in STRATEGY_FIELDS}
        for i in range(n):
            p = {}
            for name, kind in STRATEGY_FIELDS.items():
                m, s = pop[name]
                z = draws[name][i]
                if kind == "positive":
                    p[name] = m * math.exp(s * z)
                elif kind == "unit":
                    p[name] = 1 / (1 + math.exp(-(math.log(m / (1 - m)) + s * z)))
                else:
                    p[name] = m + s * z
            out.append(p)
        return out

    def learner_init(self, p):
        direct = p["naivety"] * (self.aim_back - self.ideal[:, 0])
        offset = np.concatenate([direct[:, None], self.naive_bank - self.ideal[:, 1:]], 1)
        pref = np.zeros((len(self.centres), 3))
        pref[:, 0] = learners.DIRECT_PREFERENCE
        return {"p": p, "pref": pref, "offset": offset + p["bias"], "trust": p["trust"],
                "log_speed": np.full(len(self.centres), math.log(p["preferred_speed"])),
                "frust": 0.0, "rounds": 0}

    def kernel(self, st, serve):
        (lo, hi), (ylo, yhi) = self.serves
        u = np.array([(-serve[0] - lo) / (hi - lo), (serve[1] - ylo) / (yhi - ylo)])
        phi = np.exp(-0.5 * ((u - self.centres) ** 2).sum(1) / st["p"]["generalisation"] ** 2)
        return phi, phi / max(phi.sum(), 1e-12)

    def learner_act(self, st, serve, shown, s_h, angles, total):
        p = st["p"]
        _, w = self.kernel(st, serve)
        i_angle = math.atan2(s_h[3], s_h[2])
        i_ls = math.log(max(math.hypot(s_h[2], s_h[3]), 1e-3))
        i_strat = int(np.argmin(np.abs(angles - i_angle)))
        follow = shown and self.rng.random() < st["trust"]
        logits = w @ st["pref"]
        probs = np.exp(logits - logits.max())
        own = self.rng.choice(3, p=probs / probs.sum())
        k = i_strat if follow else own
        angle = angles[k] + w @ st["offset"][:, k]
        log_speed = w @ st["log_speed"]
        pull = st["trust"] if follow else 0.0
        angle += pull * (i_angle - angle)
        log_speed += pull * (i_ls - log_speed)
        fat = 1 + p["fatigue"] * st["rounds"] / total
        motor = p["motor_noise"] * fat * math.hypot(*serve) / self.ref_speed
        explore = p["exploration"] * (1 + 2 * st["frust"]) * (1 - pull)
        angle += math.sqrt(motor**2 + explore**2) * self.rng.standard_normal()
        speed = math.exp(log_speed + p["speed_noise"] * self.rng.standard_normal())
        return min(max(angle, -1.45), 1.45), speed

    def learner_update(self, st, serve, strike, outcome, shown, s_h, angles):
        p = st["p"]
        phi, w = self.kernel(st, serve)
        angle, speed = strike
        i_angle = math.atan2(s_h[3], s_h[2])
        i_ls = math.log(max(math.hypot(s_h[2], s_h[3]), 1e-3))
        i_strat = int(np.argmin(np.abs(angles - i_angle)))
        used = int(np.argmin(np.abs(angles - angle)))
        step = p["learning_rate"] * phi
        copy = p["imitation"] * st["trust"] * float(shown) * phi
        c = float(outcome)
        off_now = w @ st["offset"]
        ls_now = w @ st["log_speed"]
        st["pref"][:, used] += step * (c - (1 - c) * learners.FAILURE_AVERSION)
        st["pref"][:, i_strat] += copy
        st["offset"][:, used] += step * c * ((angle - angles[used]) - off_now[used])
        st["offset"][:, i_strat] += copy * ((i_angle - angles[i_strat]) - off_now[i_strat])
        st["log_speed"] += step * c * (math.log(speed) - ls_now) + copy * (i_ls - ls_now)
        if shown:
            st["trust"] += (c * p["trust_gain"] * (1 - st["trust"])
                            - (1 - c) * p["trust_loss"] * st["trust"])
        st["frust"] = 0.5 * st["frust"] if c else st["frust"] + p["frustration"] * (
            1 - st["frust"])
        st["rounds"] += 1

    # protocol ------------------------------------------------------------------------------------
    def random_serve(self):
        (lo, hi), (ylo, yhi) = self.serves
        return (-(lo + (hi - lo) * self.rng.random()), ylo + (yhi - ylo) * self.rng.random())

    def run(self, protocol: study.Protocol):
        stages = protocol.stages()
        total = protocol.num_rounds
        params = self.sample_params(protocol.num_participants)
        outcomes = np.zeros((protocol.num_participants, total), bool)
        for i, group in enumerate(protocol.groups()):
            decomposition, bandit = group >= 2, group % 2 == 1
            teacher = self.zpdes_init(self.num_skills if decomposition else self.num_bins)
            st = self.learner_init(params[i])
            for t, stage in enumerate(stages):
                shown, s_h, arm = False, np.zeros(4), -1
                if stage == 2:
                    if bandit:
                        arm = self.zpdes_select(teacher)
                        if arm < 0:
                            continue  # Omega empty: training ends
                    elif decomposition:
                        arm = int(self.rng.integers(self.num_skills))
                if arm >= 0:
                    serve = tuple(self.skill_serve[arm] if decomposition else self.bins[arm])
                    shown = bool(decomposition)
                    s_h = self.skill_s_h[arm] if decomposition else s_h
                else:
                    serve = self.random_serve()
                pos, _, t_hit = self.serve_to_hit(serve)
                angles = self.strategy_angles(pos)
                strike = self.learner_act(st, serve, shown, s_h, angles, total)
                v = (strike[1] * math.cos(strike[0]), strike[1] * math.sin(strike[0]))
                outcome = self.strike_outcome(pos, t_hit, v)
                self.learner_update(st, serve, strike, outcome, shown, s_h, angles)
                if bandit and arm >= 0:
                    self.zpdes_update(teacher, arm, float(outcome))
                outcomes[i, t] = outcome
        return outcomes


# ------------------------------------------------------------------------------------ timing


def _bench(simulate, replications, repeats):
    """(compile s, best run s, logs) of ``jax.vmap(simulate)`` over ``replications`` keys."""
    keys = jax.random.split(jax.random.PRNGKey(0), replications)
    t0 = time.perf_counter()
    compiled = jax.jit(jax.vmap(simulate)).lower(keys).compile()
    compile_s = time.perf_counter() - t0
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        logs = jax.block_until_ready(compiled(keys))
        best = min(best, time.perf_counter() - t0)
    return compile_s, best, logs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--replications", type=int, nargs="+", default=[1, 10, 100, 1000])
    ap.add_argument("--mjx-replications", type=int, nargs="+", default=[1],
                    help="studies with MJX rounds (0: none, only the --agreement rounds)")
    ap.add_argument("--mjx-lookahead", type=int, nargs="+", default=[1, 4],
                    help="teach.rounds.lookahead values for the MJX studies (rounds per call of "
                         "the round model; the logs are the same for each)")
    ap.add_argument("--skip-mjx", action="store_true")
    ap.add_argument("--numpy-studies", type=int, default=1, help="studies for the NumPy loop")
    ap.add_argument("--agreement", type=int, default=1024, help="rounds (0: skip)")
    ap.add_argument("--power", type=int, default=0,
                    help="replications of the power sweep (0: skip)")
    ap.add_argument("--power-chunk", type=int, default=20000, help="replications per call")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true", help="also print JSON lines")
    ap.add_argument("--out", default=None, help="write all rows as JSON to this file")
    args = ap.parse_args(argv)

    config = get_config("quick")
    library = synthetic_library(config.sim, config.teach.library.num_synthetic,
                                jax.random.PRNGKey(1))
    protocol = study.protocol_from_config(config.teach)
    rounds_per_study = protocol.num_participants * protocol.num_rounds
    device = jax.devices()[0]
    rows = []

    def record(**row):
        row.update(device=device.device_kind, platform=device.platform)
        rows.append(row)
        if args.json:
            print(json.dumps(row), flush=True)
        if args.out:  # after each row, so a run stopped at its limit keeps the finished ones
            write_rows(args.out, {"date": str(datetime.date.today()),
                                  "device": device.device_kind, "rows": rows})

    sim = study.make_study(config, library, protocol)
    for r in args.replications:
        compile_s, seconds, logs = _bench(sim, r, args.repeats)
        record(model="analytic", replications=r, compile_s=compile_s, seconds=seconds,
               participant_rounds_per_s=r * rounds_per_study / seconds,
               success_rate=float(jnp.mean(logs.outcome)))

    if not args.skip_mjx:
        from mjxcoach.teach import mjx_rounds

        round_fn = mjx_rounds.make_round_fn(config.sim)
        outcomes = {}
        for lookahead in args.mjx_lookahead:
            c = get_config("quick", {"teach.rounds.lookahead": lookahead})
            sim_mjx = study.make_study(c, library, protocol, round_fn)
            for r in (r for r in args.mjx_replications if r > 0):  # 0: the agreement only
                compile_s, seconds, logs = _bench(sim_mjx, r, 1)
                outcomes.setdefault(r, []).append(np.asarray(logs.outcome))
                record(model="mjx", replications=r, lookahead=lookahead, compile_s=compile_s,
                       seconds=seconds, participant_rounds_per_s=r * rounds_per_study / seconds,
                       success_rate=float(jnp.mean(logs.outcome)),
                       # the outcomes of the run's first lookahead; None for the first itself
                       same_outcomes_as_first=(bool(np.array_equal(outcomes[r][0],
                                                                   outcomes[r][-1]))
                                               if len(outcomes[r]) > 1 else None))

    if args.power:
        c = get_config("quick", {"teach.power.replications": args.power,
                                 "teach.power.per_group": (protocol.participants_per_group,)})
        chunk = min(args.power_chunk, args.power)
        sweep, names, _ = power.make_sweep(c, library, protocol.participants_per_group)
        keys = jax.random.split(jax.random.PRNGKey(0), args.power)
        t0 = time.perf_counter()
        compiled = sweep.lower(keys[:chunk]).compile()
        compile_s = time.perf_counter() - t0
        best = math.inf
        for _ in range(max(1, min(args.repeats, 2))):
            t0 = time.perf_counter()
            parts = [jax.device_get(compiled(keys[i:i + chunk])[:2])
                     for i in range(0, args.power - chunk + 1, chunk)]
            best = min(best, time.perf_counter() - t0)
        done = chunk * len(parts)
        improvement, mastered = (np.concatenate([p[j] for p in parts], 2) for j in (0, 1))
        n = protocol.participants_per_group
        table = power.power_table(power.Sweep(tuple(names), ("config",), improvement, mastered,
                                              float(c.teach.power.alpha)), (n,))
        record(model="power", replications=done, learners=list(names), chunk=chunk,
               compile_s=compile_s, seconds=best,
               participant_rounds_per_s=done * len(names) * rounds_per_study / best,
               success_rate=float("nan"),
               mean_improvement={n: float(improvement[i].mean()) for i, n in enumerate(names)},
               # the power it computes: P(p < alpha) per learner and test, n per group
               power={name: {r.measure: float(r.power) for r in table.itertuples()
                             if r.learner == name} for name in names}, per_group=n)

    ref = NumpyStudy(config, library, seed=0)
    t0 = time.perf_counter()
    outcomes = [ref.run(protocol) for _ in range(args.numpy_studies)]
    seconds = time.perf_counter() - t0
    record(model="numpy", replications=args.numpy_studies, compile_s=0.0, seconds=seconds,
           participant_rounds_per_s=args.numpy_studies * rounds_per_study / seconds,
           success_rate=float(np.mean(outcomes)))

    if args.agreement and not args.skip_mjx:
        sources = {"random": mjx_rounds.sample_rounds(jax.random.PRNGKey(7), config.sim,
                                                      args.agreement)}
        for name in learners.THEORIES:
            sources[name] = mjx_rounds.learner_rounds(jax.random.PRNGKey(8), config, library,
                                                      name, args.agreement)
        # one call for every source: one compilation of the MJX rounds
        serve = jnp.concatenate([v[0] for v in sources.values()])
        strike = jnp.concatenate([v[1] for v in sources.values()])
        t0 = time.perf_counter()
        _, analytic, physics = mjx_rounds.agreement(config, serve, strike, round_fn)
        seconds = time.perf_counter() - t0
        for i, name in enumerate(sources):
            a = np.asarray(analytic)[i * args.agreement:(i + 1) * args.agreement]
            m = np.asarray(physics)[i * args.agreement:(i + 1) * args.agreement]
            record(model="agreement", learner=name, rounds=args.agreement,
                   agreement=float(np.mean(a == m)), analytic_success=float(a.mean()),
                   mjx_success=float(m.mean()), seconds=seconds)

    numpy_rate = next(r["participant_rounds_per_s"] for r in rows if r["model"] == "numpy")
    print(f"\nstudy throughput on {device.device_kind} ({device.platform}), "
          f"{datetime.date.today()}; one study = {protocol.num_participants} participants x "
          f"{protocol.num_rounds} rounds = {rounds_per_study} participant-rounds")
    print(f"{'model':<10}{'R':>6}{'compile s':>11}{'run s':>10}{'p-rounds/s':>14}"
          f"{'x numpy':>10}{'success':>9}")
    for r in rows:
        if r["model"] == "agreement":
            continue
        name = r["model"] + (f" L={r['lookahead']}" if "lookahead" in r else "") + (
            f" x{len(r['learners'])}" if "learners" in r else "")
        print(f"{name:<10}{r['replications']:>6}{r['compile_s']:>11.1f}{r['seconds']:>10.3f}"
              f"{r['participant_rounds_per_s']:>14.3g}"
              f"{r['participant_rounds_per_s'] / numpy_rate:>10.1f}{r['success_rate']:>9.3f}")
    for r in rows:
        if r["model"] == "agreement":
            print(f"analytic vs MJX outcome agreement, {r['learner']} rounds: "
                  f"{r['agreement']:.3f} over {r['rounds']} rounds (success "
                  f"{r['analytic_success']:.3f} vs {r['mjx_success']:.3f})")
    thousand = [r for r in rows if r["model"] == "analytic" and r["replications"] == 1000]
    if thousand:
        print(f"1,000 replications of the {protocol.num_participants}-participant study "
              f"(analytic): {thousand[0]['seconds']:.2f} s after compilation")
    for r in rows:
        if r["model"] == "power":
            numpy_s = r["replications"] * len(r["learners"]) * rounds_per_study / numpy_rate
            print(f"power sweep: {r['replications']:,} replications x {len(r['learners'])} "
                  f"learner theories in {r['seconds']:.2f} s after a {r['compile_s']:.1f} s "
                  f"compile ({numpy_s / r['seconds']:.3g}x the NumPy loop's "
                  f"{numpy_s:.3g} s, extrapolated)")
    return rows


if __name__ == "__main__":
    main()
