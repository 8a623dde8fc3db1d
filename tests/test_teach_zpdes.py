"""ZPDES (Algorithm 1, eq. 6) and the four curricula: hand-worked sequences and sampling checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxcoach.config import get_config
from mjxcoach.sim import serves as sim_serves
from mjxcoach.skills.library import synthetic_library
from mjxcoach.teach import curricula, zpdes


@pytest.fixture(scope="module")
def teacher7():
    t = zpdes.make_zpdes(num_arms=7, max_zone_size=5, max_window=4, max_tau=3)
    return t, jax.jit(t.init), jax.jit(t.select), jax.jit(t.update)


def test_learning_progress_eq6_by_hand():
    # d = 4: 2/4 * (newest two - the two before), newest last
    h = jnp.array([[0, 0, 0, 1], [0, 0, 1, 1], [0, 1, 1, 0], [1, 1, 0, 0], [1, 1, 1, 1.0]])
    np.testing.assert_allclose(zpdes.learning_progress(h, 4), [0.5, 1.0, 0.0, -1.0, 0.0])
    # d = 2: newest minus previous
    np.testing.assert_allclose(zpdes.learning_progress(jnp.array([1.0, 0.0]), 2), -1.0)


def test_sequence_rewards_and_exclusion_by_hand(teacher7):
    _, init, _, update = teacher7
    state = init(jax.random.PRNGKey(0))
    arm = int(state.zone[0])
    # outcomes 1,1,0,1,1,1 -> histories (newest last, zero padded) and eq. 6 rewards:
    # [0001] .5, [0011] 1, [0110] 0, [1101] -.5, [1011] .5, [0111] .5; only the 6th try has
    # J > tau = 3 with the last three all successes -> excluded then.
    expected_r = [0.5, 1.0, 0.0, -0.5, 0.5, 0.5]
    excluded = [False, False, False, False, False, True]
    keys = jax.random.split(jax.random.PRNGKey(1), 6)
    zone_before = np.asarray(state.zone)
    for c, r, ex, k in zip([1, 1, 0, 1, 1, 1], expected_r, excluded, keys):
        state = update(state, jnp.int32(arm), jnp.float32(c), k)
        assert float(state.reward[arm]) == pytest.approx(r)
        assert bool(state.omega[arm]) == (not ex)
    assert int(state.tries[arm]) == 6
    zone = np.asarray(state.zone)
    assert arm not in zone
    replacement = zone[0]  # the slot of the excluded arm
    assert replacement not in zone_before and 0 <= replacement < 7
    np.testing.assert_array_equal(zone[1:], zone_before[1:])  # other slots untouched


def test_three_successes_are_not_enough_four_are(teacher7):
    _, init, _, update = teacher7
    state = init(jax.random.PRNGKey(2))
    arm = jnp.int32(state.zone[2])
    for i in range(3):
        state = update(state, arm, jnp.float32(1.0), jax.random.PRNGKey(i))
    assert bool(state.omega[arm])  # J = 3 is not > tau
    state = update(state, arm, jnp.float32(1.0), jax.random.PRNGKey(9))
    assert not bool(state.omega[arm])


def test_empty_outside_zone_shrinks_zone_then_empty_omega_stops():
    t = zpdes.make_zpdes(num_arms=3, max_zone_size=3, max_window=4, max_tau=1)
    t = zpdes.Teacher(jax.jit(t.init), jax.jit(t.select), jax.jit(t.update))
    state = t.init(jax.random.PRNGKey(0))
    assert sorted(np.asarray(state.zone).tolist()) == [0, 1, 2]
    for n, arm in enumerate([0, 0, 1, 1]):  # tau = 1: two successes exclude an arm
        state = t.update(state, jnp.int32(arm), jnp.float32(1.0), jax.random.PRNGKey(n))
    assert sorted(np.asarray(state.zone).tolist()) == [-1, -1, 2]  # nothing outside Z
    draws = jax.vmap(lambda k: t.select(state, k))(jax.random.split(jax.random.PRNGKey(5), 50))
    assert set(np.asarray(draws).tolist()) == {2}
    for n in range(2):
        state = t.update(state, jnp.int32(2), jnp.float32(1.0), jax.random.PRNGKey(10 + n))
    assert not bool(state.omega.any())
    assert int(t.select(state, jax.random.PRNGKey(0))) == -1  # Algorithm 1 breaks
    same = t.update(state, jnp.int32(-1), jnp.float32(1.0), jax.random.PRNGKey(0))
    assert int(same.tries.sum()) == int(state.tries.sum())  # arm -1 is a no-op


def test_zone_larger_than_omega_is_all_of_omega():
    t = zpdes.make_zpdes(num_arms=6, max_zone_size=5, max_window=4, max_tau=3)
    valid = jnp.array([True, False, True, False, True, False])  # 3 arms exist
    for seed in range(5):
        state = jax.jit(t.init)(jax.random.PRNGKey(seed), None, valid)
        zone = np.asarray(state.zone)
        assert sorted(zone.tolist()) == [-1, -1, 0, 2, 4]  # all of Omega, spare slots empty
        draws = jax.vmap(t.select, in_axes=(None, 0))(state, jax.random.split(
            jax.random.PRNGKey(9), 200))
        assert set(np.asarray(draws).tolist()) == {0, 2, 4}  # never an arm that does not exist


def test_softmax_frequencies_match_and_never_leave_zone(teacher7):
    t, init, _, _ = teacher7
    state = init(jax.random.PRNGKey(3), zpdes.zpdes_params(temperature=0.5))
    state = state._replace(reward=jnp.array([1.0, -0.5, 0.5, 0.0, 1.0, -1.0, 0.5]))
    probs = np.asarray(zpdes.zone_probabilities(state))
    logits = np.asarray(state.reward)[np.asarray(state.zone)] / 0.5
    np.testing.assert_allclose(probs, np.exp(logits) / np.exp(logits).sum(), rtol=1e-5)
    n = 20000
    draws = np.asarray(jax.jit(jax.vmap(lambda k: t.select(state, k)))(
        jax.random.split(jax.random.PRNGKey(4), n)))
    zone = np.asarray(state.zone)
    assert np.isin(draws, zone).all()
    freq = np.array([(draws == a).mean() for a in zone])
    sd = np.sqrt(probs * (1 - probs) / n)
    assert np.all(np.abs(freq - probs) < 4.5 * sd + 1e-9), (freq, probs)


def test_vmaps_over_participants_and_temperatures(teacher7):
    t, _, _, _ = teacher7
    temps = jnp.array([0.1, 1.0, 10.0])
    init = lambda key, temperature: t.init(key, zpdes.zpdes_params(temperature=temperature))
    states = jax.vmap(init)(jax.random.split(jax.random.PRNGKey(0), 3), temps)
    assert states.zone.shape == (3, 5) and states.params.temperature.shape == (3,)
    for zone in np.asarray(states.zone):
        assert len(set(zone.tolist())) == 5  # distinct arms


def batch_params(*rows):
    """ZPDESParams with a leading batch axis from (zone_size, window, tau, temperature) rows."""
    cols = list(zip(*rows))
    return zpdes.zpdes_params(*(jnp.asarray(c) for c in cols))


def test_learning_progress_traced_window_on_one_buffer():
    # one depth-4 buffer, newest last; d = 2: newest - previous; d = 4: as above
    h = jnp.array([[0, 0, 0, 1], [0, 0, 1, 1], [0, 1, 1, 0], [1, 1, 0, 0], [1, 1, 1, 1.0]])
    r = jax.jit(jax.vmap(zpdes.learning_progress, (None, 0)))(h, jnp.array([2, 4]))
    np.testing.assert_allclose(r, [[1.0, 0.0, -1.0, 0.0, 0.0], [0.5, 1.0, 0.0, -1.0, 0.0]])


def run_one_arm(teacher, params, outcomes):
    """Vmapped over ``params``: feed ``outcomes`` to the arm of zone slot 0 -> (state, per-try
    reward of that arm, per-try omega of that arm, the arm)."""
    def one(p):
        state = teacher.init(jax.random.PRNGKey(0), p)
        arm = state.zone[0]

        def step(state, xs):
            c, key = xs
            state = teacher.update(state, arm, c, key)
            return state, (state.reward[arm], state.omega[arm])

        keys = jax.random.split(jax.random.PRNGKey(1), len(outcomes))
        state, (r, om) = jax.lax.scan(step, state, (outcomes, keys))
        return state, r, om, arm

    return jax.jit(jax.vmap(one))(params)


def reference(outcomes, d, tau):
    """Brute force: eq. 6 over the whole zero-padded history, exclusion as Algorithm 1."""
    rewards, omega, alive = [], [], True
    for j in range(1, len(outcomes) + 1):
        past = [0.0] * d + list(outcomes[:j])
        rewards.append(2 / d * (sum(past[-d // 2:]) - sum(past[-d:-d // 2])))
        alive &= not (j > tau and all(c == 1 for c in outcomes[j - tau:j]))
        omega.append(alive)
    return rewards, omega


def test_traced_window_and_tau_by_hand_on_one_buffer(teacher7):
    t = teacher7[0]  # history of max(4, 3) = 4 outcomes for every (d, tau) below
    params = batch_params((5, 4, 3, 1.0), (5, 2, 3, 1.0), (5, 4, 2, 1.0))
    state, r, omega, arm = run_one_arm(t, params, jnp.array([1, 1, 0, 1, 1, 1.0]))
    # d = 4 (as test_sequence_rewards_and_exclusion_by_hand): .5, 1, 0, -.5, .5, .5
    # d = 2, newest - previous: [1]-[0] 1, [1]-[1] 0, [0]-[1] -1, 1, 0, 0
    np.testing.assert_allclose(r, [[0.5, 1.0, 0.0, -0.5, 0.5, 0.5], [1, 0, -1, 1, 0, 0],
                                   [0.5, 1.0, 0.0, -0.5, 0.5, 0.5]])
    # tau = 3: J > 3 and 1,1,1 only at the 6th try; tau = 2: tries 3 (1,0) and 4 (0,1) fail,
    # the 5th (J = 5 > 2, last two 1,1) excludes it
    np.testing.assert_array_equal(omega, [[True] * 5 + [False], [True] * 5 + [False],
                                          [True] * 4 + [False] * 2])
    assert (np.asarray(state.tries)[np.arange(3), np.asarray(arm)] == 6).all()


def test_traced_values_match_brute_force_reference(teacher7):
    t = teacher7[0]
    combos = [(d, tau) for d in (2, 4) for tau in (1, 2, 3)]
    outcomes = np.random.default_rng(0).integers(0, 2, 14).astype(np.float32)
    outcomes[5:9] = 1  # a streak, so every tau excludes somewhere
    params = batch_params(*[(5, d, tau, 1.0) for d, tau in combos])
    _, r, omega, _ = run_one_arm(t, params, jnp.asarray(outcomes))
    for i, (d, tau) in enumerate(combos):
        want_r, want_omega = reference(outcomes.tolist(), d, tau)
        np.testing.assert_allclose(r[i], want_r, atol=1e-6, err_msg=f"d={d}, tau={tau}")
        np.testing.assert_array_equal(omega[i], want_omega, err_msg=f"d={d}, tau={tau}")
        assert not all(want_omega)


def test_vmap_over_zone_sizes_stays_in_the_first_slots():
    t = zpdes.make_zpdes(num_arms=8, max_zone_size=5, max_window=4, max_tau=2)
    sizes = np.array([3, 5])
    params = batch_params(*[(int(n), 2, 1, 1.0) for n in sizes])

    def run(p):
        def step(state, key):
            k1, k2, k3 = jax.random.split(key, 3)
            arm = t.select(state, k1)
            c = jax.random.bernoulli(k3, 0.6).astype(jnp.float32)
            return t.update(state, arm, c, k2), (state.zone, state.omega, arm)

        state = t.init(jax.random.PRNGKey(0), p)
        return jax.lax.scan(step, state, jax.random.split(jax.random.PRNGKey(1), 80))[1]

    zones, omegas, arms = (np.asarray(x) for x in jax.jit(jax.vmap(run))(params))
    for n, zone, omega, arm in zip(sizes, zones, omegas, arms):
        assert (zone[:, n:] == -1).all()  # slots beyond the traced size stay empty
        for z, om, a in zip(zone, omega, arm):
            held = z[z >= 0]
            assert len(set(held.tolist())) == len(held) and om[held].all()
            assert len(held) == min(n, om.sum())  # full while Omega \ Z has arms, then shrinks
            if len(held):
                assert a in z[:n]  # selection never leaves the first n slots
            else:
                assert a == -1
        assert len({tuple(sorted(z[z >= 0])) for z in zone}) > 2  # replacements happened
        assert not omega[-1].any()  # ... down to the empty zone


def test_params_checked_when_concrete_and_clipped_when_traced(teacher7):
    t = teacher7[0]
    key = jax.random.PRNGKey(0)
    for bad, needle in [(dict(zone_size=6), "zone_size=6"), (dict(window=3), "window=3"),
                        (dict(window=6), "window=6"), (dict(tau=0), "tau=0"),
                        (dict(temperature=0.0), "temperature=0.0")]:
        with pytest.raises(ValueError, match=needle):
            t.init(key, zpdes.zpdes_params(**bad))
    with pytest.raises(ValueError, match="window"):  # a whole concrete sweep, before vmap
        zpdes.check_params(batch_params((5, 4, 3, 1.0), (5, 5, 3, 1.0)), 5, 4, 3)
    with pytest.raises(ValueError, match="max_window=3"):
        zpdes.make_zpdes(7, max_window=3)
    state = jax.jit(t.init)(key, zpdes.zpdes_params(9, 3, 7, 1.0))  # traced: clipped
    assert [int(x) for x in state.params[:3]] == [5, 2, 3]
    assert (np.asarray(state.zone) >= 0).sum() == 5


@pytest.fixture(scope="module")
def setup():
    config = get_config("quick")
    library = synthetic_library(config.sim, 6, jax.random.PRNGKey(0))
    return config, library, curricula.serve_range(config.sim)


def test_partition_bins_cover_the_serve_range(setup):
    config, _, serves = setup
    bins = curricula.partition_bins(serves, 16)
    assert bins.shape == (16, 2) and len({tuple(b) for b in bins.round(6)}) == 16
    lo, hi = config.sim.serve.speed_x
    assert np.all((-bins[:, 0] > lo) & (-bins[:, 0] < hi))
    np.testing.assert_array_equal(curricula.serve_bin(jnp.asarray(bins), serves, 16),
                                  np.arange(16))
    assert curricula.bin_grid(16) == (4, 4) and curricula.bin_grid(12) == (3, 4)


@pytest.fixture(scope="module")
def lessons(setup):
    """40 lessons of each variant (failures only), the four in one vmapped scan."""
    _, library, serves = setup
    t = curricula.make_factorial_teacher(library, serves, 16)
    factors = jnp.asarray([curricula.FACTORS[g] for g in curricula.GROUPS])

    def run(key, decomposition, bandit):
        def step(state, key):
            k1, k2 = jax.random.split(key)
            lesson = t.select(state, k1)
            return t.update(state, lesson, jnp.float32(0.0), k2), lesson

        k_init, k_run = jax.random.split(key)
        state = t.init(k_init, decomposition, bandit)
        return jax.lax.scan(step, state, jax.random.split(k_run, 40))[1]

    keys = jax.random.split(jax.random.PRNGKey(1), 4)
    out = jax.jit(jax.vmap(run))(keys, factors[:, 0], factors[:, 1])
    return {g: jax.tree.map(lambda x, i=i: np.asarray(x[i]), out)
            for i, g in enumerate(curricula.GROUPS)}


@pytest.mark.parametrize("variant", ["random", "partition", "random_skill", "play_to_coach"])
def test_variants_serve_and_instruct_as_the_paper_says(setup, lessons, variant):
    config, library, serves = setup
    lesson = lessons[variant]
    serve, arm = lesson.serve, lesson.arm
    decomposition, bandit = curricula.FACTORS[variant]
    assert (lesson.instruction == decomposition).all()
    if variant == "random":
        assert (arm == -1).all() and len(np.unique(serve[:, 0])) == 40
    elif variant == "partition":
        np.testing.assert_allclose(serve, curricula.partition_bins(serves, 16)[arm])
        assert (lesson.skill == -1).all()
    else:
        assert ((arm >= 0) & (arm < 6)).all() and (lesson.skill == arm).all()
        np.testing.assert_allclose(serve, np.asarray(library.s0)[arm, 2:4])
        np.testing.assert_allclose(lesson.hitting_state, np.asarray(library.s_h)[arm])
    if bandit:  # ZPDES: at most zone_size distinct arms while nothing is excluded
        assert len(np.unique(arm)) <= 5
    else:
        assert len(np.unique(arm)) > 5 or variant == "random" or library.num_skills <= 5


def test_make_teacher_rejects_unknown_variant(setup):
    _, library, serves = setup
    with pytest.raises(ValueError, match="random, partition, random_skill, play_to_coach"):
        curricula.make_teacher("bandit", library, serves)


@pytest.mark.parametrize("num_bins", [12, 7])
def test_study_and_skill_regions_share_one_partition(num_bins):
    """The study's Partition bins (teach.curricula) and the skill regions' bins (sim.serves)
    are the same grid for any bin count: each study bin centre falls in the sim bin of the same
    index, and its bounds contain it."""
    config = get_config("quick", [f"sim.serve.num_bins={num_bins}"])
    ranges = curricula.serve_range(config.sim)
    centres = curricula.partition_bins(ranges, num_bins)
    assert centres.shape == (num_bins, 2)
    index = np.asarray(sim_serves.bin_of_serve(jnp.asarray(centres), config.sim))
    np.testing.assert_array_equal(index, np.arange(num_bins))
    bounds = np.asarray(sim_serves.partition_bins(config.sim))
    speed, vy = -centres[:, 0], centres[:, 1]
    assert np.all((bounds[:, 0, 0] < speed) & (speed < bounds[:, 0, 1]))
    assert np.all((bounds[:, 1, 0] < vy) & (vy < bounds[:, 1, 1]))
    n_s, n_v = sim_serves.bin_shape(num_bins)
    assert n_s * n_v == num_bins and n_s <= n_v
