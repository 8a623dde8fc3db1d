"""Study statistics against statsmodels; questionnaire scoring by hand and its validation."""

import itertools

import numpy as np
import pandas as pd
import pytest
import statsmodels.api as sm
from statsmodels.formula.api import ols
from statsmodels.stats.multicomp import pairwise_tukeyhsd

from mjxcoach.io import tables
from mjxcoach.io.tables import DataError
from mjxcoach.teach import questionnaires as q
from mjxcoach.teach import stats
from mjxcoach.teach.config import GROUPS


def _data(n_per_group, seed=0, effect=0.8):
    rng = np.random.default_rng(seed)
    groups = np.repeat(GROUPS, n_per_group)
    d, b = stats.factors(groups)
    y = rng.normal(0, 1, len(groups)) + effect * d + 0.3 * d * b
    return y, groups, d, b


@pytest.mark.parametrize("sizes", [(7, 7, 7, 7), (5, 8, 6, 9)])
def test_anova_matches_statsmodels_type2(sizes):
    y, groups, d, b = _data(list(sizes))
    ours = stats.anova_2x2(y, groups)
    frame = pd.DataFrame({"y": y, "d": d, "b": b})
    ref = sm.stats.anova_lm(ols("y ~ C(d) * C(b)", frame).fit(), typ=2)
    total = ((y - y.mean()) ** 2).sum()
    for effect, name in zip(stats.EFFECTS, ["C(d)", "C(b)", "C(d):C(b)"]):
        row = ours.set_index("effect").loc[effect]
        assert row.F == pytest.approx(ref.loc[name, "F"], rel=1e-8)
        assert row.p == pytest.approx(ref.loc[name, "PR(>F)"], rel=1e-7)
        assert row.eta2 == pytest.approx(ref.loc[name, "sum_sq"] / total, rel=1e-8)
        assert row.df2 == ref.loc["Residual", "df"]
    assert list(ours.columns) == ["effect", "F", "df1", "df2", "p", "eta2", "difference",
                                  "cohens_d", "note"]
    assert (ours.note == "").all()


def test_batched_anova_equals_one_at_a_time():
    rng = np.random.default_rng(3)
    values = rng.normal(size=(6, 4, 5)) + np.array([0, 0, 1, 1.5])[None, :, None]
    batch = stats.anova_2x2_batch(values)
    groups = np.repeat(GROUPS, 5)
    for r in range(6):
        one = stats.anova_2x2(values[r].ravel(), groups)
        np.testing.assert_allclose(batch["F"][r], one["F"], rtol=1e-9)
        np.testing.assert_allclose(batch["p"][r], one["p"], rtol=1e-7)
        np.testing.assert_allclose(batch["eta2"][r], one["eta2"], rtol=1e-9)
        np.testing.assert_allclose(batch["difference"][r], one["difference"], rtol=1e-9)
        np.testing.assert_allclose(batch["cohens_d"][r], one["cohens_d"], rtol=1e-9)


def test_tukey_matches_statsmodels_and_cohens_d():
    y, groups, d, _ = _data(7, seed=1)
    ours = stats.tukey_hsd(y, groups)
    ref = pairwise_tukeyhsd(y, groups)
    names = list(ref.groupsunique)  # statsmodels: combinations of the sorted groups
    ref_rows = {pair: (m, p) for pair, m, p in zip(
        itertools.combinations(names, 2), ref.meandiffs, ref.pvalues)}
    pairs = ours[ours["comparison"] == "groups"]
    assert len(pairs) == 6
    for rec in pairs.itertuples():
        key, sign = ((rec.group1, rec.group2), 1) if (rec.group1, rec.group2) in ref_rows else (
            (rec.group2, rec.group1), -1)
        m, p = ref_rows[key]
        assert rec.meandiff == pytest.approx(sign * m, abs=1e-9)
        assert rec.p_adj == pytest.approx(p, abs=2e-3)  # statsmodels interpolates its table
    # the 4-group comparisons against scipy's Tukey HSD (exact studentized range)
    from scipy import stats as sps

    ref = sps.tukey_hsd(*[y[groups == g] for g in GROUPS])
    for rec in pairs.itertuples():
        i, j = GROUPS.index(rec.group1), GROUPS.index(rec.group2)
        assert rec.p_adj == pytest.approx(ref.pvalue[i, j], rel=1e-6, abs=1e-9)


