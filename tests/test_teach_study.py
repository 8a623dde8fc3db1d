"""The batched study rollout, its logs and rounds.csv, the learner, and `train.py study`."""

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from linkcheck import broken_links, images_in_tables

from mjxcoach import artifacts, pipeline, sharding
from mjxcoach.config import ConfigError, get_config
from mjxcoach.io import tables
from mjxcoach.io.rundir import open_run_dir
from mjxcoach.sim import analytic
from mjxcoach.skills import library as library_lib
from mjxcoach.skills.library import learner_hitting_states, synthetic_library
from mjxcoach.teach import curricula, learners, power, questionnaires, stage, study, zpdes
from mjxcoach.teach import data as rounds_data
from mjxcoach.teach.config import GROUPS

TINY = {"teach.protocol.practice": 2, "teach.protocol.trial": 8, "teach.protocol.training": 24,
        "teach.protocol.evaluation": 8, "teach.protocol.participants_per_group": 3,
        "teach.power.replications": 2, "teach.power.per_group": (2, 3),
        "teach.library.num_synthetic": 4}


@pytest.fixture(scope="module")
def tiny():
    config = get_config("quick", TINY)
    library = synthetic_library(config.sim, 4, jax.random.PRNGKey(config.seed + 1),
                                config.teach.library.bank_fraction)
    logs, protocol = stage.simulate_replications(config, library, 3, 2, progress=False)
    return config, library, logs, protocol


def test_logs_follow_the_protocol_and_variants(tiny):
    config, library, logs, protocol = tiny
    assert logs.outcome.shape == (2, 12, 42) and logs.mastered.shape == (2, 12, 16)
    stage_ = np.asarray(logs.stage[0])
    np.testing.assert_array_equal(np.bincount(stage_), [2, 8, 24, 8])
    group = np.asarray(logs.group[0])
    training = stage_ == 2
    shown, arm = np.asarray(logs.instruction), np.asarray(logs.arm)
    decomposition = group >= 2
    assert not shown[..., ~training].any() and (arm[..., ~training] == -1).all()
    played = np.asarray(logs.played)
    taught = training & played  # P2C stops once ZPDES has excluded every skill
    np.testing.assert_array_equal(shown[:, decomposition], taught[:, decomposition])
    assert played[:, :, ~training].all() and played[:, group != 3].all()
    assert not shown[:, ~decomposition].any()
    assert (arm[:, group == 0][..., training] == -1).all()  # random: no arm
    partition = arm[:, group == 1][..., training]
    assert ((partition >= 0) & (partition < 16)).all()
    skills = arm[:, group >= 2][taught[:, group >= 2]]
    assert ((skills >= 0) & (skills < 4)).all()
    lo, hi = config.sim.serve.speed_x
    speed = -np.asarray(logs.serve)[..., 0]
    assert ((speed >= lo - 1e-6) & (speed <= hi + 1e-6)).all()


def test_logged_outcomes_are_the_round_model_of_the_logged_strikes(tiny):
    config, _, logs, _ = tiny
    spec = analytic.table_spec(config.sim)
    strike = np.asarray(logs.strike).reshape(-1, 2)
    velocity = strike[:, 1:2] * np.stack([np.cos(strike[:, 0]), np.sin(strike[:, 0])], -1)
    again = jax.vmap(analytic.round_outcome, (None, 0, 0))(
        spec, jnp.asarray(logs.serve).reshape(-1, 2), jnp.asarray(velocity))
    played = np.asarray(logs.played).ravel()
    missed = np.asarray(logs.missed).ravel()  # a missed puck fails whatever the strike
    assert not np.asarray(logs.outcome).ravel()[missed].any()
    hit = played & ~missed
    np.testing.assert_array_equal(np.asarray(again)[hit], np.asarray(logs.outcome).ravel()[hit])
    assert 0.05 < np.asarray(logs.outcome).mean() < 0.95


def test_rounds_csv_round_trip_reproduces_the_outcomes(tiny, tmp_path):
    _, _, logs, _ = tiny
    one = jax.tree.map(lambda x: np.asarray(x)[1], logs)
    frame = rounds_data.logs_to_frame(one)
    assert list(frame.columns[:9]) == list(rounds_data.ROUND_COLUMNS)
    path = tmp_path / "rounds.csv"
    frame.to_csv(path, index=False)
    table = study.participant_table(rounds_data.load_rounds(path))
    out = study.outcomes(one)
    np.testing.assert_allclose(table["improvement"], out.improvement, atol=1e-6)
    np.testing.assert_array_equal(table["mastered"], out.mastered)
    np.testing.assert_array_equal(table["trained_arms"], out.trained_arms)
    assert table["group"].tolist() == [GROUPS[g] for g in np.asarray(one.group)]


