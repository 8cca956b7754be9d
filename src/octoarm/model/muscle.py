"""Muscle laws of the arm (MODEL.md section 4).

Hill-type law (MODEL.md 4.2, [PR])::

    F = A sigma_max ( a f_a(lambda) f_v(v*) + f_p(lambda) )
    lambda = l / l_m,   v* = (dl/dt) / (v_max_per_lm l_m)   (> 0 lengthening)

Force-velocity (MODEL.md 4.3, [PR])::

    f_v(v*) = 0 (v* <= -1),  1 + v* (-1 < v* < 0.8),  1.8 (v* >= 0.8)

smoothed to C^1 over a band of width ``w = fv_smoothing`` around each kink
(MODEL.md 4.3 [REC], width 0.02; ``w = 0`` keeps the exact piecewise form)::

    |v* + 1|   < w/2:  f_v = (v* + 1 + w/2)^2 / (2 w)
    |v* - 0.8| < w/2:  f_v = 1.8 - (0.8 + w/2 - v*)^2 / (2 w)

Force-length curves are strategies (:class:`ForceLengthCurves`): the
placeholder of MODEL.md 4.5 (:class:`PlaceholderCurves`, the default, [REC]),
a family that contains it (:class:`PlaceholderFamilyCurves`: the zeros of f_a
and the exponent of its top as parameters, issue 16) or tabulated data with
monotone cubic (Fritsch-Carlson / PCHIP) interpolation (:class:`TabulatedCurves`).

The linear variant of MODEL.md 4.6 (:class:`LinearMuscleLaw`) is offered as
an option::

    F = (A / l_r) [ (T_p + a T_a)(l - l_0) + alpha_0 dl/dt ],  F >= 0

Every law returns the tension split into a *static* (elastic) part, a
function of length and activation only, and a *damping* part, the rest; the
stiffness method (STIFFNESS.md 1) uses the static part.

Damping coefficients per muscle group (issue 14; the RL-benchmark arm damps
its groups differently): ``HillMuscleLaw.c_visc`` and
``LinearMuscleLaw.damping_coefficient`` are either one scalar for every
muscle (the default, as before) or a (3,) array of (ventral longitudinal,
dorsal longitudinal, transverse) values, broadcast to the muscles in the
order of :mod:`octoarm.model.layout` (:func:`per_muscle`).
"""

from __future__ import annotations

import abc
import math
from decimal import Decimal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from octoarm.batching import as_jax

FV_LOWER_KINK = -1.0  # v* at which the active force vanishes (shortening at v_max)
FV_UPPER_KINK = 0.8  # v* at which the lengthening plateau starts
FV_PLATEAU = 1.8  # f_v on the lengthening plateau


def _as_f64(value) -> Array:
    """Numeric parameters are float64 array leaves: changing one never recompiles, and they vmap."""
    if isinstance(value, jax.core.Tracer):
        return jnp.asarray(value, dtype=jnp.float64)
    return as_jax(np.asarray(value, dtype=np.float64))  # on the host: no compilation


#: Muscle groups in the order of a per-group (3,) coefficient, and of :mod:`octoarm.model.layout`.
MUSCLE_GROUPS = ("ventral_longitudinal", "dorsal_longitudinal", "transverse")


def per_muscle(value: Float[Array, ""] | Float[Array, " 3"], n_muscles: int) -> Array:
    """A scalar or per-group (3,) coefficient as seen by each of ``n_muscles`` = 3N + 1 muscles.

    A scalar is returned as it is (it broadcasts, and the arithmetic stays the
    one of a scalar coefficient bit for bit); a (3,) array becomes (3N+1,):
    N ventral, N dorsal longitudinal, N+1 transverse (:mod:`octoarm.model.layout`).
    """
    if value.ndim == 0:
        return value
    n = (n_muscles - 1) // 3
    return jnp.concatenate([jnp.broadcast_to(value[0], (n,)), jnp.broadcast_to(value[1], (n,)),
                            jnp.broadcast_to(value[2], (n + 1,))])


