"""Config of the `skills` section: default_config, PRESETS, validate."""

from __future__ import annotations

import ml_collections


def default_config() -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict()


PRESETS: dict[str, dict] = {"quick": {}, "paper": {}, "full": {}}


def validate(c: ml_collections.ConfigDict) -> None:
    del c