def test_mastery_counts_three_in_a_row_per_arm():
    rows = pd.DataFrame({
        "participant": "p1", "group": "play_to_coach", "stage": "training",
        "round": np.arange(1, 10),
        "skill": ["skill00", "skill01", "skill00", "skill00", "skill01", "skill01", "skill02",
                  "skill01", "skill02"],
        "outcome": [1, 1, 1, 1, 0, 1, 1, 1, 1]})
    # skill00: 1,1,1 -> mastered; skill01: 1,0,1,1 -> not; skill02: 1,1 -> not
    assert study._mastered(rows) == (1, 3)


@pytest.mark.parametrize("column, value, needle", [  # frame.loc[2] is line 4 (header: line 1)
    ("group", "control", "line 4, column 'group': 'control'"),
    ("stage", "warmup", "line 4, column 'stage': 'warmup'"),
    ("outcome", "2", "line 4, column 'outcome': '2' must be 0 or 1"),
    ("round", "x", "line 4, column 'round'"),
    ("serve_vx", "fast", "line 4, column 'serve_vx'"),
])
def test_rounds_csv_errors_name_line_and_column(tiny, tmp_path, column, value, needle):
    _, _, logs, _ = tiny
    frame = rounds_data.logs_to_frame(jax.tree.map(lambda x: np.asarray(x)[0], logs)).astype(str)
    frame.loc[2, column] = value
    frame.to_csv(tmp_path / "r.csv", index=False)
    with pytest.raises(rounds_data.DataError) as err:
        rounds_data.load_rounds(tmp_path / "r.csv")
    assert needle in str(err.value)
    frame.drop(columns="outcome").to_csv(tmp_path / "r.csv", index=False)
    with pytest.raises(rounds_data.DataError, match="missing column"):
        rounds_data.load_rounds(tmp_path / "r.csv")


def _rounds(per_group=2):
    """A small valid rounds table (strings), per participant: trial, 2 training, evaluation.

    Training: random a random serve; partition bin03; the others skill01 with the arrow.
    Outcomes: trial 0, training 1 1, evaluation 1 -> improvement 1 for everyone.
    """
    rows = []
    for group in GROUPS:
        decomposition, _ = curricula.FACTORS[group]
        skill = "" if group == "random" else ("skill01" if decomposition else "bin03")
        for j in range(per_group):
            plan = [("trial", "", 0, 0)] + [("training", skill, int(decomposition), 1)] * 2 + [
                ("evaluation", "", 0, 1)]
            for number, (stage_, arm, shown, outcome) in enumerate(plan, start=1):
                rows.append({"participant": f"{group}{j}", "group": group, "stage": stage_,
                             "round": number, "serve_vx": -0.6, "serve_vy": 0.1, "skill": arm,
                             "instruction": shown, "outcome": outcome})
    return pd.DataFrame(rows).astype(str)


def test_small_rounds_csv_loads_to_the_hand_counted_table(tmp_path):
    _rounds().to_csv(tmp_path / "r.csv", index=False)
    table = study.participant_table(rounds_data.load_rounds(tmp_path / "r.csv"))
    assert table["improvement"].tolist() == [1.0] * 8
    # one arm trained per taught participant, none for Random; two successes: not mastered
    assert table["trained_arms"].tolist() == [0, 0] + [1] * 6
    assert table["mastered"].tolist() == [0] * 8


def _edit(line, **values):
    """Edit: set ``values`` on the row at CSV line ``line`` (the header is line 1)."""
    def edit(frame):
        for column, value in values.items():
            frame.loc[line - 2, column] = value
        return frame
    return edit


def _drop(group, keep=0):
    def edit(frame):
        rows = frame.index[frame["group"] == group]
        return frame.drop(rows[4 * keep:])  # 4 rounds per participant
    return edit


