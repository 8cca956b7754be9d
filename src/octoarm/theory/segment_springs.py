"""Segment springs from the model's own muscle law, and the analytic tangential stiffness along the arm.

Held et al. 2012, Section V, eqs. 3, 4, 6, 7, 9 (formulas in
:mod:`octoarm.theory.single_segment`); STIFFNESS.md 4c. The paper's single
segment (Fig. 7) is a rectangle of constant area ``A`` with four equal corner
masses, two springs of stiffness ``k_x`` along ``x`` and two of stiffness
``k_y`` along ``y``. This module maps each segment of the arm of MODEL.md
onto that rectangle, using the muscle law the simulator uses, and combines
the segments along the arm with eq. 7.

**Spring constants (the local slope of the muscle law).** For every muscle
``j`` the static tension of the simulator's law (``ArmParams.muscle_law``,
its static part: zero lengthening velocity, i.e. ``f_v = 1``, no damping,
MODEL.md 4.2) at the actual activation ``a_j`` and length ``l_j``::

    T_j = T(l_j; a_j)                 (N)
    k_j = dT/dl (l_j; a_j)            (N/m, by jax.jvp through the same function)

**Which side is x.** ``l_x`` is the side along which the stiffness is
wanted, so for the tangential stiffness it is the segment's length along the
arm: the mass group that moves in the paper (V-A, "the dorsal and ventral
masses as a single mass group"; Fig. 8) is the pair of nodes of the distal
boundary, and eq. 7 puts the segments' ``k_xx`` in series along the arm. The
two ``x`` springs are the segment's ventral and dorsal longitudinal muscles,
the two ``y`` springs the transverse muscles of its two boundaries. (The
paper's text calls the ``l_x`` muscles "transverse"; its mass grouping and
eq. 7 need ``l_x`` along the arm. Eq. 4 is symmetric in ``k_x``, ``k_y``,
so the zero-rest-length equilibrium model does not depend on this.)

**Combining the muscles of a segment k** (boundaries k and k + 1):

* longitudinal, parallel pair: ``2 k_x = k_V + k_D``; length
  ``l_x = (l_V + l_D)/2``;
* transverse: boundary i's muscle is shared by segments i - 1 and i
  (MODEL.md 4.4, 12.3). :attr:`TransverseShare.TRIBUTARY` (default) gives
  segment k the part of it that lies in the segment, the tributary fraction
  ``s_ik = (l_k/2) / ((l_(i-1) + l_i)/2)`` of its fibre area (1/2 inside the
  arm, 1 at the base and tip boundaries, whose muscles only serve one
  segment): exactly the paper's two transverse muscles per segment of area
  ``w l/2`` each. ``2 k_y = s_kk k_T,k + s_(k+1)k k_T,k+1``.
  :attr:`TransverseShare.WHOLE` counts each shared muscle fully in both of
  its segments (an alternative reading, doubling ``k_y`` inside the arm);
* area ``A`` = the segment's constant area (``ArmParams.rest_area``), and
  ``l_y = A / l_x``, the width of the rectangle of that area and length.

**Rest lengths** (:class:`RestLengthChoice`). Each muscle is replaced by a
linear spring ``k_j (l - l0_j)``; a pair of springs moving together is one
spring of stiffness ``sum k_j`` through their summed force, so::

    2 k_x (l_x - l_x0) = sum_long  k_j (l_j - l0_j)
    2 k_y (l_y - l_y0) = sum_trans s_j k_j (l_j - l0_j)

``TANGENT`` (default, [REC]): ``l0_j = l_j - T_j / k_j``, the zero-force
intercept of the tangent of the muscle law at the actual length: the only
choice whose linear spring has both the muscle's actual force and its
actual slope, so eq. 9 gives the model's own static force and its
derivative the model's own stiffness (for the rectangle). With the
placeholder curves of MODEL.md 4.5 at the rest point lambda = 0.8 this
intercept is exactly 0 (``f_a / f_a' = 0.8``), so there the zero- and
non-zero-rest-length models coincide. ``REST``: the muscle's rest length
``l_r`` (MODEL.md 4.4); ``OPTIMAL``: its optimal length ``l_m``. These two
keep the slope but not the force.

**The four models** (:class:`TheoryModel`; STIFFNESS.md 4c), per segment:

* ``ZERO_REST_EQUILIBRIUM``: eq. 4, ``8 k_x k_y / (k_x + k_y)``;
* ``ZERO_REST_ACTUAL``: eq. 3 at the actual ``l_x``;
* ``REST_LENGTH_EQUILIBRIUM``: eq. 6 at the root of eq. 9 (solved
  numerically, :func:`equilibrium_length`);
* ``REST_LENGTH_ACTUAL``: eq. 6 at the actual ``l_x`` (the paper's formula as
  printed; it equals ``-dF/dl_x`` only at the equilibrium, see
  :mod:`octoarm.theory.single_segment`);

and, not one of the paper's four, ``REST_LENGTH_EXACT``: the exact
``-dF/dl_x`` of eq. 9 at the actual ``l_x``.

**Along the arm** (:class:`ChainRule`). ``SERIES_PARALLEL`` (the paper's eq.
7, :func:`octoarm.theory.single_segment.k_series_parallel`): at boundary b
the two proximal segments in series, in parallel with the one distal
segment (none at the tip). ``SERIES_PROXIMAL`` (beyond the paper): every
segment between the clamped base and b in series and nothing distal, the
static stiffness of a clamped chain of springs with a free end.

**Units of the site force** (:class:`SiteForce`). ``F`` of eqs. 3 and 9 is
the force on the two-node mass group (its ``-2 k_x (l_x - l_x0)`` counts
both x springs). The probe's site force is the *mean* of the two nodes'
static forces (the paper, Section III; :class:`OctopusArmModel`), half the
group's force, while the site moves with the group: a chain spring of
stiffness ``k_xx`` between a held boundary and the site gives a probed
stiffness ``k_xx / 2`` (``NODE_MEAN``, the default). (For the free symmetric
rectangle of Appendix A both groups move, the site by ``dl_x / 2``, and the
probed stiffness is ``k_xx`` itself: the factor of the test of a single
segment.) ``GROUP_SUM`` keeps eq. 7's value, the paper's literal use.

**What the formulas assume, against the arm model.** Eqs. 3-9 are exact for
the free rectangle of Appendix A (four equal masses, internal forces only,
both mass groups moving apart) with the static pressure of the
*configuration* (``StaticPressureLoad.CONFIGURATION_ONLY``): a simulated
free segment pushed symmetrically matches eq. 6 to ~1e-10 relative
(tests/test_theory_study.py). The paper's Fig. 8 ("left end held fixed")
claims the same stiffness for a segment with a fixed proximal end; with the
model's clamped base (both base nodes fixed, MODEL.md 7, 12.7) the base
width cannot follow the stretch, the tip width must shrink twice as much,
and a square segment at equal activations has the group stiffness ``6 k``
instead of eq. 4's ``4 k`` (derived and tested there). Along the arm, eq. 7
treats the segments as 1-D springs; in the model every segment's area
constraint couples its length to both of its widths, which it shares with
its neighbours, so a probe at one boundary deforms the whole proximal arm.

**Undefined values.** A spring with a slope ``<= 0`` (an inactive muscle
shorter than ``l_m``, or one past the top of its active curve) makes the
rectangle ill-posed: :attr:`SegmentSprings.defined` is False there, every
model returns NaN for that segment, and every site whose eq. 7 (or chain)
stiffness uses it is NaN as well. :func:`mean_absolute_percent_error` says
which sites it covers.
"""

