"""MJCF of the air-hockey table, built from the sim config (the same text loads in C MuJoCo and
MJX).

Everything lives in the plane z = 0:

* puck: slide x, slide y, hinge yaw; a sphere of the puck radius (its centre at z = 0, so
  sphere-sphere and sphere-plane contacts are the exact disk-disk / disk-rim contacts in the
  plane; MJX has no cylinder-box collision). The air cushion is joint damping
  ``air_damping * puck_mass`` on the slides: the puck's speed decays as ``exp(-air_damping t)``.
* rims: four planes at the table edges, normals pointing into the table (no goal mouth: the goal
  is a region on the table).
* expert: three hinge joints with the geometry of :mod:`mjxcoach.sim.arm` (base at
  ``(base_x, 0)``, ``q = 0`` along +x, relative angles), joint ranges, velocity actuators
  (``kv = velocity_gain``, ctrlrange = joint velocity limits) and a mallet sphere at the end of
  link 3 that collides with the puck only. Links never collide.
* hand: a free planar mallet (slide x, slide y) with velocity actuators limited to
  ``hand.max_speed``. Its rims are the joint ranges (the mallet centre stays a radius away from
  every rim: the same disk-rim contact, one limit row instead of a contact pair), and so is the
  centre line: ``hand_x`` ends at ``hand.max_x`` (a person keeps to their half).
* coach: the robot's mallet where it waits after its serve (``coach``, :func:`coach_mallet_xy`),
  a sphere of the mallet radius fixed in the world that collides with the puck only.

Contacts are explicit ``<pair>``s only (all geoms ``contype=conaffinity=0``). Impacts are
spring-dampers in the direct ``solref="-k -b"`` form: contact duration ``physics.contact_time_s``
sets the stiffness, the restitution ``e`` the damping ratio (inverting the restitution of a
spring-damper that can push but not pull).
"""

from __future__ import annotations

import math

import ml_collections
import numpy as np

PUCK_JOINTS = ("puck_x", "puck_y", "puck_yaw")
ARM_JOINTS = ("arm_q1", "arm_q2", "arm_q3")
HAND_JOINTS = ("hand_x", "hand_y")
RIMS = ("rim_learner", "rim_coach", "rim_left", "rim_right")
COACH_MALLET = "coach_mallet"  # the geom of the coach's mallet
# solimp with dmin = dmax: a constant impedance, so the contact is the spring-damper it says.
_IMPEDANCE = 0.99
_SOLIMP = f"{_IMPEDANCE} {_IMPEDANCE} 0.001 0.5 2"


def _unilateral(zeta: float) -> tuple[float, float]:
    """Restitution and duration x omega of a spring-damper contact that can only push
    (Schwager & Poeschel 2007): it lets go when the force reaches 0, before the overlap does."""
    root = math.sqrt(1.0 - zeta**2)
    phase = math.pi - math.atan2(2.0 * zeta * root, 1.0 - 2.0 * zeta**2)
    return math.exp(-zeta / root * phase), phase / root


def contact_solref(restitution: float, contact_time_s: float) -> tuple[float, float]:
    """(-stiffness, -damping) per unit mass of a push-only spring-damper contact with
    restitution ``restitution`` whose impact lasts ``contact_time_s``."""
    lo, hi = 0.0, 1.0 / math.sqrt(2.0) - 1e-9  # e falls monotonically with zeta on this range
    for _ in range(60):
        zeta = 0.5 * (lo + hi)
        lo, hi = (zeta, hi) if _unilateral(zeta)[0] > restitution else (lo, zeta)
    zeta = 0.5 * (lo + hi)
    omega_0 = _unilateral(zeta)[1] / contact_time_s
    return -(omega_0**2), -(2.0 * zeta * omega_0)


