"""Text columns of the CSV loaders (coded sessions, study rounds, questionnaires)."""

from __future__ import annotations

import numpy as np
import pandas as pd


def strip_text(column: pd.Series) -> pd.Series:
    """``column.str.strip()`` done once per distinct value (a coded column holds few: 0/1, the
    seconds, the ids, the groups), so a large file costs one hashing pass, not a Python call
    per cell."""
    codes, values = pd.factorize(column)
    stripped = np.array([str(v).strip() for v in values], dtype=object)
    return pd.Series(stripped[codes] if len(values) else np.array([], object), index=column.index)