from __future__ import annotations

import enum

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from octoarm.runtime import kernel
from octoarm.model.forces import muscle_state
from octoarm.model.layout import dorsal_slice, transverse_slice, ventral_slice
from octoarm.model.params import ArmParams
from octoarm.theory import single_segment as ss

N_BRACKET_DOUBLINGS = 64  # upper-bracket doublings for eq. 9: 2^64 times the first guess is ample
N_BISECTION = 96  # halvings after the bracket is found: below float64 resolution of any bracket


class RestLengthChoice(enum.Enum):
    """Rest length ``l0`` of each muscle's linear spring (module docstring)."""

    TANGENT = "tangent"  # zero-force intercept of the tangent at the actual length [REC]
    REST = "rest"  # the muscle's rest length l_r (MODEL.md 4.4)
    OPTIMAL = "optimal"  # the muscle's optimal length l_m (MODEL.md 4.4)


class TransverseShare(enum.Enum):
    """How a transverse muscle shared by two segments is split between them (MODEL.md 12.3)."""

    TRIBUTARY = "tributary"  # the fraction of its fibre area lying in the segment [REC]
    WHOLE = "whole"  # counted fully in each of its segments


class TheoryModel(enum.Enum):
    """A single-segment stiffness model (STIFFNESS.md 4c; module docstring)."""

    ZERO_REST_EQUILIBRIUM = "zero_rest_equilibrium"  # eq. 4
    ZERO_REST_ACTUAL = "zero_rest_actual"  # eq. 3 at the actual l_x
    REST_LENGTH_EQUILIBRIUM = "rest_length_equilibrium"  # eq. 6 at the root of eq. 9
    REST_LENGTH_ACTUAL = "rest_length_actual"  # eq. 6 at the actual l_x
    REST_LENGTH_EXACT = "rest_length_exact"  # -dF/dl_x of eq. 9 at the actual l_x (not the paper's)