# lines of _rounds(): 2-9 random, 10-17 partition, 18-25 random_skill, 26-33 play_to_coach;
# each participant's rounds are trial, training, training, evaluation
@pytest.mark.parametrize("edit, needle", [
    (_edit(3, skill="skill01"), "line 3, column 'skill': 'skill01' given in the random group"),
    (_edit(11, skill="skill01"),
     "line 11, column 'skill': 'skill01' in the partition group: must be empty or bin + a number"),
    (_edit(27, skill="bin03"),
     "line 27, column 'skill': 'bin03' in the play_to_coach group: must be empty or skill"),
    (_edit(2, skill="skill01"), "line 2, column 'skill': 'skill01' given in the trial stage"),
    (_edit(4, instruction="1"), "line 4, column 'instruction': 1 in the random group"),
    (_edit(12, instruction="1"), "line 12, column 'instruction': 1 in the partition group"),
    (_edit(21, instruction="1"), "line 21, column 'instruction': 1 in the evaluation stage"),
    (_edit(5, round="2"), "line 5, column 'round': participant 'random0' has round 2 twice "
                          "(lines 3 and 5)"),
    (_drop("partition"), "column 'group': the 2x2 analysis needs at least 2 participants in "
                         "each of the groups random, partition, random_skill, play_to_coach; "
                         "partition has 0"),
    (_drop("random", keep=1), "; random has 1"),
])
def test_inconsistent_rounds_are_errors_naming_line_and_column(tmp_path, edit, needle):
    frame = edit(_rounds())
    path = tmp_path / "r.csv"
    frame.to_csv(path, index=False)
    with pytest.raises(rounds_data.DataError) as err:
        rounds_data.load_rounds(path)
    assert needle in str(err.value) and str(err.value).startswith(f"{path}: ")


@pytest.mark.parametrize("edit, needle", [
    (None, None),
    (_edit(9, round=" +1"), "line 9, column 'round': participant 'random1' has round 1 twice "
                            "(lines 6 and 9)"),  # across chunks of 3 rows
    (_edit(13, group="random"), "line 13, column 'group': participant 'partition0' is already "
                                "in group 'partition'"),
    (_edit(14, serve_vx="1_0", outcome="2"), "line 14, column 'outcome': '2' must be 0 or 1"),
    (_edit(7, round="2.0"), "line 7, column 'round': '2.0' must be an integer >= 1"),
])
def test_rounds_read_in_chunks_as_in_one_piece(tmp_path, monkeypatch, edit, needle):
    """Rows checked 3 at a time (the state across chunks: groups, round numbers) give the same
    table or the same first error as the file in one piece."""
    frame = _rounds() if edit is None else edit(_rounds())
    path = tmp_path / "r.csv"
    frame.to_csv(path, index=False)
    outcomes = []
    for rows in (3, 10_000):
        monkeypatch.setattr(tables, "CHUNK_ROWS", rows)
        try:
            outcomes.append(rounds_data.load_rounds(path))
        except rounds_data.DataError as err:
            outcomes.append(str(err))
    if needle is None:
        pd.testing.assert_frame_equal(outcomes[0], outcomes[1])
        assert outcomes[0]["round"].tolist() == [1, 2, 3, 4] * 8
        assert outcomes[0]["serve_vx"].dtype == float and outcomes[0]["outcome"].dtype == int
    else:
        assert outcomes[0] == outcomes[1] and needle in outcomes[0], outcomes


def test_rounds_line_numbers_count_blank_lines(tmp_path):
    path = tmp_path / "r.csv"
    _rounds().to_csv(path, index=False)
    lines = path.read_text().splitlines(keepends=True)
    lines[9] = lines[9].replace(",partition,", ",control,")  # line 10
    path.write_text("".join(lines[:5] + ["\n", " , \n"] + lines[5:]))  # now line 12
    with pytest.raises(rounds_data.DataError, match="line 12, column 'group': 'control'"):
        rounds_data.load_rounds(path)


@pytest.mark.parametrize("load", [rounds_data.load_rounds, questionnaires.load])
@pytest.mark.parametrize("content, needle", [
    (b"", "empty file; expected a header line with participant, group"),
    (b'participant,group\n"p1,random\n', "not a readable CSV (Error tokenizing data"),
    (b"participant,group\n\xff\xfe,random\n", "not a UTF-8 text file (invalid start byte"),
    (None, "no such file"),
    ("folder", "cannot be read"),
])
def test_unreadable_csv_is_a_one_line_data_error(tmp_path, load, content, needle):
    path = tmp_path / "data.csv"
    if content == "folder":
        path.mkdir()
    elif content is not None:
        path.write_bytes(content)
    with pytest.raises(rounds_data.DataError) as err:
        load(path)
    message = str(err.value)
    assert message.startswith(f"{path}: ") and needle in message and "\n" not in message