def _check_group_coefficient(owner: str, name: str, value: Array) -> None:
    """A scalar or (3,) per-group coefficient, every entry finite and >= 0 (checked when concrete)."""
    if value.shape not in ((), (len(MUSCLE_GROUPS),)):
        raise ValueError(
            f"{owner}.{name} must be a scalar or one value per muscle group {MUSCLE_GROUPS}, "
            f"shape (3,); got shape {value.shape}"
        )
    if isinstance(value, jax.core.Tracer):
        return
    arr = np.asarray(value)
    bad = np.flatnonzero(~(np.isfinite(arr.ravel()) & (arr.ravel() >= 0)))
    if bad.size:
        where = f" ({MUSCLE_GROUPS[bad[0]]})" if arr.ndim else ""
        raise ValueError(f"{owner}.{name} must be finite and >= 0; got {arr.ravel()[bad[0]]}{where}")


def force_velocity(vstar: Float[Array, ...], smoothing: float | Array) -> Float[Array, ...]:
    """Force-velocity factor f_v(v*) of MODEL.md 4.3, C^1-smoothed (dimensionless).

    ``vstar`` is the normalised lengthening velocity (dl/dt)/v_max;
    ``smoothing`` the width of the quadratic blends around the two kinks
    (0 gives the exact piecewise-linear law).
    """
    vstar = jnp.asarray(vstar)
    exact = jnp.clip(1.0 + vstar, 0.0, FV_PLATEAU)
    w = jnp.asarray(smoothing, dtype=vstar.dtype)
    half = 0.5 * w
    safe_w = jnp.where(w > 0, w, 1.0)
    low = (vstar - FV_LOWER_KINK + half) ** 2 / (2.0 * safe_w)
    high = FV_PLATEAU - (FV_UPPER_KINK + half - vstar) ** 2 / (2.0 * safe_w)
    in_low = (jnp.abs(vstar - FV_LOWER_KINK) < half) & (w > 0)
    in_high = (jnp.abs(vstar - FV_UPPER_KINK) < half) & (w > 0)
    return jnp.where(in_low, low, jnp.where(in_high, high, exact))


class ForceLengthCurves(eqx.Module):
    """Strategy: normalised active and passive force-length curves f_a, f_p.

    Both take the normalised length lambda = l / l_m and return a
    dimensionless factor (f_a(1) = 1 is the maximal isometric force).
    """

    @abc.abstractmethod
    def active(self, lam: Float[Array, ...]) -> Float[Array, ...]:
        """Active force-length factor f_a(lambda), dimensionless."""

    @abc.abstractmethod
    def passive(self, lam: Float[Array, ...]) -> Float[Array, ...]:
        """Passive force-length factor f_p(lambda), dimensionless."""

    @property
    @abc.abstractmethod
    def name(self) -> str:
        """A short name recorded in the output files."""


class PlaceholderCurves(ForceLengthCurves):
    """MODEL.md 4.5 placeholder curves [REC] (paper I's data-driven curves were not readable).

    f_a(lambda) = max(0, 1 - ((lambda - 1)/w_a)^2) with ``active_half_width``
    w_a = 0.6 (zero at 0.4 and 1.6); f_p = 0 for lambda <= 1 and
    (exp(k (lambda - 1)/w_a) - 1)/(e^k - 1) above, with ``passive_shape`` k = 4
    (f_p(1.6) = 1).
    """

    active_half_width: Array = eqx.field(converter=_as_f64, default=0.6)
    passive_shape: Array = eqx.field(converter=_as_f64, default=4.0)

    def active(self, lam):
        return jnp.maximum(0.0, 1.0 - ((lam - 1.0) / self.active_half_width) ** 2)

    def passive(self, lam):
        k = self.passive_shape
        stretch = jnp.maximum(lam - 1.0, 0.0)
        return (jnp.exp(k * stretch / self.active_half_width) - 1.0) / (jnp.exp(k) - 1.0)

    @property
    def name(self) -> str:
        return "placeholder"