#: The paper's four models, in the order of its Figure 12.
PAPER_MODELS = (
    TheoryModel.ZERO_REST_EQUILIBRIUM,
    TheoryModel.ZERO_REST_ACTUAL,
    TheoryModel.REST_LENGTH_EQUILIBRIUM,
    TheoryModel.REST_LENGTH_ACTUAL,
)


class ChainRule(enum.Enum):
    """How segment stiffnesses combine into the stiffness at a boundary (module docstring)."""

    SERIES_PARALLEL = "series_parallel"  # eq. 7: two proximal in series, parallel with one distal
    SERIES_PROXIMAL = "series_proximal"  # all proximal segments in series (static clamped chain)


class SiteForce(enum.Enum):
    """Which force the predicted stiffness refers to (module docstring)."""

    NODE_MEAN = "node_mean"  # mean of the two nodes' static forces, as probed: k_eq / 2
    GROUP_SUM = "group_sum"  # the two-node group's force, eq. 7 literally: k_eq


SITE_FORCE_FACTOR = {SiteForce.NODE_MEAN: 0.5, SiteForce.GROUP_SUM: 1.0}


class MuscleSprings(eqx.Module):
    """Every muscle's static tension and its slope at one configuration (layout order, (3N+1,))."""

    length: Float[Array, " M"]  # m
    tension: Float[Array, " M"]  # N, static part of the muscle law (f_v = 1)
    stiffness: Float[Array, " M"]  # N/m, dT/dl at the actual length and activation


class SegmentSprings(eqx.Module):
    """The rectangle of Held et al. Fig. 7 for every segment, shapes (..., N).

    ``k_x``: stiffness of each of the two springs along the arm (N/m);
    ``k_y``: of each of the two across it (N/m); ``l_x``: segment length (m);
    ``area``: ``A`` (m^2); ``l_x0``, ``l_y0``: rest lengths (m);
    ``tension_x``, ``tension_y``: force of each spring at the actual
    configuration, ``k (l - l0)`` (N).
    """

    k_x: Float[Array, "... N"]
    k_y: Float[Array, "... N"]
    l_x: Float[Array, "... N"]
    area: Float[Array, "... N"]
    l_x0: Float[Array, "... N"]
    l_y0: Float[Array, "... N"]
    tension_x: Float[Array, "... N"]
    tension_y: Float[Array, "... N"]

    @property
    def l_y(self) -> Float[Array, "... N"]:
        """Width of the rectangle, ``A / l_x`` (m)."""
        return self.area / self.l_x

    @property
    def defined(self) -> Float[Array, "... N"]:
        """True where both spring constants are finite and > 0 (the rectangle is well posed)."""
        ok = jnp.isfinite(self.k_x) & jnp.isfinite(self.k_y) & (self.k_x > 0) & (self.k_y > 0)
        return ok & jnp.isfinite(self.l_x0) & jnp.isfinite(self.l_y0)


