"""A round of the simulator in C MuJoCo, one control step at a time, for a person playing live.

:class:`LiveRound` loads the same MJCF as ``AirHockeyEnv`` (``mjxcoach.sim.mjcf``) and plays
the same rules (``mjxcoach.sim.rules``, in NumPy): a round is reset with a serve, and each
:meth:`LiveRound.step` is one control period (``physics.control_dt``) of ``physics.dt`` physics
steps. Its commands are the env's: the arm's joint velocities and the hand mallet's velocity, in
``[-1, 1]`` of their limits (``hand.max_speed``: the speed is capped as in the env).
:meth:`LiveRound.toward` is the command that moves the hand mallet to a pointer's position
(held to the hand's range: its half of the table, up to ``hand.max_x``) within one control
period, speed-limited. :meth:`LiveRound.coach_mallet` is where the coach's mallet stands (the
MJCF's, for a page to draw). A round played here with the env's actions has the env's outcome
(``tests/test_sim_env.py``).

It also records the puck and the learner's mallets at ``tracking.rate_hz`` (the paper's 240 Hz
camera): a sample at the first physics step at or after each tracker tick.
"""

from __future__ import annotations

import mujoco
import numpy as np

from mjxcoach.sim import config as sim_config
from mjxcoach.sim import mjcf, rules, serves