@pytest.mark.parametrize("load, columns", [(rounds_data.load_rounds, rounds_data.ROUND_COLUMNS),
                                           (questionnaires.load, questionnaires.COLUMNS)])
def test_a_first_row_longer_than_the_header_is_named(tmp_path, load, columns):
    # pandas would read its extra fields as an index and shift every column
    path = tmp_path / "data.csv"
    path.write_text(",".join(columns) + "\n" + ",".join(["1"] * (len(columns) + 2)) + "\n")
    with pytest.raises(rounds_data.DataError, match=f"line 2 has {len(columns) + 2} fields, more "
                                                    f"than the header's {len(columns)}$"):
        load(path)


def _answers_lines():
    """A valid questionnaires CSV, as lines: two participants per group."""
    return [",".join(questionnaires.COLUMNS)] + [
        f"p{i},{g}," + ",".join(["50"] * 6 + ["3"] * 10 + ["4"] * 4)
        for i, g in enumerate(GROUPS * 2)]


@pytest.mark.parametrize("load, lines", [
    (rounds_data.load_rounds, lambda: _rounds().to_csv(index=False).splitlines()),
    (questionnaires.load, _answers_lines),
])
@pytest.mark.parametrize("line", [2, 3, 5])
def test_a_row_longer_than_the_header_is_an_error_naming_its_line(tmp_path, load, lines, line):
    """A valid file loads; the same file with one field added to one row (the first one too:
    pandas would take one extra field as an index) is an error naming that line."""
    path = tmp_path / "data.csv"
    rows = lines()
    path.write_text("\n".join(rows) + "\n")
    assert len(load(path)) == len(rows) - 1
    fields = rows[0].count(",") + 1
    rows[line - 1] += ",extra"
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(rounds_data.DataError) as err:
        load(path)
    assert str(err.value) == (f"{path}: line {line} has {fields + 1} fields, more than the "
                              f"header's {fields}")


def test_bad_questionnaires_fail_before_the_study_is_simulated(tmp_path, monkeypatch):
    def simulate(*args, **kwargs):
        raise AssertionError("simulated a study before reading --questionnaires")

    monkeypatch.setattr(power, "run_sweep", simulate)
    config = get_config("quick", TINY)
    path = tmp_path / "answers.csv"
    path.write_text("participant,group\np1,random\n")
    run = open_run_dir(tmp_path / "run", config)
    with pytest.raises(ConfigError, match=f"{path}: missing column.*tlx_mental"):
        stage.run(config, run, pipeline.StageOptions(questionnaires=str(path)))
    _rounds().to_csv(tmp_path / "rounds.csv", index=False)  # --data: nothing written either
    with pytest.raises(ConfigError, match="missing column"):
        stage.run(config, run, pipeline.StageOptions(data=str(tmp_path / "rounds.csv"),
                                                     questionnaires=str(path)))
    assert not (run.path / "rounds.csv").exists()


def test_study_library_teaches_the_named_library(tmp_path, monkeypatch, capsys):
    """``train.py study --library PATH`` simulates with that skills.json (not the one
    find_library would give); a missing one, another stage and --data alone are one-line
    exit-2 errors."""
    from mjxcoach import cli

    config = get_config("quick", TINY)
    mine = synthetic_library(config.sim, 3, jax.random.PRNGKey(7), 0.5)
    found, _ = library_lib.find_library(config)
    assert found.num_skills != 3
    path = tmp_path / "lib" / "skills.json"
    library_lib.save_json(mine, path, analytic.table_spec(config.sim))
    taught = []

    class Stop(Exception):
        pass

    def simulate(config, library, devices):  # the library the study would simulate with
        taught.append(library)
        raise Stop

    monkeypatch.setattr(stage, "_simulate", simulate)
    for i, given in enumerate((path, path.parent)):
        with pytest.raises(Stop):
            cli.main(["study", "--library", str(given), "--run-dir", str(tmp_path / f"r{i}")])
        np.testing.assert_allclose(np.asarray(taught[-1].s_h), np.asarray(mine.s_h), atol=1e-6)
        assert taught[-1].num_skills == 3
    for args, needle in [
            (["study", "--library", str(tmp_path / "none")], f"--library {tmp_path / 'none'}: "
             "no skills.json there"),
            (["skills", "--library", str(path)], "--library (the skill library to "
             "teach: a skills.json or the folder holding it) is read only by the study stage"),
            (["study", "--library", str(path), "--data", str(path)],
             "--library (the skill library to teach) is read by a simulated study or by --fit")]:
        capsys.readouterr()
        with pytest.raises(SystemExit) as exit_:
            cli.main([*args, "--run-dir", str(tmp_path / "bad")])
        lines = capsys.readouterr().err.strip().splitlines()
        assert exit_.value.code == 2 and len(lines) == 1 and needle in lines[0], lines
    assert len(taught) == 2


