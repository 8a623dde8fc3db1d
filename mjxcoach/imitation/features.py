"""Temporal-kernel history features of the direct approach (the paper's Fig. 4).

Channels (8): the 4 child observations and the 4 "teacher or robot" action channels (one-hot of
the joint action: repeat, ask, hint, feedback). Kernel shape: a causal **box** (moving average)
over the strictly past ``w`` seconds, ``w = 1..16``::

    f_w(t) = (1 / w) * sum_{lag=1..w} x(t - lag)        (x = 0 before the session starts)

so ``f_w`` is the fraction of the last ``w`` seconds in which the channel was on ("did the child
answer right in the last 1, 2, ..., 16 s"), always in [0, 1]; the current second is never seen
(the action at ``t`` is chosen before the child's response at ``t``). 8 channels x 16 scales =
128 features, ordered channel-major: feature ``c * 16 + (w - 1)``, so a feature *group* (one
channel over all scales, Table II) is a contiguous block of 16.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjxcoach.imitation.data import ACTIONS, NUM_ACTIONS, OBSERVATIONS

CHANNEL_NAMES = OBSERVATIONS + tuple(f"action_{a}" for a in ACTIONS[:4])
# the paper's words (Table II)
GROUP_LABELS = (
    "child gave correct answer", "child gave incorrect answer",
    "child touched after the right answer", "child far away",
    "teacher or robot said object name", "teacher or robot asked a question",
    "teacher or robot gave a hint", "teacher or robot gave feedback",
)
NUM_CHANNELS = len(CHANNEL_NAMES)


def kernel_bank(num_scales: int = 16) -> np.ndarray:
    """[num_scales, num_scales]: row w-1 weights lags 1..num_scales (box of width w)."""
    lags = np.arange(1, num_scales + 1)
    widths = np.arange(1, num_scales + 1)[:, None]
    return ((lags[None, :] <= widths) / widths).astype(np.float32)


def channels(observations, action):
    """[..., T, 4] child observations + [..., T] joint action -> [..., T, 8] channels."""
    onehot = jax.nn.one_hot(action, NUM_ACTIONS, dtype=jnp.float32)[..., :4]
    return jnp.concatenate([jnp.asarray(observations, jnp.float32), onehot], -1)


def history_features(x, num_scales: int = 16):
    """[T, C] channels -> [T, C * num_scales] box-kernel features over the strict past."""
    T, C = x.shape
    padded = jnp.concatenate([jnp.zeros((num_scales, C), x.dtype), x], 0)
    # lagged[t, l, c] = x[t - 1 - l, c]
    idx = jnp.arange(T)[:, None] + num_scales - 1 - jnp.arange(num_scales)[None, :]
    lagged = padded[idx]
    f = jnp.einsum("wl,tlc->tcw", jnp.asarray(kernel_bank(num_scales)), lagged)
    return f.reshape(T, C * num_scales)


def session_features(sessions, num_scales: int = 16):
    """Sessions -> [N, T, 128] features (padding seconds are zero-weighted downstream)."""
    x = channels(sessions.observations, sessions.action)
    return jax.vmap(lambda s: history_features(s, num_scales))(x)


def features_from_buffer(buffer, num_scales: int = 16):
    """Online version for a deployed robot: buffer [num_scales, C] with row l = x(t - 1 - l)
    -> [C * num_scales] features, identical to :func:`history_features` at time t."""
    f = jnp.einsum("wl,lc->cw", jnp.asarray(kernel_bank(num_scales)), buffer)
    return f.reshape(-1)


def push(buffer, x):
    """Shift the online buffer by one second, x = the channels of the second just ended."""
    return jnp.concatenate([x[None], buffer[:-1]], 0)


def feature_names(num_scales: int = 16) -> list[str]:
    return [f"{c}@{w}s" for c in CHANNEL_NAMES for w in range(1, num_scales + 1)]
