"""Strict TOML configuration of one simulation run (DESIGN.md: config -> params, state, schedule).

A configuration file describes one run of :func:`octoarm.sim.simulate.simulate`.
Every section and every key is optional; a missing key takes the default of
MODEL.md, read from the model's own builders (so the two cannot drift
apart). Unknown sections or keys, values of the wrong type and bad values are
:class:`ConfigError` naming the full dotted key (``arm.length_m``) and the
value. Value checks are the builders' own (:func:`~octoarm.model.params.tapered_arm`,
:meth:`~octoarm.sim.schedules.TravellingWave.build`, ...), re-raised with the
key; the muscle laws and the time grid, which have no builder, are checked
here. Every number must be finite (TOML allows ``nan`` and ``inf``).

Schema (defaults in brackets; MODEL.md section in parentheses)::

    [arm]          shape = "tapered" | "square" ["tapered"] (2, 9.2)
                   n_segments [20], length_m [0.24]
                   width_base_m [0.015], width_tip_m [0.001]     (tapered only)
                   rest_over_optimal [0.8], rho_arm [1042], rho_sea [1022],
                   gravity [9.81], c_tan [0.0256], c_per [1.013],
                   baumgarte_zeta [1], baumgarte_omega [200],
                   drag_area = "side" | "projected+surface" ["side"],
                   drag_velocity = "centroid" | "node" ["centroid"],
                   static_pressure_load = "configuration_only" | "with_external"
                   [build_arm's default: "with_external", STIFFNESS.md 1], clamp_base [true]
    [muscle]       law = "hill" | "linear" ["hill"] (4.2-4.7)
      hill:        sigma_max [8e4], v_max_per_lm [10], fv_smoothing [0.02],
                   c_visc [0], velocity_dependent [true],
                   curves = "placeholder" ["placeholder"] (4.5), or a table
      [muscle.curves]  active_lambda, active_value, passive_lambda,
                   passive_value (arrays, all required; PCHIP interpolation)
      linear:      active_modulus [1.32e5], passive_modulus [2e3],
                   damping_coefficient [9], zero_force_fraction [0.8] (4.6)
    [initial]      posture = "straight" | "bent" ["straight"] (9.1)
      bent:        straight_length_m [0.024], radius_m [0.02],
                   bend_angle_deg [135], rotation_deg [0]
    [activation]   kind = "wave" | "bend" | "constant" | "tabulated" ["wave"] (9)
      wave:        a_max [1], tau_s [0.02], t0_s [0], travel_time_s [1],
                   gain_ventral [1], gain_dorsal [1], gain_transverse [1]
      bend:        dorsal, ventral (required), transverse [0.5]
      constant:    values (required): one number for every muscle, or 3N+1 numbers
      tabulated:   times_s (required, increasing), values (required, one row
                   of 3N+1 numbers per time)
    [simulation]   duration_s [1.0; MODEL.md gives none: one wave travel time],
                   output_dt_s [0.001] (8), rtol [1e-6] (8),
                   atol_position_m [1e-9], atol_velocity_m_s [1e-7] (8)

``duration_s`` must be a whole number of ``output_dt_s``. The posture's
values depend on the arm's widths and are checked by :func:`build_run`
(still as :class:`ConfigError`); everything else is checked by
:func:`parse_config`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import enum
import inspect
import math
import os
import re
import reprlib
import tomllib
import types
import typing
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from octoarm.model.layout import n_muscles
from octoarm.model.muscle import (
    HillMuscleLaw,
    LinearMuscleLaw,
    MuscleLaw,
    PlaceholderCurves,
    TabulatedCurves,
)
from octoarm.model.params import (
    ArmParams,
    DragArea,
    DragVelocity,
    StaticPressureLoad,
    build_arm,
    square_arm,
    tapered_arm,
)
from octoarm.model.posture import ArmState, BentPosture, bent_state, straight_state
from octoarm.sim.integrators import StepControl
from octoarm.sim.schedules import (
    ActivationSchedule,
    ConstantActivation,
    DifferentialBend,
    TabulatedActivation,
    TravellingWave,
)
from octoarm.sim.simulate import POSITION_ATOL_M, VELOCITY_ATOL_M_S

#: Relative slack when checking that duration_s is a whole number of output_dt_s
#: (TOML decimals such as 1.5 / 0.005 are not exact in binary).
GRID_RELATIVE_SLACK = 1e-9


class ConfigError(ValueError):
    """A configuration error; the message names the dotted key and the bad value."""


def _keyword_defaults(fn) -> dict[str, Any]:
    """Default values of the keyword parameters of ``fn``."""
    return {
        name: p.default
        for name, p in inspect.signature(fn).parameters.items()
        if p.default is not inspect.Parameter.empty
    }


_ARM = _keyword_defaults(build_arm)
_TAPERED = _keyword_defaults(tapered_arm)
_WAVE = _keyword_defaults(TravellingWave.build)
_BEND = _keyword_defaults(DifferentialBend.build)
_HILL = HillMuscleLaw()
_LINEAR = LinearMuscleLaw()


class ArmShape(enum.Enum):
    """Arm builder: the tapered reaching arm (MODEL.md 2) or the square bending arm (9.2)."""

    TAPERED = "tapered"
    SQUARE = "square"


class MuscleLawKind(enum.Enum):
    """Muscle law: Hill-type (MODEL.md 4.2, default) or linear (4.6)."""

    HILL = "hill"
    LINEAR = "linear"


class PostureKind(enum.Enum):
    """Initial posture: the straight rest arm, or the bent reaching posture (MODEL.md 9.1)."""

    STRAIGHT = "straight"
    BENT = "bent"


class ActivationKind(enum.Enum):
    """Activation command (MODEL.md 9): travelling wave, differential bend, constant, tabulated."""

    WAVE = "wave"
    BEND = "bend"
    CONSTANT = "constant"
    TABULATED = "tabulated"


# --------------------------------------------------------------------------- the config objects


class ArmConfig(eqx.Module):
    """``[arm]``: geometry and every :func:`~octoarm.model.params.build_arm` keyword.

    ``width_base_m`` / ``width_tip_m`` are None for the square arm (w = l = L/N).
    """

    shape: ArmShape = ArmShape.TAPERED
    n_segments: int = _TAPERED["n_segments"]
    length_m: float = _TAPERED["length_m"]
    width_base_m: float | None = _TAPERED["width_base_m"]
    width_tip_m: float | None = _TAPERED["width_tip_m"]
    rest_over_optimal: float = _ARM["rest_over_optimal"]
    rho_arm: float = _ARM["rho_arm"]
    rho_sea: float = _ARM["rho_sea"]
    gravity: float = _ARM["gravity"]
    c_tan: float = _ARM["c_tan"]
    c_per: float = _ARM["c_per"]
    baumgarte_zeta: float = _ARM["baumgarte_zeta"]
    baumgarte_omega: float = _ARM["baumgarte_omega"]
    drag_area: DragArea = _ARM["drag_area"]
    drag_velocity: DragVelocity = _ARM["drag_velocity"]
    static_pressure_load: StaticPressureLoad = _ARM["static_pressure_load"]
    clamp_base: bool = _ARM["clamp_base"]

    WIDTH_KEYS: ClassVar[tuple[str, ...]] = ("width_base_m", "width_tip_m")


class TabulatedCurvesConfig(eqx.Module):
    """``[muscle.curves]``: tabulated f_a, f_p (MODEL.md 4.5), lambdas strictly increasing."""

    active_lambda: tuple[float, ...]
    active_value: tuple[float, ...]
    passive_lambda: tuple[float, ...]
    passive_value: tuple[float, ...]


class HillMuscleConfig(eqx.Module):
    """``[muscle] law = "hill"`` (MODEL.md 4.2-4.5, 4.7); ``curves`` None is the placeholder."""

    sigma_max: float = float(_HILL.sigma_max)
    v_max_per_lm: float = float(_HILL.v_max_per_lm)
    fv_smoothing: float = float(_HILL.fv_smoothing)
    c_visc: float = float(_HILL.c_visc)
    velocity_dependent: bool = _HILL.velocity_dependent
    curves: TabulatedCurvesConfig | None = None

    POSITIVE: ClassVar[tuple[str, ...]] = ("sigma_max", "v_max_per_lm")
    NONNEGATIVE: ClassVar[tuple[str, ...]] = ("fv_smoothing", "c_visc")


class LinearMuscleConfig(eqx.Module):
    """``[muscle] law = "linear"`` (MODEL.md 4.6)."""

    active_modulus: float = float(_LINEAR.active_modulus)
    passive_modulus: float = float(_LINEAR.passive_modulus)
    damping_coefficient: float = float(_LINEAR.damping_coefficient)
    zero_force_fraction: float = float(_LINEAR.zero_force_fraction)

    POSITIVE: ClassVar[tuple[str, ...]] = ()
    NONNEGATIVE: ClassVar[tuple[str, ...]] = (
        "active_modulus",
        "passive_modulus",
        "damping_coefficient",
        "zero_force_fraction",
    )


class StraightPostureConfig(eqx.Module):
    """``[initial] posture = "straight"``: the straight rest arm at rest (no keys).

    ``posture = "bent"`` is :class:`~octoarm.model.posture.BentPosture` itself.
    """


class WaveActivationConfig(eqx.Module):
    """``[activation] kind = "wave"``: :meth:`TravellingWave.build` keywords (MODEL.md 9.1)."""

    a_max: float = _WAVE["a_max"]
    tau_s: float = _WAVE["tau_s"]
    t0_s: float = _WAVE["t0_s"]
    travel_time_s: float = _WAVE["travel_time_s"]
    gain_ventral: float = _WAVE["gain_ventral"]
    gain_dorsal: float = _WAVE["gain_dorsal"]
    gain_transverse: float = _WAVE["gain_transverse"]


class BendActivationConfig(eqx.Module):
    """``[activation] kind = "bend"``: :meth:`DifferentialBend.build` (MODEL.md 9.2)."""

    dorsal: float
    ventral: float
    transverse: float = _BEND["transverse"]


class ConstantActivationConfig(eqx.Module):
    """``[activation] kind = "constant"``: one value for all muscles, or 3N+1 values."""

    values: float | tuple[float, ...]


class TabulatedActivationConfig(eqx.Module):
    """``[activation] kind = "tabulated"``: rows of 3N+1 activations at ``times_s`` (s)."""

    times_s: tuple[float, ...]
    values: tuple[tuple[float, ...], ...]


class SimulationSettings(eqx.Module):
    """``[simulation]``: time grid (s) and step control (MODEL.md 8)."""

    duration_s: float = 1.0
    output_dt_s: float = 0.001
    rtol: float = float(StepControl().rtol)
    atol_position_m: float = POSITION_ATOL_M
    atol_velocity_m_s: float = VELOCITY_ATOL_M_S

    POSITIVE: ClassVar[tuple[str, ...]] = (
        "duration_s",
        "output_dt_s",
        "rtol",
        "atol_position_m",
        "atol_velocity_m_s",
    )
    NONNEGATIVE: ClassVar[tuple[str, ...]] = ()


MuscleConfig = HillMuscleConfig | LinearMuscleConfig
PostureConfig = StraightPostureConfig | BentPosture
ActivationConfig = (
    WaveActivationConfig
    | BendActivationConfig
    | ConstantActivationConfig
    | TabulatedActivationConfig
)


class SimulationConfig(eqx.Module):
    """One simulation, fully resolved (defaults filled in); :meth:`to_dict` for provenance."""

    arm: ArmConfig = ArmConfig()
    muscle: MuscleConfig = HillMuscleConfig()
    initial: PostureConfig = StraightPostureConfig()
    activation: ActivationConfig = WaveActivationConfig()
    simulation: SimulationSettings = SimulationSettings()

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The complete resolved configuration as plain TOML-able values.

        ``parse_config(cfg.to_dict()) == cfg``.
        """
        out = {name: _plain_fields(getattr(self, name)) for name in SECTIONS}
        for name, (tag, kinds) in _VARIANTS.items():
            out[name] = {tag: _kind_of(kinds, getattr(self, name)).value, **out[name]}
        if isinstance(self.muscle, HillMuscleConfig):
            curves = self.muscle.curves
            out["muscle"]["curves"] = "placeholder" if curves is None else _plain_fields(curves)
        return out