def test_chunk_changes_the_calls_not_the_replications(monkeypatch):
    """``teach.power.chunk``: R studies in compiled calls of ``chunk`` (0: one call); study r
    has the same key whatever the chunk (a stand-in study: no compilation of the real one)."""
    traces, starts = [], []

    def make_study(config, library, protocol, round_fn=None):
        def simulate(key):
            traces.append(key.shape)
            return jax.random.uniform(key, (3,))
        return simulate

    def tqdm(chunks, **kwargs):  # the loop over calls: one start per compiled call
        starts.append(list(chunks))
        return chunks

    monkeypatch.setattr(study, "make_study", make_study)
    monkeypatch.setattr(sharding, "tqdm", tqdm)
    config = get_config("quick", TINY)
    assert config.teach.power.chunk == 25
    results = {}
    for chunk, want_starts in [(0, [0]), (1, [0, 1, 2, 3, 4]), (2, [0, 2, 4]), (3, [0, 3]),
                               (5, [0]), (9, [0]), (None, [0])]:  # None: teach.power.chunk
        traces.clear()
        starts.clear()
        logs, _ = stage.simulate_replications(config, None, 3, 5, chunk=chunk, progress=False)
        results[chunk] = np.asarray(logs)
        assert results[chunk].shape == (5, 3)
        assert starts == [want_starts], chunk
        assert len(traces) == 1  # the last call is padded to the chunk, not retraced
    for chunk, values in results.items():
        np.testing.assert_array_equal(values, results[0], err_msg=f"chunk={chunk}")
    assert len(np.unique(results[0][:, 0])) == 5  # distinct keys per replication
    with pytest.raises(ValueError, match="chunk=-1"):
        stage.simulate_replications(config, None, 3, 5, chunk=-1, progress=False)


def test_training_ends_when_zpdes_runs_out_of_skills(tiny):
    config, library, _, _ = tiny
    teacher = curricula.make_teacher("play_to_coach", library, curricula.serve_range(config.sim))

    def step(state, key):  # always succeed: each of the 4 skills leaves Omega after 4 tries
        k1, k2 = jax.random.split(key)
        lesson = teacher.select(state, k1)
        return teacher.update(state, lesson, jnp.float32(1.0), k2), lesson.played

    _, played = jax.lax.scan(step, teacher.init(jax.random.PRNGKey(0)),
                             jax.random.split(jax.random.PRNGKey(1), 20))
    assert np.asarray(played).tolist() == [True] * 16 + [False] * 4


@pytest.mark.parametrize("lookahead", [2, 3, 5])
def test_speculative_blocks_equal_the_sequential_scan(lookahead):
    """Blocks of L rounds (every outcome branch proposed, one call of the round model per
    block) give the sequential scan's carry and logs exactly, tails included (11 rounds)."""

    def propose(carry, x):
        count, acc = carry
        return acc + x, x

    def commit(carry, x, hit):
        count, acc = carry
        acc = 0.5 * acc + jnp.where(hit, x, -x)
        return (count + hit.astype(jnp.int32), acc), (hit, acc)

    sizes = []

    def play(query):  # the round model: an outcome that depends on everything before
        sizes.append(query.shape[0])
        return jnp.sin(1000.0 * query) > 0

    def step(carry, x):
        query, pending = propose(carry, x)
        return commit(carry, pending, play(query[None])[0])

    xs = jax.random.normal(jax.random.PRNGKey(0), (11,))
    carry0 = (jnp.zeros((), jnp.int32), jnp.zeros(()))
    want_carry, want_logs = jax.lax.scan(step, carry0, xs)
    sizes.clear()
    carry, logs = jax.jit(lambda c, x: study.speculative_scan(propose, commit, play, c, x,
                                                              lookahead))(carry0, xs)
    rest = 11 % lookahead
    assert sizes == [2 ** lookahead - 1] + ([2 ** rest - 1] if rest else [])
    for got, want in zip(jax.tree.leaves((carry, logs)), jax.tree.leaves((want_carry,
                                                                          want_logs))):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert 0 < int(carry[0]) < 11  # both outcomes occur, so the path really branches