def peak_overlap_per_speed(restitution: float, contact_time_s: float, dt: float,
                           phases: int = 256) -> float:
    """Deepest overlap per unit normal speed (s) of that contact as MuJoCo's Euler step
    integrates it: an impact at normal speed ``v`` overlaps by at most ``v`` times this.

    One contact row with a constant impedance ``d`` accelerates the overlap ``x`` by
    ``-d (k x + b v)`` (MuJoCo's soft constraint: ``a = (1 - d) a0 + d a_ref``); semi-implicit
    Euler updates the velocity, then the position; the first step inside may overlap anywhere
    in ``(0, v dt]``, so the worst of ``phases`` such starts is returned. The dynamics are
    linear, hence the bound per unit speed. As ``dt -> 0`` it tends to the closed form
    ``exp(-zeta w0 t*) sin(wd t*) / wd`` at ``t* = atan2(wd, zeta w0) / wd``; below a
    thousandth of the contact time, ``dt`` is taken as that (Euler overshoots less at a finer
    step, so the bound still holds, in at most ~10,000 steps)."""
    dt = max(dt, contact_time_s / 1000)
    k, b = contact_solref(restitution, contact_time_s)
    x = dt * (np.arange(phases) + 1.0) / phases  # overlap after the first step inside, v = 1
    v, peak = np.ones(phases), x.copy()
    for _ in range(int(10 * contact_time_s / dt) + 10):  # the peak comes within the impact
        v = v + dt * _IMPEDANCE * (k * x + b * v)
        if not (v > 0).any():
            break
        x = np.where(v > 0, x + dt * v, x)
        peak = np.maximum(peak, x)
    return float(peak.max())


def coach_mallet_xy(sim) -> tuple[float, float]:
    """Centre (x, y) of the coach's mallet on the table of the sim section ``sim``."""
    return (sim.table.length / 2 - sim.coach.mallet_from_coach_end, float(sim.coach.mallet_y))


def _f(x: float) -> str:
    return f"{float(x):.6g}"