def test_factor_levels_use_the_full_models_error_as_the_paper_reports():
    """The factor-level post hoc uses the 2x2 model's error (df 24 for 28 people): its p is the
    ANOVA's p for that factor, and d = difference / residual sd = sqrt(F (1/n1 + 1/n2)) - the
    paper's decomposition F 4.858 gives its d 0.833. Checked against statsmodels' OLS."""
    from scipy import stats as sps

    y, groups, d, b = _data(7, seed=1)
    fit = ols("y ~ C(d) * C(b)", pd.DataFrame({"y": y, "d": d, "b": b})).fit()
    assert fit.df_resid == 24
    ours = stats.tukey_hsd(y, groups)
    anova = stats.anova_2x2(y, groups).set_index("effect")
    for factor, x in (("decomposition", d), ("bandit", b)):
        level = ours[ours["comparison"] == factor].iloc[0]
        diff = y[x == 1].mean() - y[x == 0].mean()
        t = diff / np.sqrt(fit.mse_resid * (1 / 14 + 1 / 14))
        assert level.meandiff == pytest.approx(diff)
        assert level.p_adj == pytest.approx(2 * sps.t.sf(abs(t), 24), rel=1e-5)
        assert level.p_adj == pytest.approx(anova.loc[factor, "p"], rel=1e-5)
        assert level.cohens_d == pytest.approx(diff / np.sqrt(fit.mse_resid))
        assert level.cohens_d ** 2 == pytest.approx(anova.loc[factor, "F"] * (2 / 14))
    assert np.sqrt(4.858 * (2 / 14)) == pytest.approx(0.833, abs=5e-4)  # the paper's numbers
    # the other reading: each comparison on its own levels (df 26, pooled sd of the two sides)
    level = stats.tukey_hsd(y, groups, error="levels")
    level = level[level["comparison"] == "decomposition"].iloc[0]
    x, z = y[d == 0], y[d == 1]
    pooled = np.sqrt(((len(x) - 1) * x.var(ddof=1) + (len(z) - 1) * z.var(ddof=1)) / 26)
    assert level.cohens_d == pytest.approx((z.mean() - x.mean()) / pooled)
    assert level.p_adj == pytest.approx(sps.ttest_ind(z, x).pvalue, rel=1e-4)
    with pytest.raises(ValueError, match="error='pooled'"):
        stats.tukey_hsd(y, groups, error="pooled")


@pytest.mark.parametrize("sizes", [(7, 7, 7, 7), (5, 8, 6, 9)])
def test_anova_signs_its_effects(sizes):
    """anova.csv's difference: yes-cells minus no-cells (unweighted cell means), the
    interaction half the decomposition effect with the bandit minus without (its diagonals'
    contrast, on the main effects' scale); d over the residual sd of statsmodels' full model,
    so that |d| = 2 sqrt(F / N) for every effect of a balanced study. An effect that hurts is
    negative."""
    y, groups, d, b = _data(list(sizes), effect=-0.9)
    frame = pd.DataFrame({"y": y, "d": d, "b": b})
    fit = ols("y ~ C(d) * C(b)", frame).fit()
    cell = {(i, j): y[(d == i) & (b == j)].mean() for i in (0, 1) for j in (0, 1)}
    ours = stats.anova_2x2(y, groups).set_index("effect")
    expected = {"decomposition": (cell[1, 0] + cell[1, 1] - cell[0, 0] - cell[0, 1]) / 2,
                "bandit": (cell[0, 1] + cell[1, 1] - cell[0, 0] - cell[1, 0]) / 2,
                "decomposition:bandit": ((cell[1, 1] - cell[0, 1]) - (cell[1, 0] - cell[0, 0])) / 2}
    for effect, diff in expected.items():
        assert ours.loc[effect, "difference"] == pytest.approx(diff)
        assert ours.loc[effect, "cohens_d"] == pytest.approx(diff / np.sqrt(fit.mse_resid))
        if len(set(sizes)) == 1:
            assert abs(ours.loc[effect, "cohens_d"]) == pytest.approx(
                2 * np.sqrt(ours.loc[effect, "F"] / len(y)))
    assert ours.loc["decomposition", "difference"] < 0  # the data's effect hurts


