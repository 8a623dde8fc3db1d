"""Coded sessions with planted lagged contingencies, from a generator of their own (numpy only;
nothing of the project's triad simulator): the teacher gives feedback ``feedback_lag`` seconds
after a right answer with probability ``feedback_p`` and a hint ``hint_lag`` seconds after a wrong
one with probability ``hint_p``, and otherwise repeats the name or asks a question at a small
background rate. The child touches at random, more often and more often right in the 3 s after a
hint, touches again after a right answer, and wanders off now and then. No robot.

The teacher's action of each second is drawn from :func:`planted_probs` of the history, so those
probabilities are the exact policy (the oracle of Table I).
"""

import numpy as np

from mjxcoach.imitation import data

RIGHT, WRONG, AFTER_RIGHT, FAR = range(4)  # the child channels (data.OBSERVATIONS order)


def planted_probs(obs, t, feedback_lag=2, feedback_p=0.8, hint_lag=1, hint_p=0.5,
                  background=0.02):
    """P(teacher action at second t) [5] from the child channels obs [T, 4] before t."""
    right = t >= feedback_lag and obs[t - feedback_lag, RIGHT] > 0
    wrong = t >= hint_lag and obs[t - hint_lag, WRONG] > 0
    p = np.zeros(data.NUM_ACTIONS)
    p[data.FEEDBACK] = feedback_p * right
    p[data.HINT] = (1.0 - p[data.FEEDBACK]) * hint_p * wrong
    rest = 1.0 - p[data.FEEDBACK] - p[data.HINT]
    p[data.REPEAT] = p[data.ASK] = rest * background
    p[data.NONE] = rest * (1.0 - 2 * background)
    return p


def planted_cohort(seed: int, num_children: int = 8, seconds=(240, 300), touch=0.08,
                   **contingencies):
    """-> (Sessions, planted probabilities [N, T, 5]) padded to a multiple of 60 s."""
    rng = np.random.default_rng(seed)
    T = data.padded_length(seconds[1])
    N = num_children
    obs = np.zeros((N, T, 4), np.float32)
    teacher = np.full((N, T), data.NONE, np.int32)
    probs = np.zeros((N, T, data.NUM_ACTIONS))
    probs[..., data.NONE] = 1.0
    lengths = rng.integers(seconds[0], seconds[1] + 1, N)
    for n in range(N):
        knowledge = rng.uniform(0.4, 0.7)
        far, since_hint, since_right = False, 99, 99
        for t in range(lengths[n]):
            p = planted_probs(obs[n], t, **contingencies)
            probs[n, t] = p
            teacher[n, t] = rng.choice(data.NUM_ACTIONS, p=p)
            since_hint = 0 if teacher[n, t] == data.HINT else since_hint + 1
            far = rng.random() < (0.8 if far else 0.01)
            if far:
                obs[n, t, FAR] = 1
                continue
            helped = since_hint <= 3
            if rng.random() < touch + 0.3 * helped:
                right = rng.random() < min(knowledge + 0.3 * helped, 1.0)
                obs[n, t, RIGHT if right else WRONG] = 1
                since_right = 0 if right else since_right + 1
            else:
                since_right += 1
                if since_right <= 3 and rng.random() < 0.3:
                    obs[n, t, AFTER_RIGHT] = 1
    mask = np.arange(T)[None] < lengths[:, None]
    robot = np.full((N, T), data.NONE, np.int32)
    sessions = data.Sessions(obs, data.joint_action(teacher, robot), teacher, robot, mask,
                             np.arange(N, dtype=np.int32))
    return sessions, probs
