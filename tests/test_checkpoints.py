"""The shipped artifacts in checkpoints/ load with the current code and still hold their recorded
evaluation (each test skips while its artifact has not shipped yet)."""

import json
import pathlib

import jax
import numpy as np
import pytest

from mjxcoach import artifacts
from mjxcoach import config as config_lib
from mjxcoach.skills import library as skills_library

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXPERTS = artifacts.shipped("experts")
SKILLS = artifacts.shipped("skills/skills.json")


@pytest.mark.skipif(not (EXPERTS / "population.json").exists(), reason="no shipped population")
def test_shipped_population_loads_as_indexed():
    # Its held-out re-evaluation (success within binomial slack of the recorded rate, no new
    # violation) is the last cell of notebooks/02_expert.ipynb, which tests/test_notebooks.py
    # runs on 8 serves: evaluating it here as well traced the suite's costliest program twice.
    from mjxcoach.rl import population

    index = json.loads((EXPERTS / "population.json").read_text())
    members, trained = population.load_shipped_population(config_lib.get_config("quick"))
    assert [m.family for m in members] == [r["family"] for r in index["experts"]]
    assert isinstance(population.trained_config(members).sim.reward.aim, str)


@pytest.mark.skipif(not SKILLS.exists(), reason="no shipped skill library yet")
def test_shipped_skill_library_loads_back_identically_and_has_every_family(tmp_path):
    from mjxcoach.sim import analytic
    from mjxcoach.skills import library

    lib = library.load_json(SKILLS)
    assert lib.num_skills == 15
    config = config_lib.from_json((SKILLS.parent / "config.json").read_text())
    spec = analytic.table_spec(config.sim)
    library.save_json(lib, tmp_path / "again.json", spec)
    assert json.loads((tmp_path / "again.json").read_text()) == json.loads(SKILLS.read_text())
    counts = np.bincount(np.asarray(lib.family), minlength=3)
    assert counts.min() >= 3, counts  # direct, bank off the +y rim, bank off the -y rim
    # a bank's path from its hitting state meets its side rim before the goal
    np.testing.assert_array_equal(library.path_families(spec, lib.s_h), lib.family)


@pytest.mark.skipif(not SKILLS.exists(), reason="no shipped skill library yet")
def test_every_shipped_skill_executed_by_the_studys_learner_scores():
    """A noise-free player on the learner's hitting line who reads the picture (plays the
    drawn family from there, at the arrow's speed) scores every shipped skill, in the analytic
    round model (the MJX hand mallet: tests/test_teach_mjx_rounds.py); copying the arrows as
    drawn misses some, and the library report lists those."""
    from mjxcoach.sim import analytic
    from mjxcoach.skills import library

    lib = library.load_json(SKILLS)
    config = config_lib.from_json((SKILLS.parent / "config.json").read_text())
    spec = analytic.table_spec(config.sim)
    executed = library.learner_hitting_states(spec, lib)
    outcome = jax.vmap(analytic.round_outcome, (None, 0, 0))(spec, lib.s0[:, 2:],
                                                             executed[:, 2:])
    assert bool(outcome.all()), np.flatnonzero(~np.asarray(outcome))
    copied = library.learner_hitting_states(spec, lib, copying=1.0)
    scored = np.asarray(jax.vmap(analytic.round_outcome, (None, 0, 0))(
        spec, lib.s0[:, 2:], copied[:, 2:]))
    misses = library.reading_misses(spec, lib)
    assert misses == {"read": [], "copied": np.flatnonzero(~scored).tolist()}
    assert misses["copied"], "the shipped arrows all score when copied: the reading is moot"