def test_study_lookahead_is_checked():
    with pytest.raises(ConfigError, match=r"teach\.rounds\.lookahead"):
        get_config("quick", {"teach.rounds.lookahead": 0})


def test_vmapped_zpdes_sweep_matches_separate_studies():
    """One compiled call over two ZPDES settings = two studies built from those configs."""
    protocol = study.Protocol(practice=1, trial=2, training=10, evaluation=2,
                              participants_per_group=1)
    maxima = dict(max_zone_size=5, max_window=4, max_tau=3)  # shapes (and random draws) agree
    settings = [(5, 4, 3, 0.2), (3, 2, 2, 5.0)]  # (zone_size, window, tau, temperature)
    configs = [get_config("quick", {**TINY, "teach.zpdes.zone_size": n, "teach.zpdes.window": d,
                                    "teach.zpdes.tau": tau, "teach.zpdes.temperature": temp})
               for n, d, tau, temp in settings]
    library = synthetic_library(configs[0].sim, 4, jax.random.PRNGKey(1))
    key = jax.random.PRNGKey(2)
    separate = [jax.jit(study.make_study(c, library, protocol, **maxima))(key) for c in configs]
    sweep = zpdes.zpdes_params(*(jnp.asarray(col) for col in zip(*settings)))
    simulate = study.make_study(configs[0], library, protocol, **maxima)
    swept = jax.jit(jax.vmap(simulate, in_axes=(None, 0)))(key, sweep)
    for i, one in enumerate(separate):
        for field, want in one._asdict().items():
            np.testing.assert_array_equal(np.asarray(getattr(swept, field))[i], want,
                                          err_msg=f"setting {i}, {field}")
    bandit = np.isin(np.asarray(separate[0].group), [1, 3])
    assert not np.array_equal(np.asarray(separate[0].arm)[bandit],
                              np.asarray(separate[1].arm)[bandit])  # the settings matter
    with pytest.raises(ConfigError, match="teach.zpdes.zone_size=5 .* max_zone_size=3"):
        study.make_study(configs[0], library, protocol, max_zone_size=3)


def test_learner_follows_instruction_and_learns_from_success(tiny):
    config, library, _, _ = tiny
    spec = analytic.table_spec(config.sim)
    inner = learners.make_strategy_learner(spec, curricula.serve_range(config.sim), 5, 100)
    learner = learners.Learner(inner.init, jax.jit(inner.act), jax.jit(inner.update))
    params = learners.sample_params(jax.random.PRNGKey(0), config.teach.learner.strategy, 1)
    params = jax.tree.map(lambda x: x[0], params)._replace(
        motor_noise=jnp.float32(1e-6), exploration=jnp.float32(1e-6),
        speed_noise=jnp.float32(1e-6), trust=jnp.float32(1.0), miss=jnp.float32(1e-6),
        copying=jnp.float32(0.0), reading_noise=jnp.float32(1e-7))
    state = learner.init(params, jax.random.PRNGKey(1))
    serve = library.s0[0, 2:4]
    s_h = library.s_h[0]
    shown = learners.Instruction(jnp.bool_(True), s_h, library.family[0])
    strike = learner.act(state, serve, shown, jax.random.PRNGKey(2))
    # it reads the picture from its own contact point: the drawn family played from there at
    # the arrow's speed (skills.library.learner_hitting_states), which scores
    executed = np.asarray(learner_hitting_states(spec, library)[0])
    assert float(strike.angle) == pytest.approx(float(np.arctan2(executed[3], executed[2])),
                                                abs=1e-4)
    assert float(strike.speed) == pytest.approx(float(jnp.linalg.norm(s_h[2:])), rel=1e-4)
    assert bool(analytic.round_outcome(spec, serve, strike.velocity))
    hidden = learners.Instruction(jnp.bool_(False), s_h)
    before = learner.act(state, serve, hidden, jax.random.PRNGKey(3))
    target = learners.Strike(before.angle + 0.05, before.speed)
    after_fail = learner.update(state, serve, target, jnp.bool_(False), hidden)
    after_win = learner.update(state, serve, target, jnp.bool_(True), hidden)
    a_fail = learner.act(after_fail, serve, hidden, jax.random.PRNGKey(3)).angle
    a_win = learner.act(after_win, serve, hidden, jax.random.PRNGKey(3)).angle
    assert float(a_fail) == pytest.approx(float(before.angle), abs=1e-5)
    assert 0 < float(a_win - before.angle) <= 0.05 + 1e-6
    trusted = learner.update(state, serve, strike, jnp.bool_(True), shown)
    assert float(trusted.trust) == pytest.approx(1.0)
    assert bool(strike.followed)  # trust 1: the learner follows the arrow


