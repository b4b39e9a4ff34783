"""Fixed-point log-odds arithmetic: the one scale, logit and the conversions between nats, fixed
point and probability. A leaf module (imports nothing of ours), so every map and model can use it.
"""

from __future__ import annotations

import math

import numpy as np

#: Fixed-point units per nat of log-odds: a delta is rounded to 2**-24 nat (6e-8), far below any
#: evidence a sample carries; an int64 cell holds 4e10 maximal (13.8 nat) samples before overflow.
LOGODDS_SCALE: int = 2**24


def logit(p: float) -> float:
    """log(p / (1 - p)) in nats, for 0 < p < 1."""
    return math.log(p) - math.log1p(-p)


def to_q(nats: float | np.ndarray) -> np.ndarray:
    """Nats to fixed-point int64 (round half to even)."""
    return np.rint(np.asarray(nats, dtype=np.float64) * LOGODDS_SCALE).astype(np.int64)


def probability_from_q(logodds_q: np.ndarray) -> np.ndarray:
    """P = 1 / (1 + exp(-l)) as float64, same shape as `logodds_q`."""
    l_nats = np.asarray(logodds_q, dtype=np.float64) / LOGODDS_SCALE
    return 0.5 * (1.0 + np.tanh(0.5 * l_nats))  # stable for any magnitude