@pytest.mark.skipif(not SKILLS.exists(), reason="no shipped skill library yet")
def test_every_shipped_skill_scores_in_c_mujoco_with_and_without_the_coachs_mallet():
    """C MuJoCo (mjxcoach.sim.live, the browser coach's rounds): each shipped skill, struck from
    the learner's contact point, scores on the table with the coach's mallet, on the same path
    as without it (the mallet stands behind the goal: no scoring path reaches it)."""
    from mjxcoach.sim import analytic
    from mjxcoach.sim.live import LiveRound
    from mjxcoach.skills import library
    from mjxcoach.teach.mjx_rounds import learner_sim_config

    lib = library.load_json(SKILLS)
    config = config_lib.from_json((SKILLS.parent / "config.json").read_text())
    executed = np.asarray(library.learner_hitting_states(analytic.table_spec(config.sim), lib))
    rounds = {}
    for coach in (True, False):
        sim = learner_sim_config(config.sim)
        with sim.unlocked():
            sim.coach.enabled = coach
        live, rounds[coach] = LiveRound(sim), []
        for s_h in executed:
            live.reset_with_puck(s_h)
            # the puck leaves the learner's mallet: struck once, no longer touching
            live.books = live.books._replace(n_touches=np.int32(1))
            path = [live.puck()]
            while not live.step(np.zeros(2)):  # the hand mallet stays at its end
                path.append(live.puck())
            rounds[coach].append((live.goal, int(live.books.n_touches), np.array(path)))
    for (goal, touches, path), (goal0, touches0, path0) in zip(rounds[True], rounds[False]):
        assert goal and goal0 and touches == touches0 == 1
        np.testing.assert_array_equal(path, path0)


def test_quick_on_cpu_starts_from_a_shipped_expert_only_when_one_ships(tmp_path, caplog):
    from mjxcoach.pipeline import StageOptions
    from mjxcoach.rl.stage import use_shipped

    assert jax.default_backend() == "cpu"
    quick, paper = config_lib.get_config("quick"), config_lib.get_config("paper")
    never = config_lib.get_config("quick", ["rl.shipped=never"])
    always = config_lib.get_config("paper", ["rl.shipped=always"])
    plain = StageOptions()
    missing = tmp_path / "none"
    assert not use_shipped(quick, plain, missing)  # nothing ships: train
    (tmp_path / "population.json").write_text("{}")
    caplog.set_level("INFO", logger="mjxcoach")
    assert use_shipped(quick, plain, tmp_path)
    (line,) = [r.getMessage() for r in caplog.records]
    assert "using the shipped" in line and "do not apply" not in line  # says so in one line
    caplog.clear()
    # training values set for a run that then loads the shipped population: said, by name
    tuned = config_lib.get_config("quick", ["rl.ppo.learning_rate=0.1", "rl.eval.num_serves=8"])
    assert use_shipped(tuned, plain, tmp_path)
    (line,) = [r.getMessage() for r in caplog.records]
    assert line.endswith("rl.ppo.learning_rate (set here) do not apply to it") and "\n" not in line
    assert not use_shipped(never, plain, tmp_path)
    assert not use_shipped(paper, plain, tmp_path)  # larger presets train
    assert use_shipped(paper, StageOptions(from_checkpoint=True), tmp_path)
    assert use_shipped(always, plain, missing)  # then load_shipped_population says none ships


def test_expert_for_another_observation_layout_is_refused_by_name(tmp_path):
    from mjxcoach.rl import networks, population
    from mjxcoach.rl.atacom import build_env

    config = config_lib.get_config("quick")
    env = build_env(config)
    network = networks.make_network(config.rl, env.action_size)
    old_size = env.observation_size - 4  # an expert trained before the env grew
    params = network.init(jax.random.PRNGKey(0), np.zeros(old_size, np.float32))
    expert = networks.Expert(params, networks.stats_init(old_size))
    member = population.Member("direct", expert, population.member_config(config, "direct"),
                               network)
    population.save(tmp_path, [member], [({}, {})], [0], {})
    with pytest.raises(networks.ExpertError, match=f"observes {old_size} values.*observes "
                       f"{env.observation_size}"):
        population.load_shipped_population(config, tmp_path)
    with pytest.raises(artifacts.ArtifactError, match="no shipped expert population"):
        population.load_shipped_population(config, tmp_path / "none")