SECTIONS = ("arm", "muscle", "initial", "activation", "simulation")

#: Sections with variants: section -> (the key naming the variant, {variant: config class}).
_VARIANTS: dict[str, tuple[str, dict[enum.Enum, type]]] = {
    "muscle": (
        "law",
        {MuscleLawKind.HILL: HillMuscleConfig, MuscleLawKind.LINEAR: LinearMuscleConfig},
    ),
    "initial": (
        "posture",
        {PostureKind.STRAIGHT: StraightPostureConfig, PostureKind.BENT: BentPosture},
    ),
    "activation": (
        "kind",
        {
            ActivationKind.WAVE: WaveActivationConfig,
            ActivationKind.BEND: BendActivationConfig,
            ActivationKind.CONSTANT: ConstantActivationConfig,
            ActivationKind.TABULATED: TabulatedActivationConfig,
        },
    ),
}


def _kind_of(kinds: dict[enum.Enum, type], obj: Any) -> enum.Enum:
    return next(kind for kind, cls in kinds.items() if type(obj) is cls)


def _plain(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def _plain_fields(obj: Any) -> dict[str, Any]:
    """Fields of a config object as plain values; None (not applicable) and sub-tables left out."""
    out = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if value is not None and not isinstance(value, eqx.Module):
            out[f.name] = _plain(value)
    return out


# --------------------------------------------------------------------------- parsing


#: Shortens long arrays in error messages.
_SHORT = reprlib.Repr()
_SHORT.maxlist = 8
_SHORT.maxstring = 60


def _bad(key: str, value: Any, why: str) -> ConfigError:
    return ConfigError(f"{key} = {_SHORT.repr(_plain(value))}: {why}")


def _unknown(key: str, what: str, known: list[str]) -> ConfigError:
    name = key.rsplit(".", 1)[-1]
    close = difflib.get_close_matches(name, known, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return ConfigError(f"{key}: unknown {what} (known: {', '.join(known) or 'none'}){hint}")


def _coerce(key: str, value: Any, hint: Any) -> Any:
    """``value`` converted to the field type ``hint``, or a ConfigError naming ``key`` and value."""
    if isinstance(hint, types.UnionType):
        why = []
        for option in typing.get_args(hint):
            try:
                return _coerce(key, value, option)
            except ConfigError as err:
                why.append(str(err).split(": ", 1)[-1])
        raise _bad(key, value, " or ".join(why))
    if hint is bool:
        if not isinstance(value, bool):
            raise _bad(key, value, "expected true or false")
        return value
    if hint is int:
        if not isinstance(value, int) or isinstance(value, bool):
            raise _bad(key, value, "expected an integer")
        return value
    if hint is float:
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise _bad(key, value, "expected a number")
        if not math.isfinite(value):
            raise _bad(key, value, "expected a finite number")
        return float(value)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        if isinstance(value, hint):
            return value
        choices = [member.value for member in hint]
        if value not in choices:
            raise _bad(key, value, f"expected one of {', '.join(map(repr, choices))}")
        return hint(value)
    if typing.get_origin(hint) is tuple:
        if not isinstance(value, list | tuple) or not value:
            raise _bad(key, value, "expected a non-empty array")
        item = typing.get_args(hint)[0]
        return tuple(_coerce(f"{key}[{i}]", v, item) for i, v in enumerate(value))
    raise TypeError(f"config field {key} has a type {hint!r} that the parser does not know")


def _parse_fields(cls: type, table: Mapping[str, Any], prefix: str, skip=()) -> dict[str, Any]:
    """Keyword arguments of ``cls`` read from ``table``: unknown keys, types, required keys.

    Keys in ``skip`` are the caller's to read; missing optional keys are left
    to the class defaults.
    """
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in skip}
    for key in table:
        if key not in fields and key not in skip:
            raise _unknown(f"{prefix}.{key}", "key", list(fields) + list(skip))
    values = {}
    for name, f in fields.items():
        if name in table:
            values[name] = _coerce(f"{prefix}.{name}", table[name], hints[name])
        elif f.default is dataclasses.MISSING:
            raise ConfigError(f"{prefix}.{name}: required key is missing")
    return values


def _table(key: str, value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise _bad(key, value, "expected a table")
    return value


def _parse_arm(table: Mapping[str, Any]) -> ArmConfig:
    values = _parse_fields(ArmConfig, table, "arm")
    if values.get("shape") is ArmShape.SQUARE:
        for key in ArmConfig.WIDTH_KEYS:
            if key in table:
                raise _bad(f"arm.{key}", table[key], "does not apply to shape = 'square' (w = L/N)")
            values[key] = None
    return ArmConfig(**values)


def _parse_variant(section: str, table: Mapping[str, Any]) -> Any:
    tag, kinds = _VARIANTS[section]
    default = next(iter(kinds))
    kind = _coerce(f"{section}.{tag}", table.get(tag, default.value), type(default))
    cls = kinds[kind]
    rest = {key: value for key, value in table.items() if key != tag}
    if cls is not HillMuscleConfig:
        return cls(**_parse_fields(cls, rest, section))
    values = _parse_fields(cls, rest, section, skip=("curves",))
    curves = rest.get("curves", "placeholder")
    if isinstance(curves, Mapping):
        values["curves"] = TabulatedCurvesConfig(
            **_parse_fields(TabulatedCurvesConfig, curves, "muscle.curves")
        )
    elif curves != "placeholder":
        raise _bad("muscle.curves", curves, "expected 'placeholder' or a [muscle.curves] table")
    return cls(**values)


def parse_config(data: Mapping[str, Any]) -> SimulationConfig:
    """Check a configuration mapping (as read from TOML) and resolve its defaults.

    Raises :class:`ConfigError` naming the dotted key and the value for an
    unknown section or key, a value of the wrong type or a bad value.
    """
    data = _table("config", data)
    for section in data:
        if section not in SECTIONS:
            raise _unknown(str(section), "section", list(SECTIONS))
    parts = {}
    for section in SECTIONS:
        if section in data:
            table = _table(section, data[section])
            if section == "arm":
                parts[section] = _parse_arm(table)
            elif section == "simulation":
                parts[section] = SimulationSettings(
                    **_parse_fields(SimulationSettings, table, section)
                )
            else:
                parts[section] = _parse_variant(section, table)
    cfg = SimulationConfig(**parts)
    _check_values(cfg)
    return cfg


def load_config(path: str | os.PathLike[str]) -> SimulationConfig:
    """Read and check a TOML configuration file (schema in the module docstring)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the configuration: {err.strerror or err}") from err
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err
    try:
        return parse_config(data)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from err


# --------------------------------------------------------------------------- values and building


#: Unit suffixes a builder may leave out when it names a parameter ("tabulated times ...").
_UNIT_SUFFIX = re.compile(r"_(m|s|deg|m_s)$")


def _named_in(message: str, names) -> list[tuple[int, str]]:
    """(position, name) of each of ``names`` that ``message`` mentions as a whole word."""
    found = []
    for name in names:
        match = re.search(rf"(?<![A-Za-z0-9_]){re.escape(name)}(?![A-Za-z0-9_])", message)
        if match:
            found.append((match.start(), name))
    return found


@contextlib.contextmanager
def _keyed(section: str, values: Mapping[str, Any], fallback: str | None = None) -> Iterator[None]:
    """Re-raise a builder's ValueError as a ConfigError naming ``section.key`` and its value.

    The key is the first of ``values`` that the builder's message names
    (builders name their parameter; failing that, the name without its unit
    suffix), else ``fallback``, else just the section.
    """
    try:
        yield
    except ConfigError:
        raise
    except (ValueError, RuntimeError) as err:
        message = str(err)
        found = _named_in(message, values)
        if not found:
            bare = {_UNIT_SUFFIX.sub("", name): name for name in values}
            found = [(pos, bare[name]) for pos, name in _named_in(message, bare)]
        key = min(found)[1] if found else fallback
        if key is None:
            raise ConfigError(f"{section}: {message}") from err
        raise _bad(f"{section}.{key}", values[key], message) from err


def _check_sign(section: str, obj: Any) -> None:
    for name in obj.POSITIVE:
        if not getattr(obj, name) > 0:
            raise _bad(f"{section}.{name}", getattr(obj, name), "must be > 0")
    for name in obj.NONNEGATIVE:
        if not getattr(obj, name) >= 0:
            raise _bad(f"{section}.{name}", getattr(obj, name), "must be >= 0")


def _check_values(cfg: SimulationConfig) -> None:
    """Value checks: every builder except the posture's (see :func:`build_initial_state`) runs once."""
    params = build_params(cfg)
    build_schedule(cfg, params)
    build_control(cfg, params)
    output_times(cfg.simulation)


def build_muscle_law(muscle: MuscleConfig) -> MuscleLaw:
    """The :class:`~octoarm.model.muscle.MuscleLaw` of ``[muscle]``."""
    _check_sign("muscle", muscle)
    if isinstance(muscle, LinearMuscleConfig):
        return LinearMuscleLaw(**_plain_fields(muscle))
    if muscle.curves is None:
        curves = PlaceholderCurves()
    else:
        with _keyed("muscle.curves", _plain_fields(muscle.curves)):
            curves = TabulatedCurves.from_tables(**_plain_fields(muscle.curves))
    return HillMuscleLaw(curves=curves, **_plain_fields(muscle))


def build_params(cfg: SimulationConfig) -> ArmParams:
    """The :class:`~octoarm.model.params.ArmParams` of ``[arm]`` and ``[muscle]``."""
    arm = cfg.arm
    law = build_muscle_law(cfg.muscle)
    # build_arm keywords with no [arm] key yet (issue 14 adds them): their defaults apply
    unwired = ("muscle_law", "node_mass_kg", "muscle_area_m2", "base_condition", "surface_height_m")
    physics = {name: getattr(arm, name) for name in _ARM if name not in unwired}
    with _keyed("arm", _plain_fields(arm)):
        if arm.shape is ArmShape.SQUARE:
            return square_arm(arm.n_segments, arm.length_m, muscle_law=law, **physics)
        return tapered_arm(
            arm.n_segments,
            arm.length_m,
            arm.width_base_m,
            arm.width_tip_m,
            muscle_law=law,
            **physics,
        )


def build_initial_state(cfg: SimulationConfig, params: ArmParams) -> ArmState:
    """The initial :class:`~octoarm.model.posture.ArmState` of ``[initial]``, at rest.

    The bent posture is checked here, against the arm's widths, and projected
    onto the constraint; its errors are :class:`ConfigError` too.
    """
    if isinstance(cfg.initial, StraightPostureConfig):
        return straight_state(params)
    with _keyed("initial", _plain_fields(cfg.initial)):
        return bent_state(params, cfg.initial)


def build_schedule(cfg: SimulationConfig, params: ArmParams) -> ActivationSchedule:
    """The :class:`~octoarm.sim.schedules.ActivationSchedule` of ``[activation]``."""
    act = cfg.activation
    values = _plain_fields(act)
    with _keyed("activation", values, fallback="values"):
        if isinstance(act, WaveActivationConfig):
            return TravellingWave.build(params, **values)
        if isinstance(act, BendActivationConfig):
            return DifferentialBend.build(params, **values)
        if isinstance(act, ConstantActivationConfig):
            uniform = isinstance(act.values, float)
            vector = np.full(n_muscles(params.n_segments), act.values) if uniform else act.values
            return ConstantActivation.build(params, vector)
        return TabulatedActivation.build(params, act.times_s, act.values)


def output_times(sim: SimulationSettings) -> np.ndarray:
    """Output times 0, output_dt_s, ..., duration_s (s) of ``[simulation]``."""
    _check_sign("simulation", sim)
    steps = sim.duration_s / sim.output_dt_s
    n = round(steps)
    if n < 1 or abs(steps - n) > GRID_RELATIVE_SLACK * steps:
        raise _bad(
            "simulation.output_dt_s",
            sim.output_dt_s,
            f"duration_s = {sim.duration_s!r} must be a whole number (>= 1) of output steps",
        )
    return np.linspace(0.0, sim.duration_s, n + 1)


def build_control(cfg: SimulationConfig, params: ArmParams) -> StepControl:
    """Step control of ``[simulation]``: rtol, and atol per state (positions m, velocities m/s)."""
    sim = cfg.simulation
    _check_sign("simulation", sim)
    if not sim.rtol < 1:
        raise _bad("simulation.rtol", sim.rtol, "must be < 1")
    n = params.rest_positions.size
    atol = np.concatenate([np.full(n, sim.atol_position_m), np.full(n, sim.atol_velocity_m_s)])
    return StepControl(rtol=sim.rtol, atol=jnp.asarray(atol))


def build_run(
    cfg: SimulationConfig,
) -> tuple[ArmParams, ArmState, ActivationSchedule, np.ndarray]:
    """Everything :func:`~octoarm.sim.simulate.simulate` needs: (params, state0, schedule, times_s).

    The step control of ``[simulation]`` comes from :func:`build_control`::

        params, state0, schedule, times = build_run(cfg)
        simulate(params, state0, schedule, times, control=build_control(cfg, params))
    """
    params = build_params(cfg)
    state0 = build_initial_state(cfg, params)
    schedule = build_schedule(cfg, params)
    return params, state0, schedule, output_times(cfg.simulation)


__all__ = [
    "ActivationKind",
    "ArmConfig",
    "ArmShape",
    "BendActivationConfig",
    "ConfigError",
    "ConstantActivationConfig",
    "HillMuscleConfig",
    "LinearMuscleConfig",
    "MuscleLawKind",
    "PostureKind",
    "SimulationConfig",
    "SimulationSettings",
    "StraightPostureConfig",
    "TabulatedActivationConfig",
    "TabulatedCurvesConfig",
    "WaveActivationConfig",
    "build_control",
    "build_initial_state",
    "build_muscle_law",
    "build_params",
    "build_run",
    "build_schedule",
    "load_config",
    "output_times",
    "parse_config",
]
