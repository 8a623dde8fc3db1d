"""Physics of the MJCF, checked in C MuJoCo (the oracle) against closed forms.

C MuJoCo and MJX step the same model (tests/test_sim_env.py checks they agree), so these checks
cover the MJX env's physics without an MJX compilation.
"""

import math

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjxcoach.config import get_config
from mjxcoach.sim import arm, build_mjcf, mjcf


def _model(*overrides):
    config = get_config("quick", list(overrides)).sim
    return config, mujoco.MjModel.from_xml_string(build_mjcf(config))


def _qadr(m, name):
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
    return m.jnt_qposadr[j], m.jnt_dofadr[j]


@pytest.mark.parametrize("expert, hand, coach, nu, npair", [
    (True, True, True, 5, 7), (True, False, True, 3, 6), (False, True, False, 2, 5),
    (False, False, False, 0, 4)])
def test_players_switch_off(expert, hand, coach, nu, npair):
    _, m = _model(f"sim.expert.enabled={expert}", f"sim.hand.enabled={hand}",
                  f"sim.coach.enabled={coach}")
    assert (m.nu, m.npair) == (nu, npair)
    assert m.nq == 3 + 3 * expert + 2 * hand  # the coach's mallet is fixed: no joints
    # explicit pairs only: no geom takes part in broad-phase collisions
    assert not m.geom_contype.any() and not m.geom_conaffinity.any()


def _bounce(m, v, angle):
    """Send the free puck at speed v toward the +y rim at `angle` from its normal; return the
    velocity just before and after the impact."""
    d = mujoco.MjData(m)
    d.qpos[1] = 0.25
    d.qvel[:2] = [v * math.sin(angle), v * math.cos(angle)]
    before = after = None
    for _ in range(2000):
        prev = d.qvel[:2].copy()
        mujoco.mj_step(m, d)
        if before is None and d.ncon:
            before = prev
        if before is not None and not d.ncon:
            after = d.qvel[:2].copy()
            break
    return before, after


def test_rim_restitution_and_frictionless_tangent():
    config, m = _model("sim.expert.enabled=false")
    es = []
    for v in np.linspace(0.3, 3.0, 10):  # different speeds meet the rim at different phases
        before, after = _bounce(m, v, math.radians(30))
        es.append(-after[1] / before[1])
        # condim 1: no tangential impulse; only the air cushion (0.1/s over ~16 ms: 0.16 %)
        assert after[0] == pytest.approx(before[0], rel=3e-3)
    # target e = 0.8: an impact resolved in 7 steps lands within 0.05 of it (the step phase at
    # first contact decides where), 0.015 on average
    assert np.max(np.abs(np.array(es) - config.table.rim_restitution)) < 0.05, es
    assert abs(np.mean(es) - config.table.rim_restitution) < 0.015, es


def test_air_cushion_decay_matches_exponential():
    config, m = _model("sim.expert.enabled=false")
    d = mujoco.MjData(m)
    d.qvel[:2] = [0.2, 0.0]  # 1 s at <= 0.2 m/s from the centre: no rim
    for _ in range(int(1.0 / config.physics.dt)):
        mujoco.mj_step(m, d)
    expected = 0.2 * math.exp(-config.table.air_damping * 1.0)
    assert d.qvel[0] == pytest.approx(expected, rel=2e-3)


@pytest.mark.parametrize("offset", [0.0, 0.03])
def test_puck_mallet_impact_conserves_momentum_with_restitution(offset):
    # a light, free hand mallet (its velocity actuator's gain near 0) at rest, hit off-centre
    config, m = _model("sim.expert.enabled=false", "sim.hand.enabled=true", "sim.hand.mass=0.05",
                       "sim.hand.velocity_gain=1e-9", "sim.table.air_damping=0.0")
    hq, hv = _qadr(m, "hand_x")
    d = mujoco.MjData(m)
    d.qpos[:2] = [0.2, offset]
    d.qpos[hq:hq + 2] = [-0.2, 0.0]
    d.qvel[:2] = [-1.0, 0.0]
    mp, mh = config.table.puck_mass, config.hand.mass
    before, normals = None, []
    for _ in range(1000):
        vp, vh = d.qvel[:2].copy(), d.qvel[hv:hv + 2].copy()
        normal = d.qpos[:2] - d.qpos[hq:hq + 2]
        mujoco.mj_step(m, d)
        if d.ncon:
            normals.append(normal / np.linalg.norm(normal))
            before = before or (vp, vh)
        if before is not None and not d.ncon:
            break
    vp0, vh0 = before
    # a soft impact lasts a few steps and the line of centres turns meanwhile: use its mean
    n = np.mean(normals, axis=0)
    n /= np.linalg.norm(n)
    vp1, vh1 = d.qvel[:2], d.qvel[hv:hv + 2]
    np.testing.assert_allclose(mp * vp1 + mh * vh1, mp * vp0 + mh * vh0, atol=1e-4 * mp)
    # closed form for frictionless disks: the impulse is along the line of centres, the
    # relative normal speed reverses times e, the tangential velocities are unchanged
    impulse = vp1 - vp0
    t = np.array([-n[1], n[0]])
    assert abs(np.dot(impulse, t)) < 0.02 * np.linalg.norm(impulse)
    if offset == 0.0:  # head-on: the restitution is the ratio of relative speeds
        e = -(vp1[0] - vh1[0]) / (vp0[0] - vh0[0])
        assert abs(e - config.table.mallet_restitution) < 0.05, e


