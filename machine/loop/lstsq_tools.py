"""Small least-squares tools the machine-level candidates share."""
from __future__ import annotations

import numpy as np

from washlab.components.params import Param


def centred_lstsq(cols: list[np.ndarray], y: np.ndarray) -> np.ndarray:
    """Least squares with a free offset: columns and target centred first."""
    A = np.stack([c - c.mean() for c in cols], axis=1)
    return np.linalg.lstsq(A, y - y.mean(), rcond=None)[0]


def clip(p: Param, v: float) -> float:
    """`v` held to the range of parameter `p`."""
    return float(min(p.upper, max(p.lower, v)))
