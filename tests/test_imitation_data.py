"""RUBI data side: the coded-sessions loader's errors and fixes, the triad simulator's rules, the
kernel features of both shapes (against a brute-force loop and by hand, and online ==
offline)."""

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from mjxcoach.config import get_config
from mjxcoach.imitation import data, features, loop, triad
from mjxcoach.imitation.data import DataError


@pytest.fixture(scope="module")
def cohort():
    c = get_config("quick").imitation
    return c, *triad.simulate_cohort(c, jax.random.key(3))


def _csv(tmp_path, rows, name="s.csv"):
    df = pd.DataFrame(rows, columns=list(data.COLUMNS))
    path = tmp_path / name
    df.to_csv(path, index=False)
    return path


def _row(child="a", session=1, t=0, **on):
    r = {"child_id": child, "session_id": session, "t": t}
    r.update({ch: int(on.get(ch, 0)) for ch in data.CHANNELS})
    return r


def test_round_trip_and_mapping(tmp_path, cohort):
    _, sessions, _ = cohort
    path = data.write_sessions(tmp_path / "cohort.csv", sessions)
    back, info = data.load_sessions(path)
    for a, b in zip(sessions, back):
        np.testing.assert_array_equal(a, b)
    assert info.num_teacher_conflicts == 0 and len(info.child_ids) == 8
    # hand-coded seconds: robot name alone -> joint repeat, teacher none; teacher hint + robot
    # name -> joint hint (the teacher's action wins), robot still says the name
    rows = [_row(t=0, robot_name=1), _row(t=1, teacher_hint=1, robot_name=1),
            _row(t=2, teacher_repeat=1, robot_name=1), _row(t=3, child_right=1)]
    s, info = data.load_sessions(_csv(tmp_path, rows))
    np.testing.assert_array_equal(s.action[0, :4], [data.REPEAT, data.HINT, data.REPEAT,
                                                   data.NONE])
    np.testing.assert_array_equal(s.teacher_action[0, :4], [data.NONE, data.HINT, data.REPEAT,
                                                           data.NONE])
    assert s.observations[0, 3, 0] == 1 and s.mask[0].sum() == 4 and s.mask.shape[1] == 60
    assert info.num_robot_overlaps == 1


@pytest.mark.parametrize("rows, match", [
    ([_row(t=0), _row(t=1, child_far=2)], r"line 3, column child_far: value '2' is not 0 or 1"),
    ([_row(t=0), _row(t=1), _row(t=1)], r"lines 3 and 4, column t: second 1 .* coded twice"),
    ([_row(t=0), _row(t=1), _row(t=3)], r"line 4, column t: .* jumps from second 1 to 3"),
    ([_row(t=0), _row(t=0.5)], r"line 3, column t: value '0.5' is not a whole number"),
    ([_row(t=0), _row(t=1e30)], r"line 3, column t: value '1e\+30' is not a whole number"),
])
def test_loader_errors_name_line_and_column(tmp_path, rows, match):
    with pytest.raises(DataError, match=match):
        data.load_sessions(_csv(tmp_path, rows))


def test_unreadable_files_are_one_line_errors_naming_the_schema(tmp_path):
    (tmp_path / "empty.csv").write_text("")
    (tmp_path / "latin1.csv").write_bytes(",".join(data.COLUMNS).encode() + b"\n\xe9\n")
    for name, match in [("empty.csv", f"empty file; expected a header line with "
                                      f"{', '.join(data.COLUMNS)}"),
                        ("latin1.csv", "not a UTF-8 text file"), ("none.csv", "no such file")]:
        with pytest.raises(DataError, match=match) as err:
            data.load_sessions(tmp_path / name)
        assert "\n" not in str(err.value)


def test_loader_missing_columns_and_conflicts(tmp_path):
    path = tmp_path / "bad.csv"
    pd.DataFrame([_row()]).drop(columns=["child_far", "robot_name"]).to_csv(path, index=False)
    with pytest.raises(DataError, match="missing column.*child_far, robot_name"):
        data.load_sessions(path)
    rows = [_row(t=0, teacher_repeat=1, teacher_feedback=1), _row(t=1, teacher_ask=1),
            _row(t=2, teacher_ask=1, teacher_hint=1)]
    path = _csv(tmp_path, rows)
    with pytest.raises(DataError, match="line 2, columns teacher_repeat, teacher_feedback"):
        data.load_sessions(path, strict=True)
    with pytest.warns(UserWarning, match="2 second"):
        s, info = data.load_sessions(path)
    assert info.num_teacher_conflicts == 2 and info.conflict_rows == (2, 4)
    np.testing.assert_array_equal(s.teacher_action[0, :3], [data.FEEDBACK, data.ASK, data.HINT])
    # a row with an extra field: one line naming it
    path.write_text(path.read_text().rstrip("\n") + ",1\n")
    with pytest.raises(DataError) as err:
        data.load_sessions(path)
    assert "line 4" in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("kernel", features.KERNELS)
