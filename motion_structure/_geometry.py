"""Small vectorised geometry shared by the virtual-path model and the checkpoint network."""

from __future__ import annotations

import numpy as np


def segment_sq_distances(points: np.ndarray, a: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Squared distance [m^2] of each point (N, 2) to each segment ``a[j] -> a[j] + d[j]``
    (J, 2), (N, J); a zero-length segment is its point."""
    L2 = np.maximum(np.einsum("jk,jk->j", d, d), 1e-18)
    r = points[:, None, :] - a[None, :, :]
    u = np.clip(np.einsum("njk,jk->nj", r, d) / L2, 0.0, 1.0)
    e = r - u[..., None] * d[None]
    return np.einsum("njk,njk->nj", e, e)