def build_mjcf(sim: ml_collections.ConfigDict) -> str:
    """MJCF text for the sim section ``sim`` (``get_config().sim``)."""
    t, ph = sim.table, sim.physics
    half_l, half_w = t.length / 2, t.width / 2
    r_p, r_m = t.puck_radius, t.mallet_radius
    m_p = t.puck_mass
    i_p = 0.5 * m_p * r_p**2  # disk about its axis
    friction = "0 0 0 0 0" if ph.condim == 1 else f"{_f(ph.friction)} {_f(ph.friction)} 0 0 0"

    def pair(geom: str, restitution: float) -> str:
        k, b = contact_solref(restitution, ph.contact_time_s)
        return (f'    <pair geom1="puck" geom2="{geom}" condim="{ph.condim}" friction="{friction}" '
                f'solref="{_f(k)} {_f(b)}" solimp="{_SOLIMP}"/>')

    rims = [
        ("rim_learner", (-half_l, 0), (1, 0)),
        ("rim_coach", (half_l, 0), (-1, 0)),
        ("rim_left", (0, half_w), (0, -1)),
        ("rim_right", (0, -half_w), (0, 1)),
    ]
    world = [
        f'    <geom name="{n}" type="plane" pos="{_f(x)} {_f(y)} 0" zaxis="{nx} {ny} 0" '
        f'size="{_f(max(half_l, half_w))} {_f(max(half_l, half_w))} 0.01" rgba="0.3 0.3 0.8 1"/>'
        for n, (x, y), (nx, ny) in rims
    ]
    damping = _f(t.air_damping * m_p)
    world += [
        '    <body name="puck">',
        f'      <joint name="puck_x" type="slide" axis="1 0 0" damping="{damping}"/>',
        f'      <joint name="puck_y" type="slide" axis="0 1 0" damping="{damping}"/>',
        '      <joint name="puck_yaw" type="hinge" axis="0 0 1"/>',
        f'      <inertial pos="0 0 0" mass="{_f(m_p)}" '
        f'diaginertia="{_f(i_p)} {_f(i_p)} {_f(i_p)}"/>',
        f'      <geom name="puck" type="sphere" size="{_f(r_p)}" rgba="0.9 0.1 0.1 1"/>',
        '    </body>',
    ]
    pairs = [pair(name, t.rim_restitution) for name in RIMS]
    actuators = []

    e = sim.expert
    if e.enabled:
        lengths, masses = e.link_lengths, e.link_masses
        lines, close = [], []
        for i in range(3):
            pos = f"{_f(e.base_x)} 0 0" if i == 0 else f"{_f(lengths[i - 1])} 0 0"
            lo, hi = e.joint_limits[i]
            ind = "    " + "  " * i
            lines += [
                f'{ind}<body name="arm_link{i + 1}" pos="{pos}">',
                f'{ind}  <joint name="{ARM_JOINTS[i]}" type="hinge" axis="0 0 1" '
                f'range="{_f(lo)} {_f(hi)}" armature="{_f(e.armature)}"/>',
                f'{ind}  <geom type="capsule" fromto="0 0 0 {_f(lengths[i])} 0 0" size="0.02" '
                f'mass="{_f(masses[i])}" rgba="0.6 0.6 0.6 1"/>',
            ]
            close.insert(0, f"{ind}</body>")
            vmax = e.joint_vel_limits[i]
            actuators.append(f'    <velocity name="{ARM_JOINTS[i]}" joint="{ARM_JOINTS[i]}" '
                             f'kv="{_f(e.velocity_gain)}" ctrlrange="{_f(-vmax)} {_f(vmax)}"/>')
        ind = "    " + "  " * 3
        lines.append(f'{ind}<geom name="arm_mallet" type="sphere" pos="{_f(lengths[2])} 0 0" '
                     f'size="{_f(r_m)}" mass="{_f(e.mallet_mass)}" rgba="0.1 0.6 0.1 1"/>')
        world += lines + close
        pairs.append(pair("arm_mallet", t.mallet_restitution))

    h = sim.hand
    if h.enabled:
        # the rims as stiff joint limits: the hardest the solver allows at this timestep
        stiff = f'solreflimit="{_f(2 * ph.dt)} 1" solimplimit="{_SOLIMP}"'
        world += [
            '    <body name="hand">',
            f'      <joint name="hand_x" type="slide" axis="1 0 0" '
            f'range="{_f(-half_l + r_m)} {_f(h.max_x)}" {stiff}/>',
            f'      <joint name="hand_y" type="slide" axis="0 1 0" '
            f'range="{_f(-half_w + r_m)} {_f(half_w - r_m)}" {stiff}/>',
            f'      <geom name="hand" type="sphere" size="{_f(r_m)}" mass="{_f(h.mass)}" '
            'rgba="0.9 0.6 0.1 1"/>',
            '    </body>',
        ]
        pairs.append(pair("hand", t.mallet_restitution))
        for name in HAND_JOINTS:
            actuators.append(f'    <velocity name="{name}" joint="{name}" '
                             f'kv="{_f(h.velocity_gain)}" '
                             f'ctrlrange="{_f(-h.max_speed)} {_f(h.max_speed)}"/>')

    if sim.coach.enabled:  # after the learner's pairs: their contacts keep their indices
        cx, cy = coach_mallet_xy(sim)
        world.append(f'    <geom name="{COACH_MALLET}" type="sphere" pos="{_f(cx)} {_f(cy)} 0" '
                     f'size="{_f(r_m)}" rgba="0.42 0.45 0.5 1"/>')
        pairs.append(pair(COACH_MALLET, t.mallet_restitution))

    actuator_block = ["  <actuator>", *actuators, "  </actuator>"] if actuators else []
    return "\n".join([
        '<mujoco model="air_hockey">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{_f(ph.dt)}" gravity="0 0 0" integrator="Euler" solver="Newton" '
        f'iterations="{int(ph.solver_iterations)}" ls_iterations="{int(ph.ls_iterations)}" '
        f'tolerance="{_f(ph.tolerance)}" cone="pyramidal">',
        '    <flag eulerdamp="disable" warmstart="disable"/>',
        '  </option>',
        '  <default>',
        '    <geom contype="0" conaffinity="0"/>',
        '  </default>',
        '  <worldbody>',
        *world,
        '  </worldbody>',
        '  <contact>',
        *pairs,
        '  </contact>',
        *actuator_block,
        '</mujoco>',
    ]) + "\n"