def test_features_brute_force_and_online(cohort, kernel):
    _, sessions, _ = cohort
    s = data.Sessions(*map(jnp.asarray, sessions))
    f = np.asarray(features.session_features(s, kernel=kernel))
    x = np.asarray(features.channels(s.observations, s.action))
    assert f.shape == (8, x.shape[1], 128)
    n = 2
    for t in (0, 1, 7, 40, 133):
        for c in range(8):
            for w in (1, 4, 16):
                past = x[n, max(t - w, 0):t, c]
                # hand rule: mean (box) or max (any) of the strictly past w seconds, zeros
                # before the start
                want = past.sum() / w if kernel == "box" else float(past.max(initial=0.0))
                assert f[n, t, c * 16 + w - 1] == pytest.approx(want, abs=1e-6)
    # the deployed robot's online buffer gives the same features
    buf = jnp.zeros((16, 8))
    for t in range(30):
        np.testing.assert_allclose(
            np.asarray(features.features_from_buffer(buf, kernel=kernel)), f[n, t], atol=1e-6)
        buf = features.push(buf, jnp.asarray(x[n, t]))


def test_kernels_by_hand():
    # events at seconds 0 and 2; at t = 4 the last 4 s (0..3) hold both, the last 2 s (2, 3) one
    x = jnp.zeros((6, 1)).at[0, 0].set(1.0).at[2, 0].set(1.0)
    box = np.asarray(features.history_features(x, 4, "box"))
    anyk = np.asarray(features.history_features(x, 4, "any"))
    np.testing.assert_allclose(box[4], [0.0, 0.5, 1 / 3, 0.5])
    np.testing.assert_allclose(anyk[4], [0.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(anyk[1], [1.0, 1.0, 1.0, 1.0])  # t = 1 sees second 0 only
    with pytest.raises(ValueError, match="kernel 'gauss': must be one of box, any"):
        features.kernel_bank(4, "gauss")


def test_triad_rules(cohort):
    c, s, truth = cohort
    m = s.mask
    # the teacher acts only where she wants an action the robot is not taking
    want = truth.desired_action
    acts = s.teacher_action != data.NONE
    np.testing.assert_array_equal(acts[m], ((want != data.NONE) & (want != s.robot_action))[m])
    np.testing.assert_array_equal(s.action, data.joint_action(s.teacher_action, s.robot_action))
    # the fixed-frequency robot says the name exactly every reminder_period_s seconds
    period = c.robot.reminder_period_s
    for n in range(8):
        ts = np.flatnonzero(s.robot_action[n] == data.REPEAT)
        assert set(np.diff(ts)) == {period}
    # ground-truth probabilities are distributions; feedback follows correct touches
    np.testing.assert_allclose(truth.policy_probs.sum(-1), 1.0, atol=1e-5)
    # her own policy: the joint one less what the robot does (she does not repeat its action)
    own, joint, r = truth.teacher_probs, truth.policy_probs, s.robot_action
    np.testing.assert_allclose(own.sum(-1), 1.0, atol=1e-5)
    robot = (r != data.NONE) & m
    np.testing.assert_allclose(np.take_along_axis(own, r[..., None], -1)[robot], 0.0)
    np.testing.assert_allclose(own[robot][:, data.NONE], np.take_along_axis(
        joint, r[..., None], -1)[robot][:, 0], atol=1e-6)
    others = np.ones_like(own, bool)
    np.put_along_axis(others, r[..., None], False, -1)
    others[..., data.NONE] = False
    np.testing.assert_allclose(own[others & m[..., None]], joint[others & m[..., None]], atol=1e-6)
    np.testing.assert_allclose(own[~robot & m], joint[~robot & m], atol=1e-6)
    after_right = np.zeros_like(m)
    after_right[:, 1:] = s.observations[:, :-1, 0] > 0
    fb = s.action == data.FEEDBACK
    assert fb[after_right & m].mean() > 0.7 and fb[~after_right & m].mean() == 0.0
    # a child who is far away touches nothing
    far = s.observations[..., 3] > 0
    assert not s.observations[..., :3][far].any()
    lengths = m.sum(1)
    assert lengths.min() >= 210 and lengths.max() <= 270


def test_tight_padding_simulates_the_same_sessions(cohort):
    """A cohort padded to its longest allowed session (the sweep's) is the one padded to a
    multiple of 60 s, cut: every coded second and the truth alike."""
    c, s, truth = cohort
    sim = triad.make_simulate(c, triad.fixed_frequency_robot(), tight=True)
    t_s, t_truth = sim(jax.random.key(3), jnp.float32(c.robot.reminder_period_s))
    T = int(c.cohort.session_seconds[1])
    assert t_s.mask.shape[1] == T < s.mask.shape[1]
    for short, full in zip((*t_s, *t_truth), (*s, *truth)):
        short, full = np.asarray(short), np.asarray(full)
        if short.ndim > 1 and short.shape[1] == T:
            np.testing.assert_array_equal(short, full[:, :T])
        else:
            np.testing.assert_array_equal(short, full)
    assert not np.asarray(s.mask)[:, T:].any()


def test_direct_robot_reproduces_a_policy(cohort):
    """Deploying the logistic model with zero weights and a bias is an i.i.d. robot whose
    action frequencies are softmax(bias)."""
    from mjxcoach.imitation.logistic import LogisticParams

    c, _, _ = cohort
    sim = triad.make_simulate(c, loop.direct_robot(16))
    bias = jnp.log(jnp.array([0.2, 0.1, 0.05, 0.05, 0.6]))
    s, _ = sim(jax.random.key(0), LogisticParams(jnp.zeros((128, 5)), bias))
    m = np.asarray(s.mask)
    freq = np.bincount(np.asarray(s.robot_action)[m], minlength=5) / m.sum()
    np.testing.assert_allclose(freq, [0.2, 0.1, 0.05, 0.05, 0.6], atol=0.03)
