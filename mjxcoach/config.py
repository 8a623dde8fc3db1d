"""Configs for every stage, presets and dotted overrides.

Each stage package owns ``<package>/config.py`` with

* ``default_config() -> ml_collections.ConfigDict`` (its section of the whole config),
* ``PRESETS``: ``{"quick": {...}, "paper": {...}, "full": {...}}``, dotted overrides relative to
  the section (``{"num_envs": 4096}``); presets are configs, not code paths,
* ``validate(config)``: raises :class:`ConfigError` naming the field and what is allowed.

:func:`get_config` assembles the sections under one locked ConfigDict, applies the preset and
``--set key=value`` overrides and validates the result.
"""

from __future__ import annotations

import ast
import difflib
import importlib
import json
import math
from collections.abc import Iterable, Mapping
from typing import Any

import ml_collections

PRESETS = ("quick", "paper", "full")
# section name -> module holding default_config / PRESETS / validate
SECTIONS = {
    "sim": "mjxcoach.sim.config",
    "rl": "mjxcoach.rl.config",
    "skills": "mjxcoach.skills.config",
    "teach": "mjxcoach.teach.config",
    "imitation": "mjxcoach.imitation.config",
    "io": "mjxcoach.io.config",
}
# Sections that only say how a run writes (not what it computes): a run resumes under other
# values of them.
OUTPUT_ONLY = frozenset({"io"})
# Keys removed because nothing read them: a run saved with one still resumes (its value
# cannot have changed what the run did); see mjxcoach.io.rundir.config_changes.
RETIRED_KEYS = frozenset({"teach.replications"})


class InputError(ValueError):
    """Bad input from the user (a config value, a data file, a checkpoint): the message names
    what is wrong and what is allowed; train.py prints it as one line and exits with code 2."""


class ConfigError(InputError):
    """A configuration value is outside what is allowed; the message names the field."""


def require(ok: Any, field: str, value: Any, allowed: str) -> None:
    """Raise ``ConfigError("field=value is invalid: allowed")`` unless ``ok``."""
    if not bool(ok):
        raise ConfigError(f"{field}={value!r} is invalid: {allowed}")


def require_positive(config: ml_collections.ConfigDict, prefix: str, *names: str) -> None:
    """Every ``config.<name>`` must be > 0."""
    for name in names:
        value = _get(config, name)
        require(value > 0, f"{prefix}.{name}", value, "must be > 0")


def require_range(config, prefix: str, name: str, lo=None, hi=None) -> None:
    """``config.<name>`` must lie in [lo, hi] (either bound may be None)."""
    value = _get(config, name)
    ok = (lo is None or value >= lo) and (hi is None or value <= hi)
    lo_s = "-inf" if lo is None else repr(lo)
    hi_s = "inf" if hi is None else repr(hi)
    require(ok, f"{prefix}.{name}", value, f"must be in [{lo_s}, {hi_s}]")


def require_choice(config, prefix: str, name: str, choices: Iterable[str]) -> None:
    value = _get(config, name)
    choices = tuple(choices)
    require(value in choices, f"{prefix}.{name}", value, f"must be one of {', '.join(choices)}")


def _get(config: ml_collections.ConfigDict, dotted: str) -> Any:
    node = config
    for part in dotted.split("."):
        node = node[part]
    return node


def _section(name: str):
    return importlib.import_module(SECTIONS[name])


def default_config() -> ml_collections.ConfigDict:
    """The whole config (quick preset values are applied by :func:`get_config`)."""
    config = ml_collections.ConfigDict()
    config.preset = "quick"
    config.seed = 0
    for name in SECTIONS:
        config[name] = _section(name).default_config()
    return config


def preset_overrides(preset: str) -> dict[str, Any]:
    """Flat dotted overrides that make ``preset`` from the defaults."""
    if preset not in PRESETS:
        raise ConfigError(f"preset={preset!r} is invalid: must be one of {', '.join(PRESETS)}")
    out: dict[str, Any] = {}
    for name in SECTIONS:
        for key, value in getattr(_section(name), "PRESETS", {}).get(preset, {}).items():
            out[f"{name}.{key}"] = value
    return out


