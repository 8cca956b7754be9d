"""The options of the arm model as plain enums: no JAX, so a configuration can be checked
before JAX is imported (:mod:`octoarm.io.config`). :mod:`octoarm.model.params` re-exports
them; import them from there."""

from __future__ import annotations

import enum


class DragArea(enum.Enum):
    """Reference area of the water drag on a segment (MODEL.md 6.2, 12.2)."""

    SIDE = "side"  # S = l_k(t) d_k for both components [REC]
    PROJECTED_SURFACE = "projected+surface"  # [PR-impl]: projected area (perp), surface area (tan)


class DragVelocity(enum.Enum):
    """Velocity entering the drag law (MODEL.md 6.2, 12.2)."""

    CENTROID = "centroid"  # mean of the four corner velocities, F/4 to each corner [REC]
    NODE = "node"  # [RL]: each node's own velocity along the adjacent longitudinal edge


class BaseCondition(enum.Enum):
    """How the base boundary (nodes v_0, d_0) is held (MODEL.md 7, 12.7).

    ``CLAMPED`` (default, [REC]): both base nodes fixed in space. ``PINNED``
    ([RL]): the two base nodes form a rigid bar turning freely about its fixed
    midpoint, one rotational degree of freedom (:mod:`octoarm.model.base`).
    ``FREE``: no base condition (single-segment and momentum tests; what
    ``clamp_base=False`` gives).
    """

    CLAMPED = "clamped"
    PINNED = "pinned"
    FREE = "free"


class StaticPressureLoad(enum.Enum):
    """Which loads the static pressure responds to (STIFFNESS.md 1, MODEL.md 5.4).

    ``CONFIGURATION_ONLY`` (the default, issue 16): the multiplier of the
    muscle elastic forces and gravity alone, so the static force is a
    function of configuration and activation only, K = -dF_static/dx is the
    derivative the paper's eq. 2 defines, and the estimate converges as
    dt_probe shrinks (to the instantaneous limit,
    :func:`octoarm.stiffness.limits.instantaneous_limit`; reaching arm at
    t = 0.125 s, base site: 1744 N/m at dt_probe = 1 ms, 1716 N/m at 3 ms).
    ``WITH_EXTERNAL``: the static pressure is the multiplier with every
    velocity term set to zero, computed from all the static loads, the probe
    force included, as MODEL.md 5.4 lists f_static and as STIFFNESS.md 1
    words it ("the pressure computed with all velocity terms set to zero"):
    the spec read literally, and what the reproduction's configurations
    (``configs/reaching.toml``, ``configs/bending.toml``) name, so that the
    paper-comparison rows are those of the method as specified. In a static
    equilibrium this is the actual pressure. Its response to the probe force
    enters dF_static without any displacement, so the estimate grows as
    C/dt_probe^2 as the interval shrinks (same site: 2.4e5 N/m at 1 ms,
    8.1e4 N/m at 3 ms): at short intervals it measures the probe's inertia,
    not a stiffness, which is why it is not the default.
    The reaching study reports both; they give differently oriented ellipses
    at 2 ms (see its summary and docs/identify.md).
    The pressure's response to the external force is always reported apart
    (``ForceBreakdown.pressure_external``).
    """

    WITH_EXTERNAL = "with_external"
    CONFIGURATION_ONLY = "configuration_only"


__all__ = ["BaseCondition", "DragArea", "DragVelocity", "StaticPressureLoad"]