#: The family's parameters at MODEL.md 4.5's placeholder: zeros of f_a at 0.4 and 1.6, exponent 2.
PLACEHOLDER_ZERO_LOW = 0.4
PLACEHOLDER_ZERO_HIGH = 1.6
PLACEHOLDER_EXPONENT = 2.0
#: The exponents :class:`PlaceholderFamilyCurves` accepts: p = 1.5 is a sharp peak at lambda = 1
#: (infinite curvature there), p = 8 a nearly flat top; outside this range the curve is a cusp
#: (p <= 1: a kink at the optimum) or a plateau with walls, neither a force-length curve.
EXPONENT_RANGE = (1.5, 8.0)


def width_of_zero(zero: float) -> float:
    """``|zero - 1|`` of a concrete zero of f_a, computed on its shortest decimal and rounded once.

    A zero written 1.6 (in a configuration or in code) means the decimal 1.6, whose distance to
    1 is 0.6; in binary 1.6 - 1 is 0.6000000000000001, which would move every value of the
    placeholder's upper limb by an ulp. Rounded this way the placeholder's zeros give its
    width 0.6 exactly on both sides.
    """
    return float(abs(Decimal(repr(float(zero))) - 1))


def _zero_of_width(width: float, side: int) -> float:
    """The zero 1 + side * width of a concrete width, as the decimal that :func:`width_of_zero`
    maps back to it (1 - 0.9 gives 0.1, not 0.09999999999999998)."""
    return float(1 + side * Decimal(repr(float(width))))


def _abs_power(u: Array, p: float) -> Array:
    """|u|^p for a static exponent: an integer power where p is integral (u^2 for p = 2, the
    placeholder's arithmetic), else |u| ** p."""
    if float(p).is_integer():
        n = int(p)
        return u**n if n % 2 == 0 else jnp.abs(u) ** n
    return jnp.abs(u) ** p


def _is_concrete_scalar(a) -> bool:
    return not isinstance(a, jax.core.Tracer) and np.ndim(a) == 0