class LiveRound:
    """C MuJoCo round of the sim section ``sim`` (validated); not thread-safe."""

    def __init__(self, sim):
        sim_config.validate(sim)
        self.config = sim
        self.model = mujoco.MjModel.from_xml_string(mjcf.build_mjcf(sim))
        self.data = mujoco.MjData(self.model)
        ph = sim.physics
        self.control_dt = float(ph.control_dt)
        self.n_substeps = int(round(ph.control_dt / ph.dt))
        self.expert_enabled = bool(sim.expert.enabled)
        self.hand_enabled = bool(sim.hand.enabled)
        self.geometry = rules.geometry(sim)
        self.sample_dt = 1.0 / float(sim.tracking.rate_hz)

        def adr(names):
            ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names]
            return (np.array([self.model.jnt_qposadr[i] for i in ids]),
                    np.array([self.model.jnt_dofadr[i] for i in ids]))

        self._puck_q, self._puck_v = adr(mjcf.PUCK_JOINTS[:2])
        if self.expert_enabled:
            self._arm_q, _ = adr(mjcf.ARM_JOINTS)
            self._arm_mallet = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM,
                                                 "arm_mallet")
        if self.hand_enabled:
            self._hand_q, self._hand_v = adr(mjcf.HAND_JOINTS)
            ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, n)
                   for n in mjcf.HAND_JOINTS]
            self._hand_range = self.model.jnt_range[ids].copy()  # (2, 2): x and y (lo, hi)
        self._coach = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, mjcf.COACH_MALLET)
        self.reset(np.array([-min(sim.serve.speed_x), 0.0]))

    # --- state --------------------------------------------------------------------------------
    def puck(self) -> np.ndarray:
        """Puck (x, y, vx, vy)."""
        return np.concatenate([self.data.qpos[self._puck_q], self.data.qvel[self._puck_v]])

    def hand(self) -> np.ndarray:
        """Hand mallet (x, y, vx, vy)."""
        return np.concatenate([self.data.qpos[self._hand_q], self.data.qvel[self._hand_v]])

    def mallets(self) -> np.ndarray:
        """Learner-side mallet centres (n, 2): the arm's first (if on), then the hand's."""
        out = []
        if self.expert_enabled:  # the MJCF's forward kinematics (mjxcoach.sim.arm's geometry)
            out.append(self.data.geom_xpos[self._arm_mallet, :2])
        if self.hand_enabled:
            out.append(self.data.qpos[self._hand_q])
        return np.stack(out) if out else np.zeros((0, 2))

    def coach_mallet(self) -> np.ndarray | None:
        """Centre (x, y) of the coach's mallet, or None where the table has none."""
        return None if self._coach < 0 else self.data.geom_xpos[self._coach, :2].copy()

    @property
    def time(self) -> float:
        return float(self.data.time)

    # --- a round ------------------------------------------------------------------------------
    def reset(self, serve) -> None:
        """Start a round with the serve velocity ``serve = (vx, vy)`` (the env's
        ``reset_with_serve``)."""
        s0 = np.asarray(serves.serve_state(np.asarray(serve, np.float32), self.config), float)
        self.reset_with_puck(s0)

    def reset_with_puck(self, s0) -> None:
        c = self.config
        mujoco.mj_resetData(self.model, self.data)
        d = self.data
        d.qpos[:] = self.model.qpos0
        d.qvel[:] = 0.0
        d.qpos[self._puck_q] = s0[:2]
        d.qvel[self._puck_v] = s0[2:]
        if self.expert_enabled:
            d.qpos[self._arm_q] = c.expert.init_qpos
        if self.hand_enabled:
            d.qpos[self._hand_q] = [-c.table.length / 2 + c.hand.init_x_from_learner_end, 0.0]
        mujoco.mj_forward(self.model, d)
        self.books = rules.fresh_books(np)
        self.stalled_s = 0.0
        self.done = False
        self._next_sample = 0.0
        self.samples: list[list[float]] = []
        self._record()

    def ctrl(self, action) -> np.ndarray:
        """The actuator commands of an env action (clipped to [-1, 1]; the hand's speed capped
        at ``hand.max_speed``), as ``AirHockeyEnv`` applies them."""
        a = np.clip(np.asarray(action, float), -1.0, 1.0)
        parts = []
        if self.expert_enabled:
            parts.append(a[:3] * np.asarray(self.config.expert.joint_vel_limits, float))
        if self.hand_enabled:
            top = self.config.hand.max_speed
            v = a[-2:] * top
            parts.append(v * min(1.0, top / (float(np.linalg.norm(v)) + 1e-9)))
        return np.concatenate(parts) if parts else np.zeros(0)

    def toward(self, target_xy) -> np.ndarray:
        """The env action that moves the hand mallet to ``target_xy`` within one control period
        (its speed capped at ``hand.max_speed``); the arm, if on, holds still. A target beyond
        the hand's range (past the centre line, off the table) is taken at the range's edge:
        the mallet stops there as a person's would, rather than pressing into the limit."""
        top = self.config.hand.max_speed
        target = np.clip(np.asarray(target_xy, float), self._hand_range[:, 0],
                         self._hand_range[:, 1])
        v = (target - self.data.qpos[self._hand_q]) / self.control_dt
        v = v * min(1.0, top / (float(np.linalg.norm(v)) + 1e-9))
        return np.concatenate([np.zeros(3 * self.expert_enabled), v / top])

    def step(self, action, substeps: int | None = None) -> bool:
        """One control period (or its first ``substeps`` physics steps, for a caller that sends
        frames in between: call again with the rest; the end-of-step rules run when the period
        is complete). Returns whether the round is over."""
        if self.done:
            return True
        d = self.data
        d.ctrl[:] = self.ctrl(action)
        g = self.geometry
        todo = self.n_substeps - self._substep_in_period() if substeps is None else substeps
        for _ in range(todo):
            mujoco.mj_step(self.model, d)
            puck = self.puck()
            gap = None
            mallets = self.mallets()
            if len(mallets):
                gap = float(np.min(np.linalg.norm(mallets - puck[:2], axis=-1))) - g.touch_dist
            self.books = rules.substep(self.books, puck, gap, g, np)
            if d.time >= self._next_sample - 1e-9:
                self._record()
        if self._substep_in_period() == 0:
            puck = self.puck()
            self.stalled_s = float(rules.stall_time(self.stalled_s, puck, self.control_dt, g, np))
            self.done = bool(rules.done(self.books, puck, self.stalled_s, d.time, g))
        return self.done

    def _substep_in_period(self) -> int:
        return int(round(self.data.time / self.config.physics.dt)) % self.n_substeps

    def _record(self) -> None:
        m = self.mallets()
        hand = m[-1] if len(m) else np.full(2, np.nan)
        self.samples.append([round(float(v), 5) for v in (self.data.time, *self.puck()[:2],
                                                          *hand)])
        self._next_sample += self.sample_dt

    # --- outcome ------------------------------------------------------------------------------
    @property
    def goal(self) -> bool:
        return bool(self.books.goal)

    @property
    def hit(self) -> bool:
        return int(self.books.n_touches) > 0

    @property
    def bank(self) -> int:
        return int(self.books.bank)

    @property
    def hitting_state(self) -> np.ndarray | None:
        """``s_h`` (x, y, vx, vy), or None before the first touch has ended."""
        return np.asarray(self.books.hitting_state, float) if bool(
            self.books.hitting_state_set) else None
