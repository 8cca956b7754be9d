"""Activation schedules a(t): the arm's input (MODEL.md section 9).

A schedule is an immutable strategy with ``__call__(t) -> (3N+1,)`` returning
every muscle's activation in [0, 1] at time t (s), traceable by JAX so the
integrator can compile it. Values outside [0, 1] are an error, never clipped:
builders check their parameters on concrete values, and :func:`check_activations`
checks what any schedule returns at concrete times (``simulate`` calls it at
every output time).

* :class:`TravellingWave` -- the reaching command of MODEL.md 9.1;
* :class:`DifferentialBend` -- constant dorsal/ventral/transverse activations (9.2);
* :class:`ConstantActivation` -- any constant vector;
* :class:`TabulatedActivation` -- piecewise-linear in time between tabulated rows;
* :class:`CallableActivation` -- a user function of t written with ``jax.numpy``;
* :class:`CoContractionGain` -- another schedule times a common co-contraction gain g(t),
  piecewise-linear in time (the impedance-controlled reach, :mod:`octoarm.stiffness.motion`);
* :class:`SigmoidProfile` -- per-muscle sigmoid ramps, the form the wave and the
  constant schedules are integrated in (:meth:`ActivationSchedule.kernel_form`).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from octoarm.batching import as_jax, traced
from octoarm.model.layout import dorsal_slice, n_muscles, transverse_slice, ventral_slice
from octoarm.model.params import ArmParams


class ActivationError(ValueError):
    """An activation outside [0, 1] (or of the wrong shape)."""


def check_activations(values, n_segments: int, where: str = "activation") -> np.ndarray:
    """Check concrete activations: shape (..., 3N+1), finite, within [0, 1]; return them as NumPy."""
    arr = np.asarray(values, dtype=np.float64)
    m = n_muscles(n_segments)
    if arr.shape[-1:] != (m,):
        raise ActivationError(f"{where} must have 3N+1 = {m} entries, got shape {arr.shape}")
    bad = ~np.isfinite(arr) | (arr < 0.0) | (arr > 1.0)
    if np.any(bad):
        idx = np.argwhere(bad)[0]
        raise ActivationError(
            f"{where} must lie in [0, 1]; entry {tuple(int(i) for i in idx)} "
            f"(muscle {int(idx[-1])}) is {arr[tuple(idx)]!r}"
        )
    return arr


class ActivationSchedule(eqx.Module):
    """Strategy: activation of every muscle as a function of time."""

    @abc.abstractmethod
    def __call__(self, t: Float[Array, ""]) -> Float[Array, " M"]:
        """Activations (3N+1,) in [0, 1] at time ``t`` (s)."""

    def kernel_form(self) -> ActivationSchedule:
        """The same function of time in the form the integrator is compiled for.

        JAX compiles ``simulate``'s integrator once per schedule *type*;
        schedules that are per-muscle sigmoid profiles (the travelling wave,
        constant and bending activations) return their :class:`SigmoidProfile`,
        with the same values, so that they share one compilation. Others
        return themselves.
        """
        return self


class SigmoidProfile(ActivationSchedule):
    """a_j(t) = base_j + amplitude_j sigmoid((t - delay_j) / tau_j), every parameter per muscle.

    The common form (:meth:`ActivationSchedule.kernel_form`) of
    :class:`TravellingWave` (base 0) and :class:`ConstantActivation`
    (amplitude 0, so exactly the constant values). Its values are not
    checked here: the schedules it is built from check theirs.
    """

    base: Float[Array, " M"]
    amplitude: Float[Array, " M"]
    delay_s: Float[Array, " M"]  # s
    tau_s: Float[Array, " M"]  # s, > 0

    def __call__(self, t):
        return self.base + self.amplitude * jax.nn.sigmoid((t - self.delay_s) / self.tau_s)


def _unit_interval(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ActivationError(f"{name} must lie in [0, 1], got {value!r}")
    return float(value)


def _positive(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


class TravellingWave(ActivationSchedule):
    """Reaching command (MODEL.md 9.1): a sigmoid front travelling base to tip.

    a_j(t) = gain_g a_max / (1 + exp(-(t - t_0 - s_j / v_w) / tau)), v_w = L / T_w,
    s_j the muscle's rest arc position (segment mid-length for longitudinal
    muscles, boundary position for transverse). All three groups get the same
    profile times their gain (co-activation [REC]); activation is sustained
    after the front passes [REC].
    """

    muscle_arc_positions: Float[Array, " M"]  # m
    group_gain: Float[Array, " M"]  # per-muscle gain a_V / a_D / a_T
    a_max: float
    tau_s: float
    t0_s: float
    travel_time_s: float
    length_m: float

    def __call__(self, t):
        v_w = self.length_m / self.travel_time_s
        return self.group_gain * self.a_max * jax.nn.sigmoid(
            (t - self.t0_s - self.muscle_arc_positions / v_w) / self.tau_s
        )

    def kernel_form(self) -> SigmoidProfile:
        """The wave as a :class:`SigmoidProfile`: base 0, amplitude gain a_max, delay t_0 + s_j / v_w."""
        v_w = self.length_m / self.travel_time_s
        arc = jnp.asarray(self.muscle_arc_positions)
        return SigmoidProfile(jnp.zeros_like(arc), jnp.asarray(self.group_gain) * self.a_max,
                              self.t0_s + arc / v_w, jnp.full_like(arc, self.tau_s))

    @classmethod
    def build(
        cls,
        params: ArmParams,
        a_max: float = 1.0,
        tau_s: float = 0.02,
        t0_s: float = 0.0,
        travel_time_s: float = 1.0,
        gain_ventral: float = 1.0,
        gain_dorsal: float = 1.0,
        gain_transverse: float = 1.0,
    ) -> TravellingWave:
        """Build the wave for ``params`` (defaults of MODEL.md 9.1: a_max 1, tau 0.02 s, T_w 1 s)."""
        a_max = _unit_interval("a_max", a_max)
        gains = [
            _unit_interval(name, g)
            for name, g in (
                ("gain_ventral", gain_ventral),
                ("gain_dorsal", gain_dorsal),
                ("gain_transverse", gain_transverse),
            )
        ]
        tau_s = _positive("tau_s", tau_s)
        travel_time_s = _positive("travel_time_s", travel_time_s)
        if not math.isfinite(t0_s):
            raise ValueError(f"t0_s must be finite, got {t0_s!r}")
        n = params.n_segments
        s_b = np.asarray(params.rest_arc_positions)
        s_mid = 0.5 * (s_b[:-1] + s_b[1:])
        arc = np.concatenate([s_mid, s_mid, s_b])
        gain = np.concatenate([np.full(n, gains[0]), np.full(n, gains[1]), np.full(n + 1, gains[2])])
        return cls(
            as_jax(arc),
            as_jax(gain),
            a_max,
            tau_s,
            float(t0_s),
            travel_time_s,
            float(s_b[-1]),
        )


class ConstantActivation(ActivationSchedule):
    """Constant activations (3N+1,), e.g. held at u(t0) during a stiffness probe."""

    values: Float[Array, " M"]

    def __call__(self, t):
        return self.values + 0.0 * t

    def kernel_form(self) -> SigmoidProfile:
        """The constant as a :class:`SigmoidProfile` of amplitude 0 (exactly the values)."""
        if not traced(self):  # NumPy: no compilation per operation and arm size
            values = np.asarray(self.values)
            zero = as_jax(np.zeros_like(values))
            return SigmoidProfile(as_jax(values), zero, zero, as_jax(np.ones_like(values)))
        values = jnp.asarray(self.values)
        zero = jnp.zeros_like(values)
        return SigmoidProfile(values, zero, zero, jnp.ones_like(values))

    @classmethod
    def build(cls, params: ArmParams, values) -> ConstantActivation:
        """Check ``values`` (3N+1 entries in [0, 1]) and build."""
        return cls(as_jax(check_activations(values, params.n_segments, "constant activation")))


class DifferentialBend(ConstantActivation):
    """Bending command (MODEL.md 9.2): uniform ventral a_V, dorsal a_D, transverse a_T (0.5)."""

    @classmethod
    def build(  # type: ignore[override]
        cls, params: ArmParams, dorsal: float, ventral: float, transverse: float = 0.5
    ) -> DifferentialBend:
        """Uniform dorsal/ventral longitudinal and transverse activations, each in [0, 1]."""
        n = params.n_segments
        values = np.zeros(n_muscles(n))
        values[ventral_slice(n)] = _unit_interval("ventral", ventral)
        values[dorsal_slice(n)] = _unit_interval("dorsal", dorsal)
        values[transverse_slice(n)] = _unit_interval("transverse", transverse)
        return cls(as_jax(values))


class TabulatedActivation(ActivationSchedule):
    """Activations tabulated at times (s), linear in between, held outside the table."""

    times_s: Float[Array, " T"]
    values: Float[Array, "T M"]

    def __call__(self, t):
        return jax.vmap(lambda col: jnp.interp(t, self.times_s, col), in_axes=1)(self.values)

    @classmethod
    def build(cls, params: ArmParams, times_s, values) -> TabulatedActivation:
        """Check the table (times strictly increasing, values in [0, 1]) and build."""
        times = np.asarray(times_s, dtype=np.float64)
        if times.ndim != 1 or times.size < 1 or np.any(np.diff(times) <= 0):
            raise ValueError(f"tabulated times must be a 1-D strictly increasing array, got {times}")
        vals = check_activations(values, params.n_segments, "tabulated activation")
        if vals.shape[0] != times.size:
            raise ActivationError(
                f"tabulated activation has {vals.shape[0]} rows for {times.size} times"
            )
        return cls(jnp.asarray(times), jnp.asarray(vals))


class CallableActivation(ActivationSchedule):
    """A user function ``fn(t) -> (3N+1,)`` written with ``jax.numpy`` (it is traced and compiled).

    Its values are checked at every output time of ``simulate``; values
    outside [0, 1] raise :class:`ActivationError` there.
    """

    fn: Callable = eqx.field(static=True)

    def __call__(self, t):
        return jnp.asarray(self.fn(t), dtype=jnp.float64)


class CoContractionGain(ActivationSchedule):
    """a(t) = g(t) base(t): every muscle of ``base`` times one gain g >= 0 (1), linear in time
    between the knots ``times_s`` (s) and held outside them (:mod:`octoarm.stiffness.motion`).

    ``base`` is kept in its :meth:`~ActivationSchedule.kernel_form`, so every gained wave or
    constant shares one compilation. g = 1 gives the values of that kernel form (what
    ``simulate`` integrates for ``base`` itself) bit for bit. The product is not checked here
    (``simulate`` checks it at every output time)."""

    base: ActivationSchedule
    times_s: Float[Array, " n_knots"]
    gain: Float[Array, " n_knots"]

    def __call__(self, t):
        return jnp.interp(t, self.times_s, self.gain) * self.base(t)

    @classmethod
    def build(cls, params: ArmParams, base, times_s, gain) -> CoContractionGain:
        """Check the knots (1-D, strictly increasing, s) and the gain (one finite value >= 0 per
        knot) and build; ``base`` is any schedule, constant or callable (:func:`as_schedule`)."""
        times = np.asarray(times_s, dtype=np.float64)
        g = np.asarray(gain, dtype=np.float64)
        if times.ndim != 1 or times.size < 1 or np.any(np.diff(times) <= 0) \
                or not np.all(np.isfinite(times)):
            raise ValueError(f"co-contraction gain times_s must be a 1-D strictly increasing "
                             f"array of finite times (s), got {times_s!r}")
        if g.shape != times.shape:
            raise ValueError(f"co-contraction gain must have one value per knot ({times.size}), "
                             f"got shape {g.shape}")
        bad = ~np.isfinite(g) | (g < 0)
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"co-contraction gain must be finite and >= 0; knot {i} "
                             f"(t = {times[i]:g} s) has {g[i]!r}")
        return cls(as_schedule(params, base).kernel_form(), jnp.asarray(times), jnp.asarray(g))


def as_schedule(params: ArmParams, schedule) -> ActivationSchedule:
    """Accept a schedule, a constant vector, or a callable, and return a schedule."""
    if isinstance(schedule, ActivationSchedule):
        return schedule
    if callable(schedule):
        return CallableActivation(schedule)
    return ConstantActivation.build(params, schedule)