def test_trust_changes_only_when_the_instruction_is_followed(tiny):
    """Issue 5: trust changes when *following* an instruction succeeds or fails (closed form:
    + gain (1 - trust) after a success, - loss trust after a failure); not when it is ignored
    or not shown. Following is what the recording shows: the strike plays the shown family."""
    config, library, _, _ = tiny
    spec = analytic.table_spec(config.sim)
    learner = learners.make_strategy_learner(spec, curricula.serve_range(config.sim), 5, 100)
    params = jax.tree.map(lambda x: x[0], learners.sample_params(
        jax.random.PRNGKey(0), config.teach.learner.strategy, 1))._replace(
        trust=jnp.float32(0.5), trust_gain=jnp.float32(0.2), trust_loss=jnp.float32(0.4))
    state = learner.init(params, jax.random.PRNGKey(1))
    serve, s_h = library.s0[0, 2:4], library.s_h[0]
    shown, hidden = (learners.Instruction(jnp.bool_(b), s_h, library.family[0])
                     for b in (True, False))
    angles = np.asarray(analytic.family_angles(spec, analytic.serve_to_hit(spec, serve).position))
    other = (int(library.family[0]) + 1) % 3
    strike = learners.Strike(jnp.float32(angles[int(library.family[0])]), jnp.float32(1.0))
    ignored = strike._replace(angle=jnp.float32(angles[other]))  # another family
    update = jax.jit(learner.update)
    trust = {name: float(update(state, serve, s, jnp.bool_(ok), i).trust)
             for name, (s, ok, i) in {"win": (strike, True, shown), "lose": (strike, False, shown),
                                      "ignored": (ignored, True, shown),
                                      "hidden": (strike, True, hidden)}.items()}
    assert trust["win"] == pytest.approx(0.5 + 0.2 * 0.5)
    assert trust["lose"] == pytest.approx(0.5 - 0.4 * 0.5)
    assert trust["ignored"] == pytest.approx(0.5) and trust["hidden"] == pytest.approx(0.5)
    # act follows with probability trust, and says so
    keys = jax.random.split(jax.random.PRNGKey(4), 400)
    followed = jax.vmap(lambda k: learner.act(state, serve, shown, k).followed)(keys)
    assert 0.4 < float(followed.mean()) < 0.6
    assert not bool(jax.vmap(lambda k: learner.act(state, serve, hidden, k).followed)(keys).any())