def test_table_one_test_is_students_t():
    from scipy import stats as sps

    rng = np.random.default_rng(2)
    groups = np.repeat(GROUPS, 7)
    mastered = rng.poisson(5, 28) + 3 * (groups == "play_to_coach")
    row = stats.mastered_test(mastered, groups).iloc[0]
    x, z = mastered[groups == "partition"], mastered[groups == "play_to_coach"]
    ref = sps.ttest_ind(z, x)
    assert row.t == pytest.approx(ref.statistic) and row.p == pytest.approx(ref.pvalue)
    assert row.mean1 == pytest.approx(x.mean()) and row.sd2 == pytest.approx(z.std(ddof=1))
    assert row.df == 12 and row.difference == pytest.approx(z.mean() - x.mean())


def test_power_is_alpha_under_the_null_and_one_for_a_huge_effect():
    rng = np.random.default_rng(4)
    null = rng.normal(size=(2000, 4, 7))
    table = stats.power(null, (4, 7), alpha=0.05)
    sd = np.sqrt(0.05 * 0.95 / 2000)
    assert np.all(np.abs(table["power"] - 0.05) < 4 * sd)
    huge = null + 5.0 * np.array([0, 0, 1, 1])[None, :, None]
    table = stats.power(huge, (7,)).set_index("effect")
    assert table.loc["decomposition", "power"] == 1.0
    assert table.loc["bandit", "power"] < 0.2
    with pytest.raises(ValueError, match="per_group=9"):
        stats.power(null, (9,))


def _answers(tmp_path, edit=None):
    """Eight participants, two per group; the first two are the ones scored by hand."""
    row = {"participant": "p1", "group": "play_to_coach"}
    row.update({c: 50 for c in q.TLX})
    row.update({f"sus_{i}": (5 if i % 2 else 1) for i in range(1, 11)})  # best possible SUS
    row.update({c: 6 for c in q.MDMT_CAPABILITY})
    second = dict(row, participant="p2", group="random", sus_1=3, sus_2=3, tlx_effort=80)
    others = ["partition", "partition", "random_skill", "random_skill", "play_to_coach", "random"]
    rows = [row, second] + [dict(row, participant=f"p{i}", group=g)
                            for i, g in enumerate(others, start=3)]
    if edit:
        edit(rows)
    path = tmp_path / "answers.csv"
    pd.DataFrame(rows).to_csv(path, index=False)
    return path


def test_questionnaire_scores_by_hand(tmp_path):
    scores = q.score(q.load(_answers(tmp_path)))
    assert scores["sus"].tolist()[:2] == [100.0, 2.5 * (4 * 4 + 2 + 4 * 4 + 2)]  # 90
    assert scores["nasa_tlx"].tolist()[:2] == [50.0, (5 * 50 + 80) / 6]
    assert scores["mdmt_capability"].tolist()[:2] == [6.0, 6.0]


def _drop(group, keep=0):
    """Edit: remove all but ``keep`` participants of ``group``."""
    def edit(rows):
        mine = [r for r in rows if r["group"] == group]
        for r in mine[keep:]:
            rows.remove(r)
    return edit


# line numbers count the header as line 1 (as mjxcoach.imitation.data does): rows[0] = line 2
@pytest.mark.parametrize("edit, needle", [
    (lambda rows: rows[1].update(sus_3=6), "line 3, column 'sus_3': '6' is out of range"),
    (lambda rows: rows[0].update(tlx_mental=""), "line 2, column 'tlx_mental': missing"),
    (lambda rows: rows[1].update(group="control"), "line 3, column 'group': 'control'"),
    (lambda rows: rows[0].update(mdmt_skilled="lots"), "line 2, column 'mdmt_skilled'"),
    (lambda rows: rows[0].update(tlx_effort="nan"), "line 2, column 'tlx_effort': 'nan' is out"),
    (lambda rows: [r.pop("sus_10") for r in rows], "missing column(s) sus_10"),
    (lambda rows: rows[5].update(participant="p2"),
     "line 7, column 'participant': 'p2' is listed twice (lines 3 and 7)"),
    (_drop("partition"), "column 'group': the 2x2 analysis needs at least 2 participants in "
                         "each of the groups random, partition, random_skill, play_to_coach; "
                         "partition has 0"),
    (_drop("random_skill", keep=1), "random_skill has 1"),
])
def test_questionnaire_errors_name_file_line_and_column(tmp_path, edit, needle):
    path = _answers(tmp_path, edit)
    with pytest.raises(DataError) as err:
        q.load(path)
    assert needle in str(err.value)
    assert str(err.value).startswith(f"{path}: ")