class PlaceholderFamilyCurves(ForceLengthCurves):
    """A family of force-length curves that contains MODEL.md 4.5's placeholder (issue 16).

    ``f_a(lambda) = max(0, 1 - |(lambda - 1)/w|^p)``, with ``width_below`` w = 1 - zero_low
    for lambda < 1 and ``width_above`` w = zero_high - 1 above (dimensionless; f_a vanishes
    at the zeros and beyond, f_a(1) = 1). ``exponent`` p shapes the top: p = 2 the
    placeholder's parabola, f_a''(1) = -2/w^2; p > 2 flatter (f_a''(1) = 0), p < 2 more
    peaked; p in :data:`EXPONENT_RANGE`. f_p is the placeholder's, scaled by the upper
    width: 0 for lambda <= 1, (exp(k (lambda - 1)/w_above) - 1)/(e^k - 1) above
    (``passive_shape`` k = 4; f_p(zero_high) = 1).

    At the defaults (widths 0.6, p = 2, k = 4) every value and derivative is
    :class:`PlaceholderCurves`'s bit for bit: the arithmetic is the same (each side's
    quotient (lambda - 1)/w picked by ``jnp.where``, an integer power for integral p). The
    widths and k are float64 leaves (a sweep over the zeros batches); p is static (each
    exponent compiles once, and points of a sweep that differ in p run apart: an array
    exponent picked at p = 2 changed how XLA fused the law, and the placeholder's rounding
    with it). Build from the zeros with :meth:`from_zeros`.
    """

    width_below: Array = eqx.field(converter=_as_f64, default=0.6)
    width_above: Array = eqx.field(converter=_as_f64, default=0.6)
    exponent: float = eqx.field(static=True, converter=float, default=PLACEHOLDER_EXPONENT)
    passive_shape: Array = eqx.field(converter=_as_f64, default=4.0)

    def __check_init__(self):
        lo, hi = EXPONENT_RANGE
        if not (math.isfinite(self.exponent) and lo <= self.exponent <= hi):
            raise ValueError(f"PlaceholderFamilyCurves.exponent must be in [{lo}, {hi}]; "
                             f"got {self.exponent}")
        for name, upper in (("width_below", 1.0), ("width_above", math.inf),
                            ("passive_shape", math.inf)):
            value = getattr(self, name)
            if isinstance(value, jax.core.Tracer):
                continue
            arr = np.asarray(value)
            if not np.all(np.isfinite(arr) & (arr > 0) & (arr < upper)):
                bound = "in (0, 1) (the lower zero 1 - width_below in (0, 1))" if upper == 1.0 \
                    else "finite and > 0"
                raise ValueError(f"PlaceholderFamilyCurves.{name} must be {bound}; got {arr}")

    @classmethod
    def from_zeros(cls, zero_low: float = PLACEHOLDER_ZERO_LOW,
                   zero_high: float = PLACEHOLDER_ZERO_HIGH,
                   exponent: float = PLACEHOLDER_EXPONENT,
                   passive_shape: float = 4.0) -> PlaceholderFamilyCurves:
        """The family with f_a = 0 at ``zero_low`` in (0, 1) and ``zero_high`` > 1 (in units
        of l_m), exponent p in :data:`EXPONENT_RANGE`; widths by :func:`width_of_zero`."""
        zero_low, zero_high = float(zero_low), float(zero_high)
        if not (math.isfinite(zero_low) and 0.0 < zero_low < 1.0):
            raise ValueError(f"zero_low (the lower zero of f_a, lambda = l/l_m) must be in "
                             f"(0, 1); got {zero_low}")
        if not (math.isfinite(zero_high) and zero_high > 1.0):
            raise ValueError(f"zero_high (the upper zero of f_a, lambda = l/l_m) must be finite "
                             f"and > 1; got {zero_high}")
        lo, hi = EXPONENT_RANGE
        if not (math.isfinite(float(exponent)) and lo <= float(exponent) <= hi):
            raise ValueError(f"exponent (of f_a around lambda = 1) must be in [{lo}, {hi}]; "
                             f"got {exponent}")
        return cls(width_of_zero(zero_low), width_of_zero(zero_high), exponent, passive_shape)

    @property
    def zero_low(self) -> float:
        """The lower zero of f_a (lambda = l/l_m), for a concrete family."""
        return _zero_of_width(self.width_below, -1)

    @property
    def zero_high(self) -> float:
        """The upper zero of f_a (lambda = l/l_m), for a concrete family."""
        return _zero_of_width(self.width_above, +1)

    def active(self, lam):
        # The placeholder's arithmetic, so that its defaults round as it does in any compiled
        # context: each side divides by its scalar width and the quotient is picked (XLA turns
        # x / scalar into x * (1/scalar); a division by a picked array width rounds
        # differently), and the side is told by the sign of d, not by lam < 1 (a second use of
        # lam changes how LLVM fuses lam - 1 into a multiply-add before it).
        d = lam - 1.0
        u = jnp.where(d < 0.0, d / self.width_below, d / self.width_above)
        return jnp.maximum(0.0, 1.0 - _abs_power(u, self.exponent))

    def passive(self, lam):
        k = self.passive_shape
        stretch = jnp.maximum(lam - 1.0, 0.0)
        return (jnp.exp(k * stretch / self.width_above) - 1.0) / (jnp.exp(k) - 1.0)

    @property
    def name(self) -> str:
        """``placeholder`` at the placeholder's parameters, else the family's parameters
        (``placeholder-family(zero_low=0.1, zero_high=1.6, exponent=2.0)``); a batched or
        traced family (no single curve) is ``placeholder-family``."""
        leaves = (self.width_below, self.width_above, self.passive_shape)
        if not all(_is_concrete_scalar(a) for a in leaves):
            return "placeholder-family"
        k = float(self.passive_shape)
        if (float(self.width_below) == width_of_zero(PLACEHOLDER_ZERO_LOW)
                and float(self.width_above) == width_of_zero(PLACEHOLDER_ZERO_HIGH)
                and self.exponent == PLACEHOLDER_EXPONENT and k == 4.0):
            return "placeholder"
        shape = "" if k == 4.0 else f", passive_shape={k!r}"
        return (f"placeholder-family(zero_low={self.zero_low!r}, zero_high={self.zero_high!r}, "
                f"exponent={self.exponent!r}{shape})")