def test_study_stage_writes_files_and_reanalyses_its_own_csv(tiny, tmp_path):
    config = get_config("quick", TINY)
    run = open_run_dir(tmp_path / "sim", config)
    section = stage.run(config, run, pipeline.StageOptions())
    for name in ("rounds.csv", "summary.csv", "anova.csv", "tukey.csv", "mastered.csv",
                 "mastered_test.csv", "power.csv", "power_n80.csv", "sensitivity.csv",
                 "paper_vs_simulated.csv", "figures/improvement.png", "figures/power.png",
                 "figures/learning_curves.png", "figures/skill_selection.png"):
        assert (run.path / name).exists(), name
    assert broken_links(section, run.path) == []
    assert images_in_tables(section) == []  # every figure a figure, not a table row
    # power and sensitivity for both learner theories, the study's own first
    power_rows = pd.read_csv(run.path / "power.csv")
    assert power_rows["learner"].unique().tolist() == ["strategy", "motor"]
    assert "Sensitivity" in section and "80 % power" in section
    # the library: the shipped mjxcoach/checkpoints/skills/ once it ships, else a synthetic one
    expected = ("skills/skills.json" if artifacts.shipped("skills/skills.json").exists()
                else "synthetic library")
    assert expected in section and "figures/improvement.png" in section
    anova = pd.read_csv(run.path / "anova.csv")
    assert list(anova.columns) == ["effect", "F", "df1", "df2", "p", "eta2", "difference",
                                   "cohens_d", "note"]
    versus = pd.read_csv(run.path / "paper_vs_simulated.csv")
    assert set(versus["measure"]) == {"decomposition", "bandit", "decomposition:bandit",
                                      "mastered"} and "Paper vs simulated" in section
    assert anova["df2"].tolist() == [8, 8, 8]  # 12 participants, 4 cells
    # answers from 2 of the 3 participants of each group (each in the group they played in)
    played = pd.read_csv(run.path / "rounds.csv").groupby("participant")["group"].first()
    who = pd.concat([played[played == g].iloc[:2] for g in GROUPS])
    answers = pd.DataFrame({"participant": who.index, "group": who.to_numpy()})
    for column, (lo, hi) in questionnaires.RANGES.items():
        answers[column] = np.random.default_rng(0).integers(lo, hi + 1, 8)
    answers.to_csv(tmp_path / "answers.csv", index=False)
    # answers of someone who played no rounds, or in another group, are refused, naming them
    for i in range(2):
        wrong = answers.copy()
        if i == 0:
            wrong.loc[0, "participant"] = "stranger"
        else:  # the first random and the first partition participant swap groups
            wrong.loc[[0, 2], "group"] = [GROUPS[1], GROUPS[0]]
        wrong.to_csv(tmp_path / f"wrong{i}.csv", index=False)
        with pytest.raises(ConfigError, match="stranger' has no rounds" if i == 0 else
                           f"participant '{who.index[0]}' is in group {GROUPS[1]} there but in "
                           f"{GROUPS[0]} in --data"):
            stage.run(config, open_run_dir(tmp_path / f"w{i}", config), pipeline.StageOptions(
                data=str(run.path / "rounds.csv"), questionnaires=str(tmp_path / f"wrong{i}.csv")))
    again = open_run_dir(tmp_path / "data", config)
    section = stage.run(config, again, pipeline.StageOptions(
        data=str(run.path / "rounds.csv"), questionnaires=str(tmp_path / "answers.csv")))
    pd.testing.assert_frame_equal(pd.read_csv(again.path / "anova.csv"), anova)
    assert "real study data" in section and "NASA-TLX" in section
    q_anova = pd.read_csv(again.path / "questionnaire_anova.csv")
    assert set(q_anova["measure"]) == {"nasa_tlx", "sus", "mdmt_capability"}
    q_tukey = pd.read_csv(again.path / "questionnaire_tukey.csv")
    assert set(q_tukey["measure"]) == set(q_anova["measure"]) and "cohens_d" in q_tukey
    with pytest.raises(ConfigError, match="no such file"):
        stage.run(config, open_run_dir(tmp_path / "x", config),
                  pipeline.StageOptions(data=str(tmp_path / "nope.csv")))


@pytest.mark.skipif(not artifacts.shipped("skills/skills.json").exists(),
                    reason="no shipped skill library yet")
def test_shipped_library_only_for_its_own_table():
    """The shipped skills hold serves and hitting states of the paper's table: a study on the
    Air Hockey Challenge table falls back to the synthetic library and says why."""
    from mjxcoach.teach import report

    lib, origin = library_lib.find_library(get_config("quick"))
    assert origin.kind == "shipped" and origin.path == artifacts.shipped("skills/skills.json")
    assert report.library_origin(origin) == "`mjxcoach/checkpoints/skills/skills.json`"
    ahc = get_config("quick", ["sim.table=ahc"])
    lib, origin = library_lib.find_library(ahc)
    assert origin.kind == "synthetic" and origin.passed_over[1:] == ("sim.table.length", 1.948,
                                                                       1.6)
    assert report.library_origin(origin) == (
        "the synthetic library (the shipped `mjxcoach/checkpoints/skills/skills.json` was "
        "discovered with sim.table.length=1.6, this run has sim.table.length=1.948; "
        "`mjxcoach.skills.library`)")
    assert lib.num_skills == ahc.teach.library.num_synthetic
