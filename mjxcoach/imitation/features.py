"""Temporal-kernel history features of the direct approach (the paper's Fig. 4).

Channels (8): the 4 child observations and the 4 "teacher or robot" action channels (one-hot of
the joint action: repeat, ask, hint, feedback), each seen over the strictly past ``w`` seconds,
``w = 1..16`` (x = 0 before the session starts; the current second is never seen: the action at
``t`` is chosen before the child's response at ``t``). Two kernel shapes (``direct.kernel``):

* ``box`` (default): a causal moving average, ``f_w(t) = (1 / w) sum_{lag=1..w} x(t - lag)``, the
  fraction of the last ``w`` seconds in which the channel was on. The paper builds its features
  as a linear filter bank: "We then applied a bank of filters to convert the recorded actions and
  observation histories into a series of features" and "filter kernels of sixteen different
  temporal scales" (section V-A); a box is the plainest such filter.
* ``any``: ``f_w(t) = max_{lag=1..w} x(t - lag)``, whether the channel was on at all in the last
  ``w`` seconds: Table II's gloss of a feature group, "did the child get the right answer in the
  last 1 second, 2 seconds, 3 seconds, etc." (section VI-B). Not a linear filter; the two agree
  wherever a window holds at most one event, and ``any = min(w * box, 1)`` on 0/1 channels.

Both lie in [0, 1]. 8 channels x 16 scales = 128 features, ordered channel-major: feature
``c * 16 + (w - 1)``, so a feature *group* (one channel over all scales, Table II) is a contiguous
block of 16.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from mjxcoach.imitation.data import ACTIONS, NUM_ACTIONS, OBSERVATIONS

if TYPE_CHECKING:  # for annotations only
    from mjxcoach.imitation.data import Sessions

CHANNEL_NAMES = OBSERVATIONS + tuple(f"action_{a}" for a in ACTIONS[:4])
# the paper's words (Table II)
GROUP_LABELS = (
    "child gave correct answer", "child gave incorrect answer",
    "child touched after the right answer", "child far away",
    "teacher or robot said object name", "teacher or robot asked a question",
    "teacher or robot gave a hint", "teacher or robot gave feedback",
)
NUM_CHANNELS = len(CHANNEL_NAMES)
KERNELS = ("box", "any")


def kernel_bank(num_scales: int = 16, kernel: str = "box") -> np.ndarray:
    """[num_scales, num_scales]: row w-1 weights lags 1..num_scales, the window of width w
    (``box``: 1/w each; ``any``: 1 each, a count that :func:`_apply` caps at 1)."""
    if kernel not in KERNELS:
        raise ValueError(f"kernel {kernel!r}: must be one of {', '.join(KERNELS)}")
    lags = np.arange(1, num_scales + 1)
    widths = np.arange(1, num_scales + 1)[:, None]
    inside = lags[None, :] <= widths
    return (inside / widths if kernel == "box" else inside).astype(np.float32)


def _apply(spec: str, lagged, num_scales: int, kernel: str):
    f = jnp.einsum(spec, jnp.asarray(kernel_bank(num_scales, kernel)), lagged)
    return f if kernel == "box" else jnp.minimum(f, 1.0)  # on 0/1 channels: any in the window


def channels(observations, action):
    """[..., T, 4] child observations + [..., T] joint action -> [..., T, 8] channels."""
    onehot = jax.nn.one_hot(action, NUM_ACTIONS, dtype=jnp.float32)[..., :4]
    return jnp.concatenate([jnp.asarray(observations, jnp.float32), onehot], -1)


def history_features(x, num_scales: int = 16, kernel: str = "box"):
    """[T, C] channels -> [T, C * num_scales] kernel features over the strict past."""
    T, C = x.shape
    padded = jnp.concatenate([jnp.zeros((num_scales, C), x.dtype), x], 0)
    # lagged[t, l, c] = x[t - 1 - l, c]
    idx = jnp.arange(T)[:, None] + num_scales - 1 - jnp.arange(num_scales)[None, :]
    lagged = padded[idx]
    f = _apply("wl,tlc->tcw", lagged, num_scales, kernel)
    return f.reshape(T, C * num_scales)


def session_features(sessions: Sessions, num_scales: int = 16,
                     kernel: str = "box") -> jax.Array:
    """Sessions -> [N, T, 128] features (padding seconds are zero-weighted downstream)."""
    x = channels(sessions.observations, sessions.action)
    return jax.vmap(lambda s: history_features(s, num_scales, kernel))(x)


def features_from_buffer(buffer, num_scales: int = 16, kernel: str = "box"):
    """Online version for a deployed robot: buffer [num_scales, C] with row l = x(t - 1 - l)
    -> [C * num_scales] features, identical to :func:`history_features` at time t."""
    return _apply("wl,lc->cw", buffer, num_scales, kernel).reshape(-1)


def push(buffer, x):
    """Shift the online buffer by one second, x = the channels of the second just ended."""
    return jnp.concatenate([x[None], buffer[:-1]], 0)

