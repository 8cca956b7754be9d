"""The probe options as plain values: no JAX, so a configuration can be checked before JAX is
imported (:mod:`octoarm.io.config`). :mod:`octoarm.stiffness.interface` re-exports them."""

from __future__ import annotations

import enum

#: Fixed Rodas4 steps per probe interval of :class:`~octoarm.stiffness.interface.OctopusArmModel` (0.125 ms at 2 ms).
DEFAULT_PROBE_STEPS = 16


class ForceSplit(enum.Enum):
    """How the probe force F_ext is applied to the two nodes of a boundary (STIFFNESS.md 2.3).

    ``EACH``: each of the dorsal and ventral node gets F_ext (total 2 F_ext),
    the literal reading of the paper's "applied to both"; the default.
    ``HALF``: each gets F_ext / 2 (total F_ext).
    """

    EACH = "each"
    HALF = "half"


__all__ = ["DEFAULT_PROBE_STEPS", "ForceSplit"]