def test_questionnaire_line_numbers_count_blank_lines(tmp_path):
    path = _answers(tmp_path, lambda rows: rows[3].update(sus_4=0))  # line 5 of the file
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:3] + ["\n"] + lines[3:]))  # now line 6
    with pytest.raises(DataError, match="line 6, column 'sus_4': '0' is out of range"):
        q.load(path)


@pytest.mark.parametrize("edit, needle", [
    (None, None),
    (lambda rows: rows[6].update(sus_2="0_1"), None),  # Python's float reads it; pandas' not
    (lambda rows: rows[6].update(participant="p1"),
     "line 8, column 'participant': 'p1' is listed twice (lines 2 and 8)"),
    (lambda rows: rows[7].update(tlx_mental=" 1e1", sus_3="x"), "line 9, column 'sus_3': 'x'"),
])
def test_questionnaires_read_in_chunks_as_in_one_piece(tmp_path, monkeypatch, edit, needle):
    """Rows parsed 3 at a time (duplicates across chunks, a column of numbers in one chunk and
    text in the next) give the same answers or the same first error as the file in one piece."""
    path = _answers(tmp_path, edit)
    outcomes = []
    for rows in (3, 10_000):
        monkeypatch.setattr(tables, "CHUNK_ROWS", rows)
        try:
            outcomes.append(q.load(path))
        except DataError as err:
            outcomes.append(str(err))
    if needle is None:
        pd.testing.assert_frame_equal(outcomes[0], outcomes[1])
        assert outcomes[0]["sus_2"].dtype == float and len(outcomes[0]) == 8
        assert outcomes[0]["sus_2"][6] == 1.0
    else:
        assert outcomes[0] == outcomes[1] and needle in outcomes[0]


def _random_answers(tmp_path, per_group=4, seed=5):
    rng = np.random.default_rng(seed)
    rows = []
    for i, g in enumerate(np.repeat(GROUPS, per_group)):
        rec = {"participant": f"p{i}", "group": g}
        rec.update({c: int(rng.integers(0, 101)) for c in q.TLX})
        rec.update({c: int(rng.integers(1, 6)) for c in q.SUS})
        rec.update({c: int(rng.integers(0, 8)) for c in q.MDMT_CAPABILITY})
        rows.append(rec)
    path = tmp_path / "a.csv"
    pd.DataFrame(rows).to_csv(path, index=False)
    return path


def test_questionnaire_anova_is_the_same_2x2(tmp_path):
    scores = q.score(q.load(_random_answers(tmp_path)))
    table = q.analyse(scores)
    assert set(table["measure"]) == set(q.SCORES) and len(table) == 9
    sus = table[table["measure"] == "sus"].reset_index(drop=True)
    pd.testing.assert_frame_equal(sus.drop(columns="measure"),
                                  stats.anova_2x2(scores["sus"], scores["group"]))


def test_questionnaire_tukey_is_tukey_hsd_per_measure(tmp_path):
    scores = q.score(q.load(_random_answers(tmp_path, per_group=2)))
    table = q.tukey(scores)
    assert list(table["measure"].unique()) == list(q.SCORES)
    sus = table[table["measure"] == "sus"].drop(columns="measure").reset_index(drop=True)
    pd.testing.assert_frame_equal(sus, stats.tukey_hsd(scores["sus"], scores["group"]))
    assert len(sus) == 8 and np.isfinite(sus["cohens_d"]).all()  # 2 per group: d is defined


@pytest.mark.parametrize("groups", [
    ["random", "partition", "random_skill"],  # a group missing: the interaction is unestimable
    ["random", "play_to_coach"],  # the diagonal: decomposition and bandit confounded
])
def test_anova_refuses_a_rank_deficient_design(groups):
    y, names, _, _ = _data(5)
    keep = np.isin(names, groups)
    with pytest.raises(ValueError, match="needs every group present"):
        stats.anova_2x2(y[keep], names[keep])


def test_anova_needs_error_degrees_of_freedom():
    with pytest.raises(ValueError, match="more than 4 values"):
        stats.anova_2x2([0.1, 0.5, 0.2, 0.9], GROUPS)  # one per cell: df2 = 0
    one = stats.anova_2x2(*_data([1, 1, 1, 2])[:2])  # the smallest design: df2 = 1
    assert one["df2"].tolist() == [1, 1, 1]