def muscle_springs(params: ArmParams, positions: Float[Array, "N+1 2 2"], activation) -> MuscleSprings:
    """Static tension (N) and its slope dT/dl (N/m) of every muscle, from the simulator's law.

    ``positions`` (N+1, 2, 2) in m, ``activation`` (3N+1,) in [0, 1]. Uses
    :func:`octoarm.model.forces.muscle_state` for the lengths and
    ``params.muscle_law.tension`` at zero lengthening velocity (its static
    part, f_v = 1) for the tension; the slope is ``jax.jvp`` of that same
    function along the lengths (the law is elementwise in length).
    """
    pos = jnp.asarray(positions)
    act = jnp.asarray(activation)
    lengths = muscle_state(params, pos, jnp.zeros_like(pos), act).length

    def static_tension(length):
        static, _ = params.muscle_law.tension(
            length,
            jnp.zeros_like(length),
            act,
            params.muscle_area,
            params.muscle_optimal_length,
            params.muscle_rest_length,
        )
        return static

    tension, slope = jax.jvp(static_tension, (lengths,), (jnp.ones_like(lengths),))
    return MuscleSprings(lengths, tension, slope)


def transverse_shares(params: ArmParams, share: TransverseShare = TransverseShare.TRIBUTARY):
    """Fractions (proximal, distal), each (N,), of the transverse muscles of boundaries k, k+1 given to segment k."""
    share = TransverseShare(share)
    n = params.n_segments
    if share is TransverseShare.WHOLE:
        return jnp.ones(n), jnp.ones(n)
    half = 0.5 * jnp.diff(params.rest_arc_positions)  # half of every rest segment length, m
    zero = jnp.zeros(1)
    tributary = jnp.concatenate([half, zero]) + jnp.concatenate([zero, half])  # (N+1,)
    return half / tributary[:-1], half / tributary[1:]


def _spring_forces(params: ArmParams, springs: MuscleSprings, choice: RestLengthChoice):
    """Force ``k_j (l_j - l0_j)`` (N) of every muscle's linear spring at its actual length, (3N+1,).

    For ``TANGENT`` that is the muscle's own tension by construction (also for a
    muscle of zero slope, whose intercept is undefined but whose spring is a
    constant force).
    """
    if choice is RestLengthChoice.TANGENT:
        return springs.tension
    if choice is RestLengthChoice.REST:
        return springs.stiffness * (springs.length - params.muscle_rest_length)
    if choice is RestLengthChoice.OPTIMAL:
        return springs.stiffness * (springs.length - params.muscle_optimal_length)
    raise ValueError(f"unknown rest-length choice {choice!r}")


def segment_springs(
    params: ArmParams,
    positions: Float[Array, "N+1 2 2"],
    activation,
    *,
    rest_length: RestLengthChoice = RestLengthChoice.TANGENT,
    transverse_share: TransverseShare = TransverseShare.TRIBUTARY,
) -> SegmentSprings:
    """Map every segment of the arm onto the paper's rectangle (module docstring).

    ``positions`` (N+1, 2, 2) m, ``activation`` (3N+1,) in [0, 1]: one
    configuration (``jax.vmap`` over times). Returns :class:`SegmentSprings`
    with (N,) fields in N/m, m, m^2 and N.
    """
    rest_length = RestLengthChoice(rest_length)
    transverse_share = TransverseShare(transverse_share)
    n = params.n_segments
    ms = muscle_springs(params, positions, activation)
    force_lin = _spring_forces(params, ms, rest_length)  # each muscle's linear spring, N

    v, d, t = ventral_slice(n), dorsal_slice(n), transverse_slice(n)
    k_x = 0.5 * (ms.stiffness[v] + ms.stiffness[d])
    l_x = 0.5 * (ms.length[v] + ms.length[d])
    tension_x = 0.5 * (force_lin[v] + force_lin[d])

    s_prox, s_dist = transverse_shares(params, transverse_share)
    k_t = ms.stiffness[t]
    f_t = force_lin[t]
    k_y = 0.5 * (s_prox * k_t[:-1] + s_dist * k_t[1:])
    tension_y = 0.5 * (s_prox * f_t[:-1] + s_dist * f_t[1:])

    area = params.rest_area
    l_y = area / l_x
    safe_kx = jnp.where(k_x != 0, k_x, 1.0)
    safe_ky = jnp.where(k_y != 0, k_y, 1.0)
    l_x0 = jnp.where(k_x != 0, l_x - tension_x / safe_kx, jnp.nan)
    l_y0 = jnp.where(k_y != 0, l_y - tension_y / safe_ky, jnp.nan)
    return SegmentSprings(k_x, k_y, l_x, area, l_x0, l_y0, tension_x, tension_y)


