"""A study's entry and exit in the browser coach: consent, demographics, the comprehension
check, the device check and the completion code.

Each step is a form the participant's page draws from the spec the server sends (so the
wording lives here once) and a check of what the page sends back: a ``ValueError`` names the
question by its wording and says what is allowed. The paper asks for age, gender and the
prior experience of air hockey before the study, and requires the non-dominant hand: the
demographics record handedness and the hand used.
"""

from __future__ import annotations

import logging
import math
import pathlib
import secrets

log = logging.getLogger(__name__)

DEFAULT_CONSENT = """\
Consent to take part in a study

You are invited to take part in a study of how a robot coach teaches a physical skill. You will
play a simulated air-hockey game against a robot in this browser window for up to about an
hour, with rests, and answer some questionnaires at the end.

We record your mallet's movements, the outcome of every round, your answers, and the
properties of your screen and pointer. The data are stored under a participant ID, not your
name, and are used for research only.

Taking part is voluntary. You may stop at any time, without giving a reason, by closing this
window or telling the experimenter.

If you have questions about the study, ask the experimenter before you continue.
"""

CHOICES = {
    "gender": ("female", "male", "non-binary", "another gender", "prefer not to say"),
    "handedness": ("left", "right", "ambidextrous"),
    "hand_used": ("left", "right"),
    "air_hockey_experience": ("never", "a few times", "many times"),
}
AGE_RANGE = (16, 120)
DEMOGRAPHICS = (
    {"key": "age", "text": "Your age (years)", "kind": "number",
     "lo": AGE_RANGE[0], "hi": AGE_RANGE[1]},
    {"key": "gender", "text": "Your gender", "kind": "choice", "choices": CHOICES["gender"]},
    {"key": "handedness", "text": "Which is your dominant hand (the one you write with)?",
     "kind": "choice", "choices": CHOICES["handedness"]},
    {"key": "hand_used", "text": "Which hand will you play with? The study asks you to play "
     "with your non-dominant hand.", "kind": "choice", "choices": CHOICES["hand_used"]},
    {"key": "air_hockey_experience", "text": "How often have you played air hockey before?",
     "kind": "choice", "choices": CHOICES["air_hockey_experience"]},
)
# the comprehension check: (key, question, choices, the right choice's index)
COMPREHENSION = (
    ("hand", "Which hand do you play with?",
     ("my dominant hand", "my non-dominant hand", "either hand"), 1),
    ("goal", "What should the puck do after you hit it?",
     ("go back to the robot anywhere", "go into the green goal", "stop on your side"), 1),
    ("arrow", "In rounds where the coach shows how to hit, what does the red arrow show?",
     ("where the robot will serve", "where and how the puck should leave your mallet",
      "where your mallet should wait"), 1),
)


