"""How well a model's output follows measured data."""

from __future__ import annotations

import numpy as np


def nrmse_fit_pct(y: np.ndarray, y_hat: np.ndarray) -> float:
    """Normalised RMS fit in %: 100 (1 - ||y - y_hat|| / ||y - mean(y)||).

    100 % is a perfect fit, 0 % no better than the mean, negative worse (MATLAB's
    ``compare``/``goodnessOfFit`` "NRMSE" fit, Ljung, System Identification, 2nd ed., 16.6).
    A constant ``y`` has no variation to explain: ValueError.
    """
    y = np.asarray(y, dtype=float)
    y_hat = np.asarray(y_hat, dtype=float)
    if y.shape != y_hat.shape or y.size == 0:
        raise ValueError(f"y {y.shape} and y_hat {y_hat.shape} must be equal, non-empty shapes")
    spread = float(np.linalg.norm(y - y.mean()))
    if spread == 0.0:
        raise ValueError("y is constant: the normalised fit is undefined")
    return 100.0 * (1.0 - float(np.linalg.norm(y - y_hat)) / spread)