def test_a_damaged_checkpoint_is_named_and_the_one_before_resumes(tmp_path):
    from mjxcoach.io.checkpoints import CheckpointError, Checkpoints, load_pytree, save_pytree

    like = {"w": np.zeros(3, np.float32), "step": np.zeros((), np.int32)}
    ckpt = Checkpoints(tmp_path / "ckpt")
    for step in (1, 2):
        ckpt.save(step, {"w": np.full(3, step, np.float32), "step": np.int32(step)})

    def damage(folder):  # a killed write: every file of it cut to nothing
        for f in folder.rglob("*"):
            if f.is_file():
                f.write_bytes(b"")

    damage(tmp_path / "ckpt" / "2")
    with pytest.warns(UserWarning, match=r"damaged checkpoint .*ckpt/2 .*resuming from step 1"):
        step, state = ckpt.restore_latest(like)
    assert step == 1 and state["w"].tolist() == [1.0, 1.0, 1.0]
    damage(tmp_path / "ckpt" / "1")
    with pytest.raises(CheckpointError, match="every checkpoint under .* is damaged"):
        ckpt.restore_latest(like)
    ckpt.close()
    save_pytree(tmp_path / "one", like)
    damage(tmp_path / "one")
    with pytest.raises(CheckpointError, match=r"checkpoint .*one cannot be read"):
        load_pytree(tmp_path / "one", like)


def _states():
    """Two training-state layouts with the same leaves in another field order: restored by
    position, one would load into the other with its fields swapped."""
    from typing import NamedTuple

    from flax import struct

    class Adam(NamedTuple):
        mu: np.ndarray
        nu: np.ndarray

    @struct.dataclass
    class Before:
        params: dict
        opt_state: tuple
        key: np.ndarray
        empty: np.ndarray  # zero-size: never saved (orbax cannot), kept from the state

    @struct.dataclass
    class After:  # fields and optimizer moments reordered, a dict key added
        key: np.ndarray
        opt_state: tuple
        params: dict
        empty: np.ndarray

    class Moments(NamedTuple):
        nu: np.ndarray
        mu: np.ndarray

    return Adam, Before, After, Moments


def test_a_checkpoint_restores_by_field_name_and_refuses_another_layout_naming_it(tmp_path):
    from mjxcoach.io.checkpoints import CheckpointLayoutError, Checkpoints

    Adam, Before, After, Moments = _states()
    w, b = np.arange(6, dtype=np.float32).reshape(2, 3), np.float32([7, 8, 9])
    saved = Before(params={"dense": {"w": w, "b": b}}, opt_state=(Adam(w + 1, w + 2),),
                   key=np.uint32([1, 2]), empty=np.zeros((0, 3), np.float32))
    ckpt = Checkpoints(tmp_path / "ckpt")
    ckpt.save(1, saved)
    zeros = jax.tree.map(np.zeros_like, saved)
    like = After(key=zeros.key, opt_state=(Moments(zeros.opt_state[0].nu,
                                                   zeros.opt_state[0].mu),),
                 params=zeros.params, empty=zeros.empty)
    step, back = ckpt.restore_latest(like)
    assert step == 1 and isinstance(back, After)
    np.testing.assert_array_equal(back.params["dense"]["w"], w)
    np.testing.assert_array_equal(back.opt_state[0].mu, w + 1)  # by name, not by position
    np.testing.assert_array_equal(back.opt_state[0].nu, w + 2)
    np.testing.assert_array_equal(back.key, [1, 2])
    assert back.empty.shape == (0, 3)
    cases = [
        (like.replace(params={"dense": {"w": w, "b": b, "scale": b}}),
         r"has no field params\.dense\.scale \(this state's float32\[3\]\)"),
        (like.replace(params={"dense": {"w": w.T, "b": b}}),
         r"field params\.dense\.w is float32\[2, 3\] there but float32\[3, 2\] in this state"),
        (like.replace(params={"dense": {"w": w}}),
         r"has field params\.dense\.b \(float32\[3\]\), which this state has not"),
        (like.replace(key=np.zeros(2, np.int32)), r"field key is uint32\[2\] there but int32"),
    ]
    for other, message in cases:
        with pytest.raises(CheckpointLayoutError, match=message):
            ckpt.restore_latest(other)
    ckpt.close()
    assert (tmp_path / "ckpt" / "1").is_dir()  # another layout is not damage: nothing moved
    assert not (tmp_path / "ckpt-damaged").exists()