def test_paper_vs_simulated_summarises_replications_one_at_a_time():
    from scipy import stats as sps

    from mjxcoach.teach import compare

    rng = np.random.default_rng(5)
    improvement = rng.normal(size=(300, 4, 9)) + 1.0 * np.array([0, 0, 1, 1])[None, :, None]
    mastered = rng.poisson(5, (300, 4, 9)) + 3 * (np.arange(4) == 3)[None, :, None]
    table = compare.paper_vs_simulated(improvement, mastered, n=7)
    rows = table.set_index(["measure", "statistic"])
    # brute force: each replication's first 7 per group analysed alone
    groups = np.repeat(GROUPS, 7)
    one = [stats.anova_2x2(improvement[r, :, :7].ravel(), groups).set_index("effect")
           for r in range(300)]
    diffs = np.array([o.loc["decomposition", "difference"] for o in one])
    row = rows.loc[("decomposition", "difference")]
    assert row.expected == pytest.approx(diffs.mean())
    half = 1.96 * diffs.std(ddof=1) / np.sqrt(300)
    assert (row.expected_lo, row.expected_hi) == pytest.approx((diffs.mean() - half,
                                                                diffs.mean() + half))
    assert (row.one_study_lo, row.one_study_hi) == pytest.approx(tuple(np.percentile(diffs,
                                                                                     [2.5, 97.5])))
    ps = np.array([o.loc["decomposition", "p"] for o in one])
    rate = rows.loc[("decomposition", "P(p < 0.05, paper's sign)")]
    hits = int(np.sum((ps < 0.05) & (diffs > 0)))
    assert rate.expected == pytest.approx(hits / 300)
    ci = sps.binomtest(hits, 300).proportion_ci(0.95, method="wilson")
    assert (rate.expected_lo, rate.expected_hi) == pytest.approx((ci.low, ci.high))
    assert rows.loc[("decomposition", "F"), "paper"] == 4.858
    # no bandit effect in the data: significant about alpha of the time
    assert abs(rows.loc[("bandit", "P(p < 0.05)"), "expected"] - 0.05) < 0.05
    t = sps.ttest_ind(mastered[:, 3, :7], mastered[:, 1, :7], axis=-1)
    assert rows.loc[("mastered", "t test p"), "expected"] == pytest.approx(t.pvalue.mean())
    assert rows.loc[("mastered", "difference"), "paper"] == pytest.approx(3.0)


@pytest.mark.parametrize("constant", [True, False])
def test_no_variance_is_undefined_not_significant(constant):
    """Every participant of a group scores the same (all zero, or a floor per group): F, p, q, t
    and d are undefined (NaN with the reason), never inf or p = 0; power never counts them."""
    n = 3
    cells = np.zeros(4) if constant else np.array([0.0, 0.0, 0.1, 0.1])
    values = np.repeat(cells, n)
    groups = np.repeat(GROUPS, n)
    anova = stats.anova_2x2(values, groups)
    assert anova[["F", "p", "cohens_d"]].isna().all().all()
    assert (anova.note == stats.NO_VARIANCE).all()
    if not constant:  # a real difference with no noise: eta2 is still a share of variance
        assert anova.set_index("effect").eta2["decomposition"] == pytest.approx(1.0)
    tukey = stats.tukey_hsd(values, groups)
    assert tukey.p_adj.isna().all() and not tukey.reject.any()
    assert (tukey.note == stats.NO_VARIANCE).all()
    table1 = stats.mastered_test(values, groups)
    assert np.isnan(table1.t.iloc[0]) and np.isnan(table1.p.iloc[0])
    batch = stats.anova_2x2_batch(np.tile(cells[:, None], (2, 1, n)))
    assert np.isnan(batch["F"]).all() and np.isnan(batch["p"]).all()
    assert np.isnan(stats.mastered_test_batch(np.tile(cells[:, None], (2, 1, n)))["p"]).all()
    power = stats.power(np.tile(cells[:, None], (5, 1, n)))
    assert (power.power == 0.0).all()
    if not constant:  # rounding-size noise (relative to the values) is still no variance
        noisy = values + 1e-12 * np.arange(len(values))
        assert stats.anova_2x2(noisy, groups).F.isna().all()
        assert stats.anova_2x2(values + 1e-3 * np.arange(len(values)), groups).F.notna().all()