def test_puck_mallet_restitution_over_speeds():
    config, m = _model("sim.expert.enabled=false", "sim.hand.enabled=true", "sim.hand.mass=0.05",
                       "sim.hand.velocity_gain=1e-9", "sim.table.air_damping=0.0")
    hq, hv = _qadr(m, "hand_x")
    es = []
    for v in np.linspace(0.3, 3.0, 10):
        d = mujoco.MjData(m)
        d.qpos[0], d.qpos[hq] = 0.2, -0.2
        d.qvel[0] = -v
        before = None
        for _ in range(2000):
            rel = d.qvel[0] - d.qvel[hv]
            mujoco.mj_step(m, d)
            before = before if before is not None or not d.ncon else rel
            if before is not None and not d.ncon:
                break
        es.append(-(d.qvel[0] - d.qvel[hv]) / before)
    # e = 0.7 from the push-only spring-damper solref: within 0.05 each, 0.015 on average
    dev = np.array(es) - config.table.mallet_restitution
    assert np.max(np.abs(dev)) < 0.05 and abs(np.mean(dev)) < 0.015, es


def test_arm_mallet_follows_arm_kinematics_and_tracks_velocity_commands():
    config, m = _model()
    d = mujoco.MjData(m)
    mallet = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "arm_mallet")
    qa, _ = _qadr(m, mjcf.ARM_JOINTS[0])
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(-1.0, 1.0, 3)
        d.qpos[qa:qa + 3] = q
        mujoco.mj_kinematics(m, d)
        fk = arm.forward_kinematics(jnp.asarray(q), config.expert.link_lengths,
                                    config.expert.base_x)
        np.testing.assert_allclose(d.geom_xpos[mallet][:2], np.asarray(fk), atol=1e-5)
    d = mujoco.MjData(m)
    d.qpos[qa:qa + 3] = config.expert.init_qpos
    cmd = 0.5 * np.asarray(config.expert.joint_vel_limits)
    d.ctrl[:3] = cmd
    for _ in range(100):  # 0.2 s
        mujoco.mj_step(m, d)
    _, va = _qadr(m, mjcf.ARM_JOINTS[0])
    np.testing.assert_allclose(d.qvel[va:va + 3], cmd, rtol=0.05)


# MuJoCo's joint limits are soft: a mallet driven into one at full speed sinks in by at most
# about v * tau / e (critically damped, tau = 2 dt): 4.4 mm at 3 m/s, 4.7 mm with Euler's
# steps. Then it rests within 0.1 mm of the limit.
LIMIT_SINK = 0.006  # m


@pytest.mark.parametrize("direction", [(1.0, 0.0), (1.0, 0.5), (1.0, -1.0)])
def test_hand_stays_on_the_table_and_in_its_half(direction):
    """Driven toward the coach at full speed, the hand mallet stops at the centre line
    (``hand.max_x``), on the table, and stays there; every physics step is checked."""
    config, m = _model("sim.expert.enabled=false", "sim.hand.enabled=true")
    hq, _ = _qadr(m, "hand_x")
    d = mujoco.MjData(m)
    d.qpos[0] = 0.5  # the puck out of the way
    d.qpos[hq] = -config.table.length / 2 + config.hand.init_x_from_learner_end
    d.ctrl[:] = config.hand.max_speed * np.asarray(direction) / np.linalg.norm(direction)
    xy = []
    for _ in range(1000):  # 2 s
        mujoco.mj_step(m, d)
        xy.append(d.qpos[hq:hq + 2].copy())
    xy = np.array(xy)
    top = np.array([config.hand.max_x, config.table.width / 2 - config.table.mallet_radius])
    assert config.hand.max_x == 0.0  # the default: the centre line
    assert xy[:, 0].max() <= top[0] + LIMIT_SINK, xy[:, 0].max()
    assert np.abs(xy[:, 1]).max() <= top[1] + LIMIT_SINK
    assert abs(xy[-1, 0] - top[0]) < 1e-3  # it got there and rests at the line


def test_puck_bounces_off_the_coach_mallet():
    """The coach's mallet is fixed: a puck sent at it bounces back, the impulse along the line of
    centres (frictionless disks), head-on straight back at the mallet restitution times its
    speed (within 0.05, as for the hand's mallet)."""
    from mjxcoach.sim import mjcf

    config, m = _model("sim.expert.enabled=false", "sim.table.air_damping=0.0")
    cx, cy = mjcf.coach_mallet_xy(config)
    assert cx - config.table.mallet_radius > 0.5  # behind the goal (x up to 0.5)
    touch = config.table.puck_radius + config.table.mallet_radius
    for offset, speed in [(0.0, 0.6), (0.0, 2.0), (0.03, 1.0), (-0.05, 1.5)]:
        d = mujoco.MjData(m)
        d.qpos[:2] = [0.2, cy + offset]
        d.qvel[:2] = [speed, 0.0]
        normals = []
        for _ in range(1500):
            mujoco.mj_step(m, d)
            if d.ncon:  # the only contact on this path
                normals.append(d.qpos[:2] - [cx, cy])
            elif normals:
                break
        assert normals and d.ncon == 0
        # a soft impact lasts a few steps and the line of centres turns meanwhile: its mean
        n = np.mean(np.array(normals) / touch, axis=0)
        n /= np.linalg.norm(n)
        assert n[0] < 0 and np.sign(n[1]) == np.sign(offset)  # the near side of the mallet
        v0, v1 = np.array([speed, 0.0]), d.qvel[:2].copy()
        assert v1 @ n > 0 and np.linalg.norm(v1) < speed, (offset, v1)  # it bounced back
        impulse = v1 - v0  # along n, up to the mean's error on a glancing, turning impact
        assert abs(impulse @ np.array([-n[1], n[0]])) < 0.05 * np.linalg.norm(impulse)
        if offset == 0.0:  # head-on: straight back at e times the speed
            assert abs(v1[1]) < 1e-6 * speed
            assert abs(-v1[0] / speed - config.table.mallet_restitution) < 0.05, v1