@pytest.mark.parametrize("layout", ["indices", "list"])
def test_a_checkpoint_saved_by_position_still_restores_where_every_leaf_fits(tmp_path, layout):
    """The older layouts: PPO's leaves under 5-digit indices, the VQ-VAE's top-level fields
    as a list."""
    import orbax.checkpoint as ocp

    from mjxcoach.io.checkpoints import CheckpointLayoutError, Checkpoints

    Adam, Before, _, _ = _states()
    w = np.arange(6, dtype=np.float32).reshape(2, 3)
    state = Before(params={"dense": {"w": w, "b": w[0]}}, opt_state=(Adam(w + 1, w + 2),),
                   key=np.uint32([1, 2]), empty=np.zeros((0, 3), np.float32))
    if layout == "indices":
        old = {f"{i:05d}": x for i, x in enumerate(jax.tree.leaves(state)) if np.size(x)}
    else:
        old = [state.params, state.opt_state, state.key]
    with ocp.CheckpointManager(tmp_path / "ckpt") as manager:
        manager.save(3, args=ocp.args.StandardSave(old))
    ckpt = Checkpoints(tmp_path / "ckpt")
    zeros = jax.tree.map(np.zeros_like, state)
    step, back = ckpt.restore_latest(zeros)
    assert step == 3
    jax.tree.map(np.testing.assert_array_equal, back, state)
    with pytest.raises(CheckpointLayoutError, match=r"\(saved by position\): leaf 1 is "
                       r"float32\[2, 3\] there but this state's leaf 1, field params\.dense\.w, "
                       r"is float32\[3, 2\]"):
        ckpt.restore_latest(zeros.replace(params={"dense": {"w": w.T, "b": w[0]}}))
    with pytest.raises(CheckpointLayoutError, match="holds 5 arrays, this state 6"):
        ckpt.restore_latest(zeros.replace(empty=np.zeros(3, np.float32)))  # one more, last
    ckpt.close()


def test_a_saved_pytree_of_another_layout_is_refused_by_field(tmp_path):
    from mjxcoach.io.checkpoints import CheckpointLayoutError, load_pytree, save_pytree

    tree = {"params": {"w": np.ones((4, 8), np.float32)}, "obs_stats": {"n": np.float32(1)}}
    save_pytree(tmp_path / "p", tree)
    assert load_pytree(tmp_path / "p", tree)["params"]["w"].shape == (4, 8)
    wider = {"params": {"w": np.ones((4, 16), np.float32)}, "obs_stats": tree["obs_stats"]}
    with pytest.raises(CheckpointLayoutError, match=r"field params\.w is float32\[4, 8\] there "
                       r"but float32\[4, 16\]"):
        load_pytree(tmp_path / "p", wider)


@pytest.mark.skipif(not SKILLS.exists(), reason="no shipped skill library yet")
def test_a_library_of_another_table_is_refused_or_passed_over_by_field(tmp_path):
    import shutil

    config = config_lib.get_config("quick", ["sim.table.width=1.2"])  # not the shipped table
    assert artifacts.library_table_mismatch(config.sim) == ("table.width", 1.2, 0.72)
    assert artifacts.library_table_mismatch(config_lib.get_config("quick").sim)[0] is None
    folder = tmp_path / "lib"
    shutil.copytree(SKILLS.parent, folder)
    with pytest.raises(artifacts.ArtifactError, match=r"--library .* discovered with "
                       r"sim.table.width=0.72 but this study has sim.table.width=1.2"):
        skills_library.coach_library(config, folder)
    lib, origin = skills_library.find_library(config)  # the shipped one does not fit: synthetic
    assert origin == artifacts.Origin("synthetic", passed_over=(
        "mjxcoach/checkpoints/skills/skills.json", "sim.table.width", 1.2, 0.72))
    assert lib.num_skills == config.teach.library.num_synthetic
