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
placeholder of MODEL.md 4.5 (:class:`PlaceholderCurves`, the default, [REC])
or tabulated data with monotone cubic (Fritsch-Carlson / PCHIP)
interpolation (:class:`TabulatedCurves`).

The linear variant of MODEL.md 4.6 (:class:`LinearMuscleLaw`) is offered as
an option::

    F = (A / l_r) [ (T_p + a T_a)(l - l_0) + alpha_0 dl/dt ],  F >= 0

Every law returns the tension split into a *static* (elastic) part, a
function of length and activation only, and a *damping* part, the rest; the
stiffness method (STIFFNESS.md 1) uses the static part.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

FV_LOWER_KINK = -1.0  # v* at which the active force vanishes (shortening at v_max)
FV_UPPER_KINK = 0.8  # v* at which the lengthening plateau starts
FV_PLATEAU = 1.8  # f_v on the lengthening plateau


def _as_f64(value) -> Array:
    """Numeric parameters are float64 array leaves: changing one never recompiles, and they vmap."""
    return jnp.asarray(value, dtype=jnp.float64)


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
    [REC]: not part of the paper's model), ``curves`` (f_a, f_p),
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
        damping = damping + self.c_visc * f_max * vstar
        return static, damping

    @property
    def name(self) -> str:
        return "hill"


class LinearMuscleLaw(MuscleLaw):
    """Linear muscle variant of MODEL.md 4.6 (optional; [PR-impl] tuning values).

    F = (A / l_r) [ (T_p + a T_a)(l - l_0) + alpha_0 dl/dt ], clipped at F >= 0,
    with l_0 = ``zero_force_fraction`` l_r. Fields in N/m^2 (T_a, T_p) and
    N s/m^2 (alpha_0). The clip is applied to the total; the static part is
    the clipped elastic term and the damping part the remainder.
    """

    active_modulus: Array = eqx.field(converter=_as_f64, default=1.32e5)
    passive_modulus: Array = eqx.field(converter=_as_f64, default=2e3)
    damping_coefficient: Array = eqx.field(converter=_as_f64, default=9.0)
    zero_force_fraction: Array = eqx.field(converter=_as_f64, default=0.8)

    def tension(self, length, velocity, activation, area, optimal_length, rest_length):
        scale = area / rest_length
        stretch = length - self.zero_force_fraction * rest_length
        elastic = scale * (self.passive_modulus + activation * self.active_modulus) * stretch
        total = jnp.maximum(elastic + scale * self.damping_coefficient * velocity, 0.0)
        static = jnp.maximum(elastic, 0.0)
        return static, total - static

    @property
    def name(self) -> str:
        return "linear"
