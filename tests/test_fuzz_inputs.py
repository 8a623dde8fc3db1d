"""Property-based: any value for any config key, and any text as a data file, ends in a
one-line InputError (the command line's exit 2) or is accepted; never another exception."""

import pathlib
import tempfile

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mjxcoach import config as config_lib
from mjxcoach.config import InputError
from mjxcoach.imitation import data as imitation_data
from mjxcoach.teach import data as rounds_data
from mjxcoach.teach import questionnaires

KEYS = sorted(config_lib.all_keys(config_lib.default_config()))
SCALARS = st.one_of(
    st.booleans(), st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12), st.none())
VALUES = st.one_of(SCALARS, st.lists(SCALARS, max_size=4).map(tuple),
                   st.lists(st.lists(SCALARS, max_size=3).map(tuple), max_size=3).map(tuple))
FAST = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])


def _one_line(error: Exception) -> None:
    assert "\n" not in str(error), str(error)


@FAST
@given(key=st.sampled_from(KEYS), value=VALUES)
def test_any_value_for_any_key_is_accepted_or_a_one_line_error(key, value):
    try:
        config_lib.get_config("quick", {key: value})
    except InputError as e:
        _one_line(e)


@FAST
@given(text=st.text(max_size=200), strings=st.booleans())
def test_any_override_text_is_accepted_or_a_one_line_error(text, strings):
    override = f"{KEYS[len(text) % len(KEYS)]}={text}" if strings else text
    try:
        config_lib.get_config("quick", [override])
    except InputError as e:
        _one_line(e)


HEADERS = {
    "imitation": ",".join(imitation_data.COLUMNS),
    "study": ",".join(rounds_data.ROUND_COLUMNS),
    "questionnaires": ",".join(questionnaires.COLUMNS),
}
CELL = st.one_of(st.sampled_from(["0", "1", "1.0", "", " 1", "a", "-3", "1e999", "nan",
                                  "random", "partition", "play_to_coach", "trial", "skill01"]),
                 st.text(max_size=5))


@pytest.mark.parametrize("loader", ["imitation", "study", "questionnaires"])
@settings(max_examples=80, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(draw=st.data(), header=st.booleans(), raw=st.binary(max_size=40))
def test_any_file_is_loaded_or_a_one_line_error(loader, draw, header, raw):
    n = HEADERS[loader].count(",") + 1
    row = st.one_of(st.lists(CELL, min_size=n, max_size=n), st.lists(CELL, max_size=n + 2))
    rows = draw.draw(st.lists(row, max_size=6))
    body = "\n".join(",".join(r) for r in rows)
    content = ((HEADERS[loader] + "\n") if header else "") + body
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "data.csv"
        path.write_bytes(content.encode("utf-8", "surrogatepass") + (raw if not rows else b""))
        load = {"imitation": imitation_data.load_sessions, "study": rounds_data.load_rounds,
                "questionnaires": questionnaires.load}[loader]
        try:
            load(path)
        except InputError as e:
            _one_line(e)