def _pchip_slopes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Fritsch-Carlson monotone slopes at the knots (concrete NumPy, run once at build)."""
    h = np.diff(x)
    delta = np.diff(y) / h
    m = np.zeros_like(y)
    if len(x) == 2:
        m[:] = delta[0]
        return m
    for i in range(1, len(x) - 1):
        if delta[i - 1] * delta[i] <= 0:
            m[i] = 0.0
        else:
            w1 = 2 * h[i] + h[i - 1]
            w2 = h[i] + 2 * h[i - 1]
            m[i] = (w1 + w2) / (w1 / delta[i - 1] + w2 / delta[i])
    m[0] = delta[0]
    m[-1] = delta[-1]
    return m


def _hermite(x: Array, xs: Array, ys: Array, ms: Array) -> Array:
    """Cubic Hermite interpolation, constant extrapolation outside the table."""
    xc = jnp.clip(x, xs[0], xs[-1])
    i = jnp.clip(jnp.searchsorted(xs, xc, side="right") - 1, 0, xs.shape[0] - 2)
    h = xs[i + 1] - xs[i]
    t = (xc - xs[i]) / h
    h00 = (1 + 2 * t) * (1 - t) ** 2
    h10 = t * (1 - t) ** 2
    h01 = t**2 * (3 - 2 * t)
    h11 = t**2 * (t - 1)
    return h00 * ys[i] + h10 * h * ms[i] + h01 * ys[i + 1] + h11 * h * ms[i + 1]


class TabulatedCurves(ForceLengthCurves):
    """Force-length curves from tabulated data, monotone cubic (PCHIP) interpolation.

    Outside the tabulated range the first/last value is held. Build with
    :meth:`from_tables`, which validates the data.
    """

    active_lambda: Array
    active_value: Array
    active_slope: Array
    passive_lambda: Array
    passive_value: Array
    passive_slope: Array

    @classmethod
    def from_tables(cls, active_lambda, active_value, passive_lambda, passive_value):
        """Build from (lambda, f) tables; lambdas strictly increasing, values >= 0."""
        arrays = []
        for name, xs, ys in (
            ("active", active_lambda, active_value),
            ("passive", passive_lambda, passive_value),
        ):
            xs = np.asarray(xs, dtype=np.float64)
            ys = np.asarray(ys, dtype=np.float64)
            if xs.ndim != 1 or xs.shape != ys.shape or xs.size < 2:
                raise ValueError(
                    f"{name} force-length table needs two 1-D arrays of equal length >= 2, "
                    f"got shapes {xs.shape} and {ys.shape}"
                )
            if np.any(np.diff(xs) <= 0):
                raise ValueError(f"{name} force-length lambdas must increase strictly: {xs}")
            if np.any(ys < 0) or not np.all(np.isfinite(ys)):
                raise ValueError(f"{name} force-length values must be finite and >= 0: {ys}")
            arrays += [jnp.asarray(xs), jnp.asarray(ys), jnp.asarray(_pchip_slopes(xs, ys))]
        return cls(*arrays)

    def active(self, lam):
        return _hermite(lam, self.active_lambda, self.active_value, self.active_slope)

    def passive(self, lam):
        return _hermite(lam, self.passive_lambda, self.passive_value, self.passive_slope)

    @property
    def name(self) -> str:
        return "tabulated"


class MuscleLaw(eqx.Module):
    """Strategy: tension of each muscle from length, lengthening speed and activation."""

    @abc.abstractmethod
    def tension(
        self,
        length: Float[Array, " M"],
        velocity: Float[Array, " M"],
        activation: Float[Array, " M"],
        area: Float[Array, " M"],
        optimal_length: Float[Array, " M"],
        rest_length: Float[Array, " M"],
    ) -> tuple[Float[Array, " M"], Float[Array, " M"]]:
        """Return (static tension, damping tension) in N; their sum is the full tension >= 0."""

    @property
    @abc.abstractmethod
    def name(self) -> str:
        """A short name recorded in the output files."""


class HillMuscleLaw(MuscleLaw):
    """Hill-type law of MODEL.md 4.2 (the default, [PR]).

    Fields: ``sigma_max`` (N/m^2, 8e4), ``v_max_per_lm`` (1/s, 10: v_max = 10 l_m
    per second), ``fv_smoothing`` (C^1 band width in v*, 0.02 [REC]),
    ``c_visc`` (optional passive damping coefficient, MODEL.md 4.7, default 0
    [REC]: not part of the paper's model; dimensionless, a scalar or one value
    per muscle group, see :func:`per_muscle`), ``curves`` (f_a, f_p),
    ``velocity_dependent`` (False forces f_v = 1: conservative muscles).

    Static tension: A sigma_max (a f_a + f_p). Damping tension:
    A sigma_max a f_a (f_v - 1) + c_visc sigma_max A v*.
    """

    sigma_max: Array = eqx.field(converter=_as_f64, default=8e4)
    v_max_per_lm: Array = eqx.field(converter=_as_f64, default=10.0)
    fv_smoothing: Array = eqx.field(converter=_as_f64, default=0.02)
    c_visc: Array = eqx.field(converter=_as_f64, default=0.0)
    # a factory, not an instance: an instance would build JAX arrays when this module is imported
    curves: ForceLengthCurves = eqx.field(default_factory=PlaceholderCurves)
    velocity_dependent: bool = eqx.field(static=True, default=True)

    def __check_init__(self):
        _check_group_coefficient("HillMuscleLaw", "c_visc", self.c_visc)

    def tension(self, length, velocity, activation, area, optimal_length, rest_length):
        lam = length / optimal_length
        vstar = velocity / (self.v_max_per_lm * optimal_length)
        f_max = area * self.sigma_max
        active = activation * self.curves.active(lam)
        static = f_max * (active + self.curves.passive(lam))
        # f_v >= 0 so the total a f_a f_v + f_p stays >= 0 (muscles only pull).
        if self.velocity_dependent:
            damping = f_max * active * (force_velocity(vstar, self.fv_smoothing) - 1.0)
        else:  # f_v forced to 1: conservative muscles (energy tests, MODEL.md 8)
            damping = jnp.zeros_like(static)
        damping = damping + per_muscle(self.c_visc, length.shape[0]) * f_max * vstar
        return static, damping

    @property
    def name(self) -> str:
        return "hill"


class LinearMuscleLaw(MuscleLaw):
    """Linear muscle variant of MODEL.md 4.6 (optional; [PR-impl] tuning values).

    F = (A / l_r) [ (T_p + a T_a)(l - l_0) + alpha_0 dl/dt ], clipped at F >= 0,
    with l_0 = ``zero_force_fraction`` l_r. Fields in N/m^2 (T_a, T_p) and
    N s/m^2 (alpha_0; a scalar or one value per muscle group, see
    :func:`per_muscle`). The clip is applied to the total; the static part is
    the clipped elastic term and the damping part the remainder.
    """

    active_modulus: Array = eqx.field(converter=_as_f64, default=1.32e5)
    passive_modulus: Array = eqx.field(converter=_as_f64, default=2e3)
    damping_coefficient: Array = eqx.field(converter=_as_f64, default=9.0)
    zero_force_fraction: Array = eqx.field(converter=_as_f64, default=0.8)

    def __check_init__(self):
        _check_group_coefficient("LinearMuscleLaw", "damping_coefficient", self.damping_coefficient)

    def tension(self, length, velocity, activation, area, optimal_length, rest_length):
        scale = area / rest_length
        stretch = length - self.zero_force_fraction * rest_length
        elastic = scale * (self.passive_modulus + activation * self.active_modulus) * stretch
        alpha = per_muscle(self.damping_coefficient, length.shape[0])
        total = jnp.maximum(elastic + scale * alpha * velocity, 0.0)
        static = jnp.maximum(elastic, 0.0)
        return static, total - static

    @property
    def name(self) -> str:
        return "linear"