@kernel(jit=jax.jit)
def equilibrium_length(A, k_x, k_y, l_x0, l_y0) -> Float[Array, ...]:
    """Stable root ``l_x`` (m) of eq. 9 for any real rest lengths, (broadcast shape).

    :func:`octoarm.theory.single_segment.equilibrium_length_rest_length`
    brackets the root for ``l_y0 >= 0`` only; the tangent rest lengths of a
    stretched muscle can be negative. Here the bracket is ``[0, hi]`` with
    ``hi`` doubled from ``max(l_x0, 0) + (k_y A^2/k_x)^(1/4)`` until eq. 9's
    force is negative there (``F > 0`` near 0: ``G(0) = k_y A^2``; ``F -> -inf``
    as ``l_x -> inf`` for ``k_x > 0``), then bisection on the sign of eq. 9
    (:func:`~octoarm.theory.single_segment.static_force_rest_length`) and one
    Newton step with its exact slope
    (:func:`~octoarm.theory.single_segment.k_xx_rest_length_exact`). The
    bisection keeps ``F(lo) > 0 >= F(hi)``: a downward crossing, a stable
    equilibrium. NaN where ``k_x <= 0`` or ``k_y <= 0`` or no bracket was found.
    """
    A, k_x, k_y, l_x0, l_y0 = jnp.broadcast_arrays(*map(jnp.asarray, (A, k_x, k_y, l_x0, l_y0)))
    ok = (k_x > 0) & (k_y > 0) & (A > 0)
    kx = jnp.where(ok, k_x, 1.0)
    ky = jnp.where(ok, k_y, 1.0)
    args = (A, kx, ky, l_x0, l_y0)

    def force(l):
        return ss.static_force_rest_length(l, *args)

    hi0 = jnp.maximum(l_x0, 0.0) + (ky * A**2 / kx) ** 0.25

    def expand(_, hi):
        return jnp.where(force(hi) > 0, 2.0 * hi, hi)

    hi = jax.lax.fori_loop(0, N_BRACKET_DOUBLINGS, expand, hi0)
    bracketed = force(hi) <= 0

    def halve(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        positive = force(mid) > 0
        return jnp.where(positive, mid, lo), jnp.where(positive, hi, mid)

    lo, hi = jax.lax.fori_loop(0, N_BISECTION, halve, (jnp.zeros_like(hi), hi))
    root = jax.lax.stop_gradient(0.5 * (lo + hi))
    slope = ss.k_xx_rest_length_exact(root, *args)  # = -dF/dl_x
    step = jnp.where(slope != 0, force(root) / jnp.where(slope != 0, slope, 1.0), 0.0)
    return jnp.where(ok & bracketed, root + step, jnp.nan)


def segment_stiffness(springs: SegmentSprings, model: TheoryModel) -> Float[Array, "... N"]:
    """Tangential stiffness ``k_xx`` (N/m) of every segment under one single-segment model.

    Returns the group-force stiffness of eqs. 3, 4, 6 (module docstring);
    NaN exactly where ``springs.defined`` is False.
    """
    model = TheoryModel(model)
    ok = springs.defined
    kx = jnp.where(ok, springs.k_x, 1.0)
    ky = jnp.where(ok, springs.k_y, 1.0)
    x0 = jnp.where(ok, springs.l_x0, 0.0)
    y0 = jnp.where(ok, springs.l_y0, 0.0)
    A, l_x = springs.area, springs.l_x
    if model is TheoryModel.ZERO_REST_EQUILIBRIUM:
        k = ss.k_xx_equilibrium_zero_rest(kx, ky)
    elif model is TheoryModel.ZERO_REST_ACTUAL:
        k = ss.k_xx_zero_rest(l_x, A, kx, ky)
    elif model is TheoryModel.REST_LENGTH_EQUILIBRIUM:
        k = ss.k_xx_rest_length(equilibrium_length(A, kx, ky, x0, y0), A, kx, ky, x0)
    elif model is TheoryModel.REST_LENGTH_ACTUAL:
        k = ss.k_xx_rest_length(l_x, A, kx, ky, x0)
    elif model is TheoryModel.REST_LENGTH_EXACT:
        k = ss.k_xx_rest_length_exact(l_x, A, kx, ky, x0, y0)
    else:  # pragma: no cover - TheoryModel() above rejects anything else
        raise ValueError(f"unknown theory model {model!r}")
    return jnp.where(ok, k, jnp.nan)


def site_stiffness(
    k_segments: Float[Array, "... N"],
    chain: ChainRule = ChainRule.SERIES_PARALLEL,
    site_force: SiteForce = SiteForce.NODE_MEAN,
) -> Float[Array, "... N"]:
    """Predicted tangential stiffness (N/m) at the probe sites, boundaries 1..N, (..., N).

    ``k_segments`` (..., N): each segment's ``k_xx`` (N/m, e.g. from
    :func:`segment_stiffness`). ``chain``: eq. 7 or the all-proximal series
    chain; ``site_force``: the factor of :data:`SITE_FORCE_FACTOR` (module
    docstring). A NaN segment makes every site that uses it NaN.
    """
    chain = ChainRule(chain)
    factor = SITE_FORCE_FACTOR[SiteForce(site_force)]
    k = jnp.asarray(k_segments)
    if chain is ChainRule.SERIES_PARALLEL:
        boundary = ss.k_series_parallel(k)[..., 1:]
    elif chain is ChainRule.SERIES_PROXIMAL:
        boundary = 1.0 / jnp.cumsum(1.0 / k, axis=-1)
    else:  # pragma: no cover
        raise ValueError(f"unknown chain rule {chain!r}")
    return factor * boundary


def predicted_tangential_stiffness(
    params: ArmParams,
    positions: Float[Array, "N+1 2 2"],
    activation,
    model: TheoryModel,
    *,
    rest_length: RestLengthChoice = RestLengthChoice.TANGENT,
    transverse_share: TransverseShare = TransverseShare.TRIBUTARY,
    chain: ChainRule = ChainRule.SERIES_PARALLEL,
    site_force: SiteForce = SiteForce.NODE_MEAN,
) -> Float[Array, " N"]:
    """One model's tangential stiffness (N/m) at sites 0..N-1 (boundaries 1..N) of one configuration."""
    springs = segment_springs(
        params, positions, activation, rest_length=rest_length, transverse_share=transverse_share
    )
    return site_stiffness(segment_stiffness(springs, model), chain, site_force)


def mean_absolute_percent_error(predicted, simulated) -> tuple[float, np.ndarray]:
    """Mean of ``100 |predicted - simulated| / |simulated|`` (%) and the mask of the sites it covers.

    A site is covered where both values are finite and ``simulated > 0``
    (a non-positive simulated stiffness has no percent error). Raises
    ``ValueError`` when no site is covered or the shapes differ.
    """
    p = np.asarray(predicted, dtype=np.float64)
    s = np.asarray(simulated, dtype=np.float64)
    if p.shape != s.shape:
        raise ValueError(f"predicted has shape {p.shape} but simulated has shape {s.shape}")
    covered = np.isfinite(p) & np.isfinite(s) & (s > 0)
    if not covered.any():
        raise ValueError("no site has both a finite prediction and a positive simulated stiffness")
    return float(np.mean(100.0 * np.abs(p[covered] - s[covered]) / s[covered])), covered
