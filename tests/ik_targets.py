"""Reachable IK targets shared by the IK tests: the tips of seeded random in-limit configurations."""

from __future__ import annotations

import numpy as np


def fk_targets(chain, n: int, seed: int) -> np.ndarray:
    """(n, 3) [m, the chain's base frame] tips of ``n`` random in-limit configurations drawn with ``seed``."""
    return np.array([chain.fk(q) for q in chain.random_q(np.random.default_rng(seed), n)])