def parse_override(text: str) -> tuple[str, Any]:
    """``"rl.learning_rate=3e-4"`` -> ``("rl.learning_rate", 3e-4)``."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} is invalid: must look like key=value")
    key, raw = text.split("=", 1)
    key, raw = key.strip(), raw.strip()
    lowered = raw.lower()
    if lowered in ("true", "false"):
        return key, lowered == "true"
    try:
        return key, ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        return key, raw


def flat_items(config: ml_collections.ConfigDict, prefix: str = "") -> list[tuple[str, Any]]:
    """``(dotted key, value)`` of every leaf of ``config``, each key prefixed by ``prefix``."""
    items = []
    for k, v in config.items():
        full = f"{prefix}{k}"
        if isinstance(v, ml_collections.ConfigDict):
            items.extend(flat_items(v, full + "."))
        else:
            items.append((full, v))
    return items


def all_keys(config: ml_collections.ConfigDict, prefix: str = "") -> list[str]:
    """Every leaf key of ``config``, dotted, each prefixed by ``prefix``."""
    return [k for k, _ in flat_items(config, prefix)]


def _allowed_here(config: ml_collections.ConfigDict, parts: list[str], limit: int = 12) -> str:
    """``"; keys in sim: expert.*, ..., num_envs, ..."``: the keys of the deepest section of
    ``parts`` that exists (the top level if none does); sections end in ``.*``."""
    node, prefix = config, ""
    for part in parts[:-1]:
        child = node.get(part) if isinstance(node, ml_collections.ConfigDict) else None
        if not isinstance(child, ml_collections.ConfigDict):
            break
        node, prefix = child, f"{prefix}{part}."
    keys = [k + (".*" if isinstance(v, ml_collections.ConfigDict) else "")
            for k, v in node.items()]
    shown = ", ".join(keys[:limit]) + (f", ... ({len(keys) - limit} more)"
                                       if len(keys) > limit else "")
    return f"; keys in {prefix[:-1]}: {shown}" if prefix else f"; top-level keys: {shown}"


def set_value(config: ml_collections.ConfigDict, key: str, value: Any) -> None:
    """Set a dotted key that must already exist, converting to the field's type."""
    parts = key.split(".")
    node = config
    try:
        for part in parts[:-1]:
            node = node[part]
        current = node[parts[-1]]
    except (KeyError, AttributeError, TypeError):
        close = difflib.get_close_matches(key, all_keys(config), n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else _allowed_here(config, parts)
        raise ConfigError(f"unknown config key {key!r}{hint}") from None
    if isinstance(current, ml_collections.ConfigDict):
        named = getattr(_section(parts[0]), "NAMED", {}).get(".".join(parts[1:]), {})
        if isinstance(value, str) and value in named:
            for sub_key, sub_value in named[value].items():
                set_value(config, f"{parts[0]}.{sub_key}", sub_value)
            return
        allowed = f"one of {', '.join(named)} or " if named else ""
        raise ConfigError(f"config key {key!r} is a section: set {allowed}one of its fields")
    if isinstance(current, bool) or isinstance(value, bool):
        if not isinstance(current, bool) or not isinstance(value, bool):
            raise ConfigError(f"{key}={value!r} is invalid: must be a {type(current).__name__}")
    elif isinstance(current, float) and isinstance(value, int):
        value = float(value)
    elif isinstance(current, tuple) and isinstance(value, list | tuple):
        value = _as_tuple(value)
    elif current is not None and not isinstance(value, type(current)):
        raise ConfigError(
            f"{key}={value!r} is invalid: must be a {type(current).__name__} like {current!r}"
        )
    problem = _leaf_problem(current, value)
    variable = getattr(_section(parts[0]), "VARIABLE_LENGTH", ()) if len(parts) > 1 else ()
    if (not problem and isinstance(current, tuple) and current
            and ".".join(parts[1:]) not in variable and len(value) != len(current)):
        problem = f"must have {len(current)} values like {current!r}"
    if problem:
        raise ConfigError(f"{key}={value!r} is invalid: {problem}")
    with node.unlocked():
        node[parts[-1]] = value


INT_LIMIT = 2**31 - 1  # every whole-number field ends up in a 32-bit JAX integer
FLOAT_LIMIT = 3.4e38  # and every real one in a 32-bit float (beyond: inf, then NaN)


def _kind(x) -> str:
    """number, str, bool or tuple/N (a tuple of N)."""
    if isinstance(x, bool):
        return "bool"
    if isinstance(x, int | float):
        return "number"
    if isinstance(x, tuple):
        return f"tuple/{len(x)}"
    return type(x).__name__


def _leaf_problem(current, value) -> str:
    """What is wrong with ``value`` for a field whose default is ``current`` ("" if nothing):
    numbers finite and within the 32-bit ranges, a tuple's elements of the default's kind
    (numbers stay numbers, pairs stay pairs)."""
    if isinstance(value, float) and not math.isfinite(value):
        return "must be a finite number"
    if isinstance(value, float) and abs(value) > FLOAT_LIMIT:
        return f"must lie within +-{FLOAT_LIMIT:.1e} (a 32-bit float)"
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > INT_LIMIT:
        return f"must lie within +-{INT_LIMIT} (a 32-bit integer)"
    if isinstance(value, tuple) and isinstance(current, tuple) and current:
        kinds = {_kind(x) for x in current}
        if len(kinds) == 1:
            (want,) = kinds
            for x in value:
                if _kind(x) != want:
                    shown = {"tuple/2": "pairs"}.get(want, want.replace("tuple/", "") + "-tuples"
                                                     if want.startswith("tuple/") else want + "s")
                    return f"must be a tuple of {shown} like {current!r} (got {x!r})"
        for x in value:
            inner = _leaf_problem(current[0] if isinstance(current[0], tuple) else None, x)
            if inner:
                return inner
    return ""


def _as_tuple(value):
    """Nested lists (as JSON gives them back) -> nested tuples."""
    if isinstance(value, list | tuple):
        return tuple(_as_tuple(v) for v in value)
    return value


def validate(config: ml_collections.ConfigDict) -> None:
    require(config.preset in PRESETS, "preset", config.preset, f"must be one of {PRESETS}")
    for name in SECTIONS:
        check = getattr(_section(name), "validate", None)
        if check is not None:
            check(config[name])


def get_config(
    preset: str = "quick", overrides: Mapping[str, Any] | Iterable[str] = ()
) -> ml_collections.ConfigDict:
    """The whole config for ``preset`` with overrides (a mapping or ``key=value`` strings)."""
    config = default_config()
    for key, value in preset_overrides(preset).items():
        set_value(config, key, value)
    config.preset = preset
    return _finish(config, overrides)


def load_config(
    path, overrides: Mapping[str, Any] | Iterable[str] = ()
) -> ml_collections.ConfigDict:
    """A saved ``config.json`` (a run's, or one written by :func:`to_json`) as the base, with
    overrides, validated: ``train.py STAGE --config runs/x/config.json --set seed=1``.

    Keys a newer version added keep their defaults; a key the file holds that this version does
    not know is refused (naming it), unless it was retired unread (:data:`RETIRED_KEYS`)."""
    import pathlib

    path = pathlib.Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"--config {path}: cannot be read ({type(e).__name__}: {e})") from None
    except json.JSONDecodeError as e:
        raise InputError(f"--config {path}: not JSON ({e})") from None
    if not isinstance(data, dict):
        raise InputError(f"--config {path}: must hold a JSON object (a saved config.json)")
    config = default_config()
    known = set(all_keys(config)) | {"preset", "seed"}

    def leaves(node, prefix=""):
        for k, v in node.items():
            if isinstance(v, dict) and v:
                yield from leaves(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}", v

    for key, value in leaves(data):
        if key in RETIRED_KEYS:
            continue
        if key not in known:
            raise ConfigError(f"{key} (in --config {path}) is not a config key of this version"
                              f"{_allowed_here(config, key.split('.'))}")
        if key != "preset":
            set_value(config, key, value)
    preset = data.get("preset", config.preset)
    require(preset in PRESETS, "preset", preset, f"must be one of {', '.join(PRESETS)}")
    config.preset = preset
    return _finish(config, overrides)