def _shown(value, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def consent_text(folder, name: str) -> tuple[str, bool]:
    """The consent text of a study folder: ``(text, from the file)``; the generic text when
    ``name`` is empty or the file is missing (the log says so)."""
    if name:
        path = pathlib.Path(folder) / name
        try:
            text = path.read_text(encoding="utf-8").strip()
        except FileNotFoundError:
            log.warning("no consent file %s: participants are shown the generic consent "
                        "text; write your approved text there", path)
        except (OSError, UnicodeDecodeError) as e:
            log.warning("consent file %s cannot be read (%s): participants are shown the "
                        "generic consent text", path, e)
        else:
            if text:
                return text, True
            log.warning("consent file %s is empty: participants are shown the generic "
                        "consent text", path)
    return DEFAULT_CONSENT.strip(), False


def paragraphs(text: str) -> list[str]:
    """A plain-text (or simple markdown) file as paragraphs: blank lines separate them."""
    out, block = [], []
    for line in text.splitlines():
        if line.strip():
            block.append(line.strip().lstrip("#").strip())
        elif block:
            out.append(" ".join(block))
            block = []
    if block:
        out.append(" ".join(block))
    return out


def _only(answers, keys, what: str) -> dict:
    if not isinstance(answers, dict):
        raise ValueError(f"{what}: must be an object of question -> answer")
    extra = [k for k in answers if k not in keys]
    if extra:
        raise ValueError(f"{what}: unknown field(s) {', '.join(_shown(k) for k in extra[:3])}"
                         f"{f' and {len(extra) - 3} more' if len(extra) > 3 else ''}; "
                         f"expected {', '.join(keys)}")
    return answers


def check_demographics(answers) -> dict:
    """The demographics form's answers, each present and allowed, else a ValueError naming
    the question."""
    answers = _only(answers, [q["key"] for q in DEMOGRAPHICS], "demographics")
    out = {}
    for q in DEMOGRAPHICS:
        value = answers.get(q["key"])
        if value is None or value == "":
            raise ValueError(f"please answer: {q['text']}")
        if q["kind"] == "number":
            if isinstance(value, float) and math.isfinite(value) and value.is_integer():
                value = int(value)
            if isinstance(value, bool) or not isinstance(value, int) or not (
                    q["lo"] <= value <= q["hi"]):
                raise ValueError(f"{q['text']}: must be a whole number from {q['lo']} to "
                                 f"{q['hi']}, got {_shown(value)}")
        elif value not in q["choices"]:
            raise ValueError(f"{q['text']}: must be one of {', '.join(q['choices'])}, got "
                             f"{_shown(value)}")
        out[q["key"]] = value
    return out


def comprehension_form() -> list[dict]:
    return [{"key": k, "text": text, "choices": list(choices)}
            for k, text, choices, _ in COMPREHENSION]


def check_comprehension(answers) -> list[str]:
    """The questions answered wrongly (their wording; empty: passed), or a ValueError for a
    malformed answer."""
    answers = _only(answers, [k for k, *_ in COMPREHENSION], "comprehension")
    wrong = []
    for key, text, choices, right in COMPREHENSION:
        value = answers.get(key)
        if value is None:
            raise ValueError(f"please answer: {text}")
        if value not in choices:
            raise ValueError(f"{text}: must be one of {', '.join(choices)}, got "
                             f"{_shown(value)}")
        if value != choices[right]:
            wrong.append(text)
    return wrong


def check_device(msg: dict, min_refresh_hz: float, pointer_types) -> dict:
    """What the page measured: ``refresh_hz`` (frames per second), ``pointer`` (mouse, pen,
    touch), ``screen_width`` and ``screen_height`` (CSS pixels), ``fullscreen``. A malformed
    field is a ValueError; returns the record and, where the device does not meet the study's
    needs, the words saying why (else None)."""
    out = {}
    for field, lo, hi in (("refresh_hz", 0, 1000), ("screen_width", 0, 100_000),
                          ("screen_height", 0, 100_000)):
        value = msg.get(field)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
                value) or not lo <= value <= hi:
            raise ValueError(f"device: field {field!r} must be a number in [{lo}, {hi}], got "
                             f"{_shown(value)}")
        out[field] = round(float(value), 1)
    pointer = msg.get("pointer")
    if pointer not in ("mouse", "pen", "touch", "unknown"):
        raise ValueError(f"device: field 'pointer' must be mouse, pen, touch or unknown, got "
                         f"{_shown(pointer)}")
    out["pointer"] = pointer
    if not isinstance(msg.get("fullscreen"), bool):
        raise ValueError(f"device: field 'fullscreen' must be true or false, got "
                         f"{_shown(msg.get('fullscreen'))}")
    out["fullscreen"] = msg["fullscreen"]
    why = None
    if out["refresh_hz"] < min_refresh_hz:
        why = (f"Your display shows about {out['refresh_hz']:.0f} frames per second; this study "
               f"needs at least {min_refresh_hz:.0f}. Close other programs or use another "
               "screen or browser, then check again.")
    elif pointer not in pointer_types:
        why = (f"This study is played with a {' or a '.join(pointer_types)}; your pointer "
               f"seems to be a {pointer}. Use one of those, then check again.")
    return out, why


def completion_code(fixed: str) -> str:
    """The code shown at the end: the study's fixed one, else a random one."""
    return fixed or secrets.token_hex(4).upper()


def completion_url(template: str, code: str) -> str:
    return template.replace("{code}", code) if template else ""
