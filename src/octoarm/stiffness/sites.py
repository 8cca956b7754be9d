"""Site-selection rules shared by the studies and their figures."""

from __future__ import annotations

import numpy as np


def interior_sites(n_sites: int) -> np.ndarray:
    """Sites away from both ends: without the two nearest the clamped base and the two at the tip.

    An arm of fewer than 5 sites has no such interior; then every site.
    """
    return np.arange(2, n_sites - 2) if n_sites >= 5 else np.arange(n_sites)