def _finish(config, overrides) -> ml_collections.ConfigDict:
    preset = config.preset
    items = overrides.items() if isinstance(overrides, Mapping) else map(parse_override, overrides)
    for key, value in items:
        if key == "preset" and value != preset:  # it would relabel the values, not set them
            raise ConfigError(f"preset={value!r} cannot be set with --set: pass --preset "
                              f"{value} (one of {', '.join(PRESETS)})")
        set_value(config, key, value)
    validate(config)
    config.lock()
    return config


def to_json(config: ml_collections.ConfigDict) -> str:
    return json.dumps(config.to_dict(), indent=2, sort_keys=True, default=list)


def from_json(text: str) -> ml_collections.ConfigDict:
    """Inverse of :func:`to_json` (JSON lists become tuples where the defaults hold tuples)."""
    data = json.loads(text)
    config = default_config()
    for key in all_keys(config):
        node = data
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                node = None
                break
            node = node[part]
        if node is not None:
            set_value(config, key, node)
    config.preset = data.get("preset", config.preset)
    config.lock()
    return config


def field_docs(section: str) -> dict[str, str]:
    """``{dotted key: what it means}`` for a section, read from the comments its
    ``default_config`` writes beside (or on the lines above) each ``c.<key> = ...``.

    These comments are the config's field docs: ``train.py STAGE --help`` shows them."""
    import inspect
    import io
    import re
    import tokenize

    source = inspect.getsource(_section(section).default_config)
    docs: dict[str, str] = {}
    block: list[str] = []  # a comment block on its own lines, waiting for its statement
    line: list[tokenize.TokenInfo] = []
    prefixes = {"c": ""}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT and not line:
            block.append(tok.string.lstrip("#").strip())
        elif tok.type == tokenize.NL and not line:
            if tok.line.strip() == "":
                block = []  # a blank line ends a block
        elif tok.type in (tokenize.NEWLINE, tokenize.ENDMARKER):
            text = line[0].line if line else ""
            alias = re.match(r"\s*(\w+)\s*=\s*c\.([\w.]+)\s*=", text)
            if alias:  # `s = c.learner.strategy = ConfigDict()`: s.<key> is learner.strategy.<key>
                prefixes[alias.group(1)] = alias.group(2) + "."
            match = re.match(r"\s*(\w+)\.([\w.]+)\s*=(?!=)", text)
            if match and match.group(1) in prefixes and not alias:
                trailing = [t.string.lstrip("#").strip() for t in line
                            if t.type == tokenize.COMMENT]
                doc = " ".join(trailing) or " ".join(block)
                if doc:
                    docs[prefixes[match.group(1)] + match.group(2)] = doc
            block, line = [], []
        elif tok.type not in (tokenize.INDENT, tokenize.DEDENT, tokenize.NL):
            line.append(tok)
    return docs
