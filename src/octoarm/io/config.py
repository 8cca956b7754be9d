"""The one configuration of octoarm: a strict TOML schema for simulations, probes and studies.

One file describes a simulation (``[arm]``, ``[muscle]``, ``[initial]``,
``[activation]``, ``[simulation]``), how its stiffness is probed
(``[probe]``) and, for the paper's studies, each study's settings
(``[study.reaching]``, ``[study.bending]``, ``[study.theory]``,
``[study.robustness]``, ``[study.probe_interval]``). ``[profile.NAME]``
tables hold named overrides in the same layout (``[profile.quick.simulation]
rtol = 1e-4``), applied by ``load_config(path, profile="quick")``.

The schema is the pydantic models below. A missing simulation or probe key
takes the default of MODEL.md (those of the model's own builders and
:class:`~octoarm.stiffness.probe.ProbeSettings`, written out here and checked
against them by the tests, :func:`builder_defaults`); the studies' settings have no defaults here: the study files in
``configs/`` (package data, :func:`packaged_config`) are their defaults.
Unknown sections or keys, values of the wrong type and bad values are
:class:`ConfigError` naming the dotted key (``arm.length_m``), the value and,
for an unknown key, the nearest valid one. Every number must be finite.

The schema imports no JAX: :func:`check_schema` refuses a malformed
configuration before JAX loads (the command line runs it first); the value
checks of :func:`parse_config` run the model's builders, which need JAX.

Keys (units in the names; MODEL.md sections in parentheses)::

    [arm]          shape = "tapered" | "square" (2, 9.2), n_segments, length_m,
                   width_base_m, width_tip_m (tapered only), rest_over_optimal,
                   rho_arm, rho_sea, gravity, c_tan, c_per, baumgarte_zeta,
                   baumgarte_omega, drag_area = "side" | "projected+surface",
                   drag_velocity = "centroid" | "node", base_condition = "clamped" |
                   "pinned" | "free" (7), surface_height_m, node_mass_kg, muscle_area_m2
    [muscle]       law = "hill" | "linear" (4.2-4.7)
      hill:        sigma_max, v_max_per_lm, fv_smoothing, c_visc (one number or
                   [ventral, dorsal, transverse]), velocity_dependent,
                   curves = "placeholder" (4.5) or a [muscle.curves] table
                   (active_lambda, active_value, passive_lambda, passive_value);
                   with the placeholder, the family that contains it (issue 16,
                   dimensionless, lambda = l/l_m; absent: the placeholder's value):
                   active_zero_low (lower zero of f_a, in (0, 1), placeholder 0.4),
                   active_zero_high (upper zero, > 1, placeholder 1.6),
                   active_exponent (p of f_a = 1 - |(lambda - 1)/w|^p, in [1.5, 8],
                   placeholder 2)
      linear:      active_modulus, passive_modulus, damping_coefficient (one number or
                   three per group), zero_force_fraction
    [initial]      posture = "straight" | "bent" (9.1)
      bent:        straight_length_m, radius_m, bend_angle_deg, rotation_deg
    [activation]   kind = "wave" | "bend" | "constant" | "tabulated" (9)
      wave:        a_max, tau_s, t0_s, travel_time_s, gain_ventral, gain_dorsal, gain_transverse
      bend:        dorsal, ventral (required), transverse
      constant:    values (required): one number for every muscle, or 3N+1 numbers
      tabulated:   times_s (required, increasing), values (one row of 3N+1 per time)
    [simulation]   duration_s, output_dt_s (a whole number of them), rtol,
                   atol_position_m, atol_velocity_m_s, max_step_s (8)
    [probe]        force_n, interval_s, n_directions, steps (fixed Rodas4 steps per
                   probe), force_split = "each" | "half", static_pressure_load =
                   "configuration_only" (default: converges as the interval
                   shrinks) | "with_external" (MODEL.md 5.4 read literally;
                   the reproduction's configurations) (STIFFNESS.md 1-2)
    [study.NAME]   the settings of study NAME (see each *StudyConfig below)
    [perturbation] relative, seed, parameters_relative: a seeded random displacement of
                   the initial nodes and, as an option, a seeded relative change of the
                   arm's and muscles' physical constants (one member of an ensemble,
                   octoarm.experiments.ensemble); absent: none
"""

from __future__ import annotations

import copy
import difflib
import enum
import inspect
import math
import os
import reprlib
import tomllib
import types
import typing
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    field_validator,
    model_validator,
)

from octoarm.model.layout import n_muscles
from octoarm.model.options import BaseCondition, DragArea, DragVelocity, StaticPressureLoad
from octoarm.stiffness.options import DEFAULT_PROBE_STEPS, ForceSplit

if typing.TYPE_CHECKING:
    from octoarm.model.muscle import MuscleLaw
    from octoarm.model.params import ArmParams
    from octoarm.model.posture import ArmState
    from octoarm.sim.integrators import StepControl
    from octoarm.sim.schedules import ActivationSchedule
    from octoarm.stiffness.probe import ProbeSettings

#: Relative slack when checking that duration_s is a whole number of output_dt_s
#: (TOML decimals such as 1.5 / 0.005 are not exact in binary).
GRID_RELATIVE_SLACK = 1e-9

#: The simulation sections (what :func:`build_run` reads).
SECTIONS = ("arm", "muscle", "initial", "activation", "simulation", "perturbation")
#: Every top-level table of a configuration (``profile`` is applied before validation).
ALL_SECTIONS = (*SECTIONS, "probe", "study")


class ConfigError(ValueError):
    """A configuration error; the message names the dotted key and the bad value."""


def _keyword_defaults(fn) -> dict[str, Any]:
    return {name: p.default for name, p in inspect.signature(fn).parameters.items()
            if p.default is not inspect.Parameter.empty}


def _field_defaults(cls) -> dict[str, Any]:
    """The plain default values of a Module's fields (no instance: that would build arrays)."""
    import dataclasses

    return {f.name: f.default for f in dataclasses.fields(cls)
            if f.default is not dataclasses.MISSING}


# The model's defaults (MODEL.md), written out so that this schema imports no JAX: a
# configuration error is reported before JAX loads. builder_defaults() reads them from the
# model's own builders, and the tests check that these equal them (they cannot drift apart).
_ARM = {"node_mass_kg": None, "muscle_area_m2": None, "muscle_law": None,
        "rest_over_optimal": 0.8, "rho_arm": 1042.0, "rho_sea": 1022.0, "gravity": 9.81,
        "c_tan": 0.0256, "c_per": 1.013, "baumgarte_zeta": 1.0, "baumgarte_omega": 200.0,
        "drag_area": DragArea.SIDE, "drag_velocity": DragVelocity.CENTROID,
        "static_pressure_load": StaticPressureLoad.CONFIGURATION_ONLY, "clamp_base": True,
        "base_condition": None, "surface_height_m": None}
_TAPERED = {"n_segments": 20, "length_m": 0.24, "width_base_m": 0.015, "width_tip_m": 0.001}
_WAVE = {"a_max": 1.0, "tau_s": 0.02, "t0_s": 0.0, "travel_time_s": 1.0, "gain_ventral": 1.0,
         "gain_dorsal": 1.0, "gain_transverse": 1.0}
_BEND = {"transverse": 0.5}
_HILL = {"sigma_max": 80000.0, "v_max_per_lm": 10.0, "fv_smoothing": 0.02, "c_visc": 0.0,
         "velocity_dependent": True}
#: The force-length family's keys at the placeholder (MODEL.md 4.5), and its exponent range.
_FAMILY = {"active_zero_low": 0.4, "active_zero_high": 1.6, "active_exponent": 2.0,
           "exponent_range": (1.5, 8.0)}
_LINEAR = {"active_modulus": 132000.0, "passive_modulus": 2000.0, "damping_coefficient": 9.0,
           "zero_force_fraction": 0.8}
_PROBE = {"force_n": 0.01, "interval_s": 0.002, "n_directions": 16, "chunk_size": 512}
_POSTURE = {"straight_length_m": 0.024, "radius_m": 0.02, "bend_angle_deg": 135.0,
            "rotation_deg": 0.0}
_STEP = {"rtol": 1e-06, "atol": 1e-09, "h_initial": 1e-05, "h_min": 1e-12, "h_max": 0.01,
         "safety": 0.9, "fac_min": 0.2, "fac_max": 5.0, "pcoeff": 0.0, "icoeff": 1.0,
         "max_steps": 200000}
POSITION_ATOL_M = 1e-9  # MODEL.md 8, as octoarm.sim.simulate.POSITION_ATOL_M
VELOCITY_ATOL_M_S = 1e-7  # MODEL.md 8, as octoarm.sim.simulate.VELOCITY_ATOL_M_S

#: Name of each table of defaults above -> the same, read from the model's builders.
_DEFAULTS = {"_ARM": _ARM, "_TAPERED": _TAPERED, "_WAVE": _WAVE, "_BEND": _BEND, "_HILL": _HILL,
             "_FAMILY": _FAMILY, "_LINEAR": _LINEAR, "_PROBE": _PROBE, "_POSTURE": _POSTURE, "_STEP": _STEP}


def builder_defaults() -> dict[str, dict[str, Any]]:
    """The model's defaults as its builders declare them (imports JAX): what the schema's equal.

    Keys as :data:`_DEFAULTS`, plus ``"_ATOL"`` (the absolute tolerances of
    :mod:`octoarm.sim.simulate`).
    """
    from octoarm.model import muscle
    from octoarm.model.muscle import HillMuscleLaw, LinearMuscleLaw
    from octoarm.model.params import build_arm, tapered_arm
    from octoarm.model.posture import BentPosture
    from octoarm.sim import simulate
    from octoarm.sim.integrators import StepControl
    from octoarm.sim.schedules import DifferentialBend, TravellingWave
    from octoarm.stiffness.probe import ProbeSettings

    return {"_ARM": _keyword_defaults(build_arm), "_TAPERED": _keyword_defaults(tapered_arm),
            "_WAVE": _keyword_defaults(TravellingWave.build),
            "_BEND": _keyword_defaults(DifferentialBend.build),
            "_HILL": _field_defaults(HillMuscleLaw), "_LINEAR": _field_defaults(LinearMuscleLaw),
            "_FAMILY": {"active_zero_low": muscle.PLACEHOLDER_ZERO_LOW,
                        "active_zero_high": muscle.PLACEHOLDER_ZERO_HIGH,
                        "active_exponent": muscle.PLACEHOLDER_EXPONENT,
                        "exponent_range": muscle.EXPONENT_RANGE},
            "_PROBE": _field_defaults(ProbeSettings), "_POSTURE": _field_defaults(BentPosture),
            "_STEP": _field_defaults(StepControl),
            "_ATOL": {"position": simulate.POSITION_ATOL_M,
                      "velocity": simulate.VELOCITY_ATOL_M_S}}

# --------------------------------------------------------------------------- value types

Number = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Positive = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)]
NonNegative = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0)]
Fraction = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0, le=1)]
Count = Annotated[int, Field(strict=True, ge=1)]
Flag = Annotated[bool, Field(strict=True)]
Numbers = Annotated[tuple[Number, ...], Field(min_length=1)]
PositiveNumbers = Annotated[tuple[Positive, ...], Field(min_length=1)]


def _increasing(key: str, values) -> None:
    if values is not None and np.any(np.diff(np.asarray(values, dtype=np.float64)) <= 0):
        raise ConfigError(f"{key} = {_SHORT.repr(list(values))}: must be strictly increasing")


class _Table(BaseModel):
    """A TOML table: unknown keys are errors, values are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True, use_enum_values=False)


# --------------------------------------------------------------------------- the simulation


class ArmShape(enum.Enum):
    """Arm builder: the tapered reaching arm (MODEL.md 2) or the square bending arm (9.2)."""

    TAPERED = "tapered"
    SQUARE = "square"


class ArmConfig(_Table):
    """``[arm]``: geometry and every :func:`~octoarm.model.params.build_arm` keyword.

    ``width_base_m`` / ``width_tip_m`` are None for the square arm (w = l = L/N).
    ``base_condition``: "clamped" (MODEL.md 7), "pinned" (the RL benchmark's
    rotating base) or "free". ``surface_height_m`` (m): nodes at or above it
    get no buoyancy (None: always submerged). ``node_mass_kg``: per boundary
    (N+1 numbers) or per node (N+1 pairs [ventral, dorsal]) kg, replacing the
    masses of MODEL.md 3; ``muscle_area_m2``: 3N+1 cross-sections (m^2, the
    muscle order of :mod:`octoarm.model.layout`), replacing MODEL.md 4.4's.
    """

    shape: ArmShape = ArmShape.TAPERED
    n_segments: Count = _TAPERED["n_segments"]
    length_m: Positive = _TAPERED["length_m"]
    width_base_m: Positive | None = _TAPERED["width_base_m"]
    width_tip_m: Positive | None = _TAPERED["width_tip_m"]
    rest_over_optimal: Positive = _ARM["rest_over_optimal"]
    rho_arm: Positive = _ARM["rho_arm"]
    rho_sea: NonNegative = _ARM["rho_sea"]
    gravity: NonNegative = _ARM["gravity"]
    c_tan: NonNegative = _ARM["c_tan"]
    c_per: NonNegative = _ARM["c_per"]
    baumgarte_zeta: NonNegative = _ARM["baumgarte_zeta"]
    baumgarte_omega: NonNegative = _ARM["baumgarte_omega"]
    drag_area: DragArea = _ARM["drag_area"]
    drag_velocity: DragVelocity = _ARM["drag_velocity"]
    base_condition: BaseCondition = BaseCondition.CLAMPED
    surface_height_m: Number | None = _ARM["surface_height_m"]
    node_mass_kg: (Annotated[tuple[Positive, ...], Field(min_length=2)]
                   | Annotated[tuple[Annotated[tuple[Positive, ...], Field(min_length=2,
                                                                           max_length=2)], ...],
                               Field(min_length=2)] | None) = None
    muscle_area_m2: Annotated[tuple[Positive, ...], Field(min_length=4)] | None = None

    @model_validator(mode="after")
    def _square_has_no_widths(self):
        if self.shape is ArmShape.SQUARE:
            for key in ("width_base_m", "width_tip_m"):
                if key in self.model_fields_set and getattr(self, key) is not None:
                    raise ConfigError(f"arm.{key} = {getattr(self, key)!r}: does not apply to "
                                      "shape = 'square' (w = L/N)")
            object.__setattr__(self, "width_base_m", None)
            object.__setattr__(self, "width_tip_m", None)
        elif self.width_base_m is None or self.width_tip_m is None:
            raise ConfigError("arm: shape = 'tapered' needs width_base_m and width_tip_m")
        return self


class TabulatedCurvesConfig(_Table):
    """``[muscle.curves]``: tabulated f_a, f_p (MODEL.md 4.5), lambdas strictly increasing."""

    active_lambda: Numbers
    active_value: Numbers
    passive_lambda: Numbers
    passive_value: Numbers


class HillMuscleConfig(_Table):
    """``[muscle] law = "hill"`` (MODEL.md 4.2-4.5, 4.7); ``curves`` "placeholder" or a table."""

    law: Literal["hill"] = "hill"
    sigma_max: Positive = float(_HILL["sigma_max"])
    v_max_per_lm: Positive = float(_HILL["v_max_per_lm"])
    fv_smoothing: NonNegative = float(_HILL["fv_smoothing"])
    c_visc: NonNegative | Annotated[tuple[NonNegative, ...], Field(min_length=3, max_length=3)] = (
        float(_HILL["c_visc"]))
    velocity_dependent: Flag = _HILL["velocity_dependent"]
    curves: Literal["placeholder"] | TabulatedCurvesConfig = "placeholder"
    # the family that contains the placeholder (issue 16); None: the placeholder's value
    active_zero_low: Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0,
                                            lt=1)] | None = None
    active_zero_high: Annotated[float, Field(strict=True, allow_inf_nan=False,
                                             gt=1)] | None = None
    active_exponent: Annotated[float, Field(strict=True, allow_inf_nan=False,
                                            ge=_FAMILY["exponent_range"][0],
                                            le=_FAMILY["exponent_range"][1])] | None = None

    @model_validator(mode="after")
    def _family_needs_the_placeholder(self):
        if not isinstance(self.curves, str):
            for key in FAMILY_KEYS:
                if getattr(self, key) is not None:
                    raise ConfigError(f"muscle.{key} = {getattr(self, key)!r}: applies to "
                                      "curves = 'placeholder' only, not to a [muscle.curves] "
                                      "table")
        return self


#: The ``[muscle]`` keys of the force-length family (law = "hill", curves = "placeholder").
FAMILY_KEYS = ("active_zero_low", "active_zero_high", "active_exponent")


class LinearMuscleConfig(_Table):
    """``[muscle] law = "linear"`` (MODEL.md 4.6)."""

    @model_validator(mode="before")
    @classmethod
    def _no_family_keys(cls, data):
        for key in FAMILY_KEYS:
            if isinstance(data, Mapping) and key in data:
                raise ConfigError(f"muscle.{key} = {_SHORT.repr(_plain(data[key]))}: applies to "
                                  "law = 'hill' with curves = 'placeholder' only, not to "
                                  "law = 'linear'")
        return data

    law: Literal["linear"] = "linear"
    active_modulus: NonNegative = float(_LINEAR["active_modulus"])
    passive_modulus: NonNegative = float(_LINEAR["passive_modulus"])
    damping_coefficient: NonNegative | Annotated[tuple[NonNegative, ...],
                                                 Field(min_length=3, max_length=3)] = (
        float(_LINEAR["damping_coefficient"]))
    zero_force_fraction: NonNegative = float(_LINEAR["zero_force_fraction"])


class StraightPostureConfig(_Table):
    """``[initial] posture = "straight"``: the straight rest arm at rest (no other keys)."""

    posture: Literal["straight"] = "straight"


class BentPostureConfig(_Table):
    """``[initial] posture = "bent"``: :class:`~octoarm.model.posture.BentPosture` (MODEL.md 9.1)."""

    posture: Literal["bent"] = "bent"
    straight_length_m: NonNegative = _POSTURE["straight_length_m"]
    radius_m: Positive = _POSTURE["radius_m"]
    bend_angle_deg: Number = _POSTURE["bend_angle_deg"]
    rotation_deg: Number = _POSTURE["rotation_deg"]


#: The largest relative perturbation of the initial nodes: beyond it the displaced arm is no
#: longer a small perturbation of its posture (its segment areas move by as much).
MAX_PERTURBATION_RELATIVE = 1e-3


#: The physical constants ``[perturbation] parameters_relative`` changes, by table: the
#: arm's geometry, density and drag, the muscles' material. Left alone: the surroundings
#: (gravity, sea water's density, the surface), numerical settings (the Baumgarte
#: constants, the force-velocity smoothing) and tabulated curves.
PERTURBED_PARAMETERS = {
    "arm": ("length_m", "width_base_m", "width_tip_m", "rest_over_optimal", "rho_arm",
            "c_tan", "c_per", "node_mass_kg", "muscle_area_m2"),
    "muscle": ("sigma_max", "v_max_per_lm", "c_visc", "active_modulus", "passive_modulus",
               "damping_coefficient"),
}


class PerturbationConfig(_Table):
    """``[perturbation]``: perturb one member of an ensemble at random, reproducibly.

    Every node but the base boundary's (boundaries 1..N, both sides, x and y)
    moves by ``relative * arm.length_m * xi`` (m), ``xi`` standard normal
    from NumPy's PCG64 seeded with ``seed``: the same seed gives the same
    displacement on every machine. The velocities stay zero; the displaced
    arm is off the area constraint by about ``relative``, which the
    Baumgarte drift control (MODEL.md 7) removes. ``relative`` 1e-12 is
    rounding level; 5e-6 is about 1 um on the 0.24 m reaching arm.

    ``parameters_relative`` (default 0: none) also multiplies each physical
    constant of :data:`PERTURBED_PARAMETERS` that the configuration sets (every
    element of an array) by ``1 + parameters_relative * eta``, ``eta``
    standard normal from a second PCG64 stream of the same seed
    (``SeedSequence([seed, 1])``), so adding it leaves the nodes' draw as it
    was. The arm is built from the changed constants: its rest posture is
    the changed arm's.
    """

    relative: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0,
                                     le=MAX_PERTURBATION_RELATIVE)] = 0.0
    seed: Annotated[int, Field(strict=True, ge=0)] = 0
    parameters_relative: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0,
                                                le=MAX_PERTURBATION_RELATIVE)] = 0.0


class WaveActivationConfig(_Table):
    """``[activation] kind = "wave"``: :meth:`TravellingWave.build` keywords (MODEL.md 9.1)."""

    kind: Literal["wave"] = "wave"
    a_max: Fraction = _WAVE["a_max"]
    tau_s: Positive = _WAVE["tau_s"]
    t0_s: Number = _WAVE["t0_s"]
    travel_time_s: Positive = _WAVE["travel_time_s"]
    gain_ventral: NonNegative = _WAVE["gain_ventral"]
    gain_dorsal: NonNegative = _WAVE["gain_dorsal"]
    gain_transverse: NonNegative = _WAVE["gain_transverse"]


class BendActivationConfig(_Table):
    """``[activation] kind = "bend"``: :meth:`DifferentialBend.build` (MODEL.md 9.2)."""

    kind: Literal["bend"] = "bend"
    dorsal: Fraction
    ventral: Fraction
    transverse: Fraction = _BEND["transverse"]


def _activation_value(key: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{key} = {_SHORT.repr(value)}: expected a number")
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ConfigError(f"{key} = {value!r}: an activation must lie in [0, 1]")
    return float(value)


def _activation_row(key: str, values) -> tuple[float, ...]:
    if not isinstance(values, list | tuple) or not values:
        raise ConfigError(f"{key} = {_SHORT.repr(values)}: expected a non-empty array of numbers")
    return tuple(_activation_value(f"{key}[{i}]", v) for i, v in enumerate(values))


class ConstantActivationConfig(_Table):
    """``[activation] kind = "constant"``: one value for all muscles, or 3N+1 values."""

    kind: Literal["constant"] = "constant"
    values: float | tuple[float, ...]

    @field_validator("values", mode="before")
    @classmethod
    def _values(cls, value):
        if isinstance(value, list | tuple):
            return _activation_row("activation.values", value)
        return _activation_value("activation.values", value)


class TabulatedActivationConfig(_Table):
    """``[activation] kind = "tabulated"``: rows of 3N+1 activations at ``times_s`` (s)."""

    kind: Literal["tabulated"] = "tabulated"
    times_s: Numbers
    values: tuple[tuple[float, ...], ...]

    @field_validator("values", mode="before")
    @classmethod
    def _rows(cls, value):
        if not isinstance(value, list | tuple) or not value:
            raise ConfigError(f"activation.values = {_SHORT.repr(value)}: expected an array of rows")
        return tuple(_activation_row(f"activation.values[{i}]", row) for i, row in enumerate(value))

    @model_validator(mode="after")
    def _times(self):
        _increasing("activation.times_s", self.times_s)
        if len(self.values) != len(self.times_s):
            raise ConfigError(f"activation.values: {len(self.values)} rows for "
                              f"{len(self.times_s)} times_s")
        return self


class SimulationSettings(_Table):
    """``[simulation]``: time grid (s) and step control (MODEL.md 8)."""

    duration_s: Positive = 1.0
    output_dt_s: Positive = 0.001
    # Below ~1e-12 float64 rounding (2.2e-16 per operation) swamps the error estimate and
    # the step size collapses: a tolerance problem, refused here rather than "unstable".
    rtol: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=1e-12, lt=1)] = float(
        _STEP["rtol"])
    atol_position_m: Positive = POSITION_ATOL_M
    atol_velocity_m_s: Positive = VELOCITY_ATOL_M_S
    max_step_s: Positive = float(_STEP["h_max"])

    @model_validator(mode="after")
    def _whole_number_of_steps(self):
        steps = self.duration_s / self.output_dt_s
        if round(steps) < 1 or abs(steps - round(steps)) > GRID_RELATIVE_SLACK * steps:
            raise ConfigError(f"simulation.output_dt_s = {self.output_dt_s!r}: duration_s = "
                              f"{self.duration_s!r} must be a whole number (>= 1) of output steps")
        return self


class ProbeConfig(_Table):
    """``[probe]``: the perturbation probes (STIFFNESS.md 2) and the static force (STIFFNESS.md 1).

    ``force_n`` F_ext (N); ``interval_s`` the probe interval dt_probe (s);
    ``n_directions`` equally spaced force directions; ``steps`` fixed Rodas4
    steps per probe interval; ``force_split``: each of the site's two nodes
    gets F_ext ("each") or F_ext / 2 ("half"); ``static_pressure_load``: the
    static force's definition (:class:`~octoarm.model.params.StaticPressureLoad`; default
    configuration-only, whose estimate converges as the interval shrinks).
    """

    force_n: Positive = float(_PROBE["force_n"])
    interval_s: Positive = float(_PROBE["interval_s"])
    n_directions: Annotated[int, Field(strict=True, ge=3)] = _PROBE["n_directions"]
    steps: Count = DEFAULT_PROBE_STEPS
    force_split: ForceSplit = ForceSplit.EACH
    static_pressure_load: StaticPressureLoad = _ARM["static_pressure_load"]


# --------------------------------------------------------------------------- the studies


class ReachingStudyConfig(_Table):
    """``[study.reaching]`` (Section IV-A): probe every ``probe_dt_s`` (s) over the run, and at
    ``figure1_time_s`` (s, the paper's Figure 1 instant) when it lies within the run."""

    probe_dt_s: Positive
    figure1_time_s: NonNegative


class BendingLevel(enum.Enum):
    """How the longitudinal activation level changes across the bending sweep."""

    MEAN_FIXED = "mean_fixed"
    WEAKER_FIXED = "weaker_fixed"


class BendingStudyConfig(_Table):
    """``[study.bending]`` (Section IV-B); see :mod:`octoarm.experiments.bending`.

    ``bend_angles_deg``: target steady bend angles (deg, increasing, each of magnitude below 180).
    ``longitudinal_reference`` a_ref and ``transverse`` a_T: activations in (0, 1].
    ``settle_s`` (s), ``settle_output_dt_s`` (s), ``simulate_approach``: the
    simulation from the straight arm. ``verify_s`` (s), ``speed_tol_m_s``
    (m/s): the steady-state check. ``angle_tol_deg``: how closely a steady
    angle meets its target. ``alternatives``: also sweep the alternative
    model choices at ``alternative_angles_deg``.
    """

    bend_angles_deg: Numbers
    longitudinal_reference: Annotated[float, Field(strict=True, gt=0, le=1)]
    level: BendingLevel
    transverse: Annotated[float, Field(strict=True, gt=0, le=1)]
    settle_s: Positive
    settle_output_dt_s: Positive
    simulate_approach: Flag
    verify_s: Positive
    speed_tol_m_s: Positive
    angle_tol_deg: Positive
    alternatives: Flag
    alternative_angles_deg: Numbers

    @model_validator(mode="after")
    def _angles(self):
        for key in ("bend_angles_deg", "alternative_angles_deg"):
            values = getattr(self, key)
            _increasing(f"study.bending.{key}", values)
            if any(abs(a) >= 180 for a in values):
                raise ConfigError(f"study.bending.{key} = {list(values)}: angles must lie in "
                                  "(-180, 180) deg")
        return self


class TheoryStudyConfig(_Table):
    """``[study.theory]`` (Section V-B): the analytic models at the last time of the reach."""

    time_index: Annotated[int, Field(strict=True)] = -1


class LinearLimitWhere(enum.Enum):
    """Where the robustness study computes the exact F -> 0 limit (the error reference)."""

    EVERY_INTERVAL = "every_interval"
    BASELINE_INTERVAL = "baseline_interval"
    NONE = "none"


class RobustnessStudyConfig(_Table):
    """``[study.robustness]`` (Section VI); see :mod:`octoarm.experiments.robustness`.

    ``forces_n`` (N) and ``intervals_s`` (s): the sweep grid, increasing; it
    must contain ``baseline_force_n``, ``large_force_n`` and
    ``baseline_interval_s``. ``interval_forces_n``: the forces probed at the
    intervals other than the baseline one ("all": every force); they must
    include the baseline and large forces. ``linear``: where the exact F -> 0
    limit is computed. ``steps_check_factor``: Figure 13's pair is also probed
    with this many times the probe steps at the distal sites (0 skips it).
    """

    forces_n: PositiveNumbers
    intervals_s: PositiveNumbers
    baseline_force_n: Positive
    large_force_n: Positive
    baseline_interval_s: Positive
    interval_forces_n: PositiveNumbers | Literal["all"]
    steps_check_factor: Annotated[int, Field(strict=True, ge=0)]
    linear: LinearLimitWhere

    @model_validator(mode="after")
    def _grid(self):
        key = "study.robustness"
        _increasing(f"{key}.forces_n", self.forces_n)
        _increasing(f"{key}.intervals_s", self.intervals_s)
        for name, grid in (("baseline_force_n", self.forces_n), ("large_force_n", self.forces_n),
                           ("baseline_interval_s", self.intervals_s)):
            value = getattr(self, name)
            if not np.any(np.isclose(grid, value, rtol=1e-12, atol=0.0)):
                raise ConfigError(f"{key}.{name} = {value!r}: not in the sweep {list(grid)}")
        if self.interval_forces_n != "all":
            sub = self.interval_forces_n
            _increasing(f"{key}.interval_forces_n", sub)
            for value in [*sub, self.baseline_force_n, self.large_force_n]:
                if not np.any(np.isclose(self.forces_n, value, rtol=1e-12, atol=0.0)):
                    raise ConfigError(f"{key}.interval_forces_n: {value!r} is not in forces_n "
                                      f"{list(self.forces_n)}")
            for value in (self.baseline_force_n, self.large_force_n):
                if not np.any(np.isclose(sub, value, rtol=1e-12, atol=0.0)):
                    raise ConfigError(f"{key}.interval_forces_n = {list(sub)}: must include "
                                      f"{value!r} (Figure 13's pair)")
        return self


class ProbeIntervalStudyConfig(_Table):
    """``[study.probe_interval]``; see :mod:`octoarm.experiments.probe_interval`.

    ``intervals_s``: dt_probe of the small-force estimate (s);
    ``finite_intervals_s``: those of the 16-direction estimate (among
    ``intervals_s``, including the ``[probe]`` interval). ``reaching_times_s``:
    states of the reach (s). ``site_fractions``: sites at these fractions of
    the arm. ``long_probe_steps``: fixed steps of probes longer than the
    ``[probe]`` interval. ``include_bent_arm``: add the bent arm of
    ``bent_arm_config`` (a packaged configuration's name or a TOML path),
    simulated ``bend_settle_s`` (s) then solved to equilibrium.
    """

    intervals_s: PositiveNumbers
    finite_intervals_s: PositiveNumbers
    reaching_times_s: Annotated[tuple[NonNegative, ...], Field(min_length=1)]
    site_fractions: Annotated[tuple[Annotated[float, Field(strict=True, gt=0, le=1)], ...],
                              Field(min_length=1)]
    long_probe_steps: Count
    include_bent_arm: Flag
    bend_settle_s: Positive
    bent_arm_config: str = "bending"

    @model_validator(mode="after")
    def _grids(self):
        _increasing("study.probe_interval.intervals_s", self.intervals_s)
        _increasing("study.probe_interval.finite_intervals_s", self.finite_intervals_s)
        if not set(self.finite_intervals_s) <= set(self.intervals_s):
            raise ConfigError(f"study.probe_interval.finite_intervals_s = "
                              f"{list(self.finite_intervals_s)}: must be among intervals_s")
        return self


class StudyTables(_Table):
    """``[study]``: one optional table of settings per study."""

    reaching: ReachingStudyConfig | None = None
    bending: BendingStudyConfig | None = None
    theory: TheoryStudyConfig | None = None
    robustness: RobustnessStudyConfig | None = None
    probe_interval: ProbeIntervalStudyConfig | None = None


# --------------------------------------------------------------------------- the whole file


def _tag(key: str, default: str):
    def pick(value):
        if isinstance(value, Mapping):
            return value.get(key, default)
        return getattr(value, key, default)
    return Discriminator(pick)


MuscleConfig = Annotated[
    Annotated[HillMuscleConfig, Tag("hill")] | Annotated[LinearMuscleConfig, Tag("linear")],
    _tag("law", "hill")]
PostureConfig = Annotated[
    Annotated[StraightPostureConfig, Tag("straight")] | Annotated[BentPostureConfig, Tag("bent")],
    _tag("posture", "straight")]
ActivationConfig = Annotated[
    Annotated[WaveActivationConfig, Tag("wave")] | Annotated[BendActivationConfig, Tag("bend")]
    | Annotated[ConstantActivationConfig, Tag("constant")]
    | Annotated[TabulatedActivationConfig, Tag("tabulated")],
    _tag("kind", "wave")]

#: Variant tables: section -> (the key naming the variant, its values).
VARIANTS = {"muscle": ("law", ("hill", "linear")), "initial": ("posture", ("straight", "bent")),
            "activation": ("kind", ("wave", "bend", "constant", "tabulated"))}


class Config(_Table):
    """One configuration, fully resolved (defaults filled in); :meth:`to_dict` for provenance."""

    arm: ArmConfig = ArmConfig()
    muscle: MuscleConfig = HillMuscleConfig()
    initial: PostureConfig = StraightPostureConfig()
    activation: ActivationConfig = WaveActivationConfig()
    simulation: SimulationSettings = SimulationSettings()
    probe: ProbeConfig = ProbeConfig()
    study: StudyTables = StudyTables()
    perturbation: PerturbationConfig | None = None

    @model_validator(mode="after")
    def _activation_size(self):
        act, n = self.activation, n_muscles(self.arm.n_segments)
        rows = ([act.values] if isinstance(act, ConstantActivationConfig)
                and isinstance(act.values, tuple) else
                act.values if isinstance(act, TabulatedActivationConfig) else [])
        for row in rows:
            if len(row) != n:
                raise ConfigError(f"activation.values: a row of {len(row)} numbers; the arm of "
                                  f"{self.arm.n_segments} segments has 3N+1 = {n} muscles")
        return self

    def to_dict(self, *, study: str | None = None) -> dict[str, Any]:
        """The configuration as plain TOML-able values: ``parse_config(cfg.to_dict()) == cfg``.

        ``study``: keep only that study's table under ``study`` (what its result depends on).
        """
        out = self.model_dump(mode="json", exclude_none=True)
        if study is not None:
            out["study"] = {k: v for k, v in out.get("study", {}).items() if k == study}
        if not out.get("study"):
            out.pop("study", None)
        return out

    def simulation_dict(self) -> dict[str, Any]:
        """The simulation sections only (:data:`SECTIONS`)."""
        return {k: v for k, v in self.to_dict().items() if k in SECTIONS}

    def replace(self, changes: Mapping[str, Any]) -> Config:
        """A copy with ``changes`` merged in: a nested mapping or dotted keys (``"probe.force_n"``)."""
        return parse_config(merge(self.to_dict(), nest(changes)))


# --------------------------------------------------------------------------- errors


_SHORT = reprlib.Repr()
_SHORT.maxlist = 8
_SHORT.maxstring = 60


def _plain(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def _walk(loc: tuple) -> tuple[str, type | None]:
    """The dotted key of a pydantic error location, and the model that owns its last part."""
    model: Any = Config
    parts: list[str] = []
    i = 0
    while i < len(loc):
        part = loc[i]
        if isinstance(part, int):  # an array index
            parts[-1] = f"{parts[-1]}[{part}]" if parts else f"[{part}]"
            i += 1
            continue
        fields = getattr(model, "model_fields", None)
        if not fields or part not in fields:
            parts.append(str(part))
            return ".".join(parts), model if isinstance(model, type) else None
        parts.append(str(part))
        annotation = fields[part].annotation
        model = _model_in(annotation, loc[i + 1] if i + 1 < len(loc) else None)
        # a union puts its tag or the member's label in the location: skip it
        following = loc[i + 1] if i + 1 < len(loc) else None
        if isinstance(following, str) and len(_members(annotation)) > 1 and (
                _is_tag(annotation, following)
                or following not in getattr(model, "model_fields", {})):
            i += 1
        i += 1
    return ".".join(parts), None


def _members(annotation) -> list:
    """The leaf types of an annotation: Annotated and unions unwrapped."""
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _members(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        return [m for a in typing.get_args(annotation) for m in _members(a)]
    return [annotation]


def _tag_of(model) -> str | None:
    for name in ("law", "posture", "kind"):
        field = getattr(model, "model_fields", {}).get(name)
        if field is not None and isinstance(field.default, str):
            return field.default
    return None


def _is_tag(annotation, part: str) -> bool:
    return any(isinstance(m, type) and issubclass(m, BaseModel) and _tag_of(m) == part
               for m in _members(annotation))


def _model_in(annotation, next_part):
    models = [m for m in _members(annotation) if isinstance(m, type) and issubclass(m, BaseModel)]
    for m in models:
        if _tag_of(m) is not None and _tag_of(m) == next_part:
            return m
    return models[0] if len(models) == 1 else (models[0] if models else None)


def _error_line(error: dict, data: Mapping[str, Any]) -> str:
    """One line for the first pydantic error: the dotted key, the value and why."""
    ctx_error = (error.get("ctx") or {}).get("error")
    if isinstance(ctx_error, ConfigError):
        return str(ctx_error)
    loc = tuple(error["loc"])
    key, owner = _walk(loc)
    kind = error["type"]
    if kind == "extra_forbidden":
        name = key.rsplit(".", 1)[-1]
        known = list(owner.model_fields) if owner is not None else []
        what = "section" if "." not in key else "key"
        close = difflib.get_close_matches(name, known, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        return f"{key}: unknown {what} (known: {', '.join(known) or 'none'}){hint}"
    if kind == "missing":
        return f"{key}: required key is missing"
    if kind == "union_tag_invalid":
        section = key.split(".")[0]
        tag, values = VARIANTS.get(section, ("", ()))
        value = (data.get(section) or {}).get(tag) if isinstance(data.get(section), Mapping) else None
        return (f"{section}.{tag} = {value!r}: expected one of "
                f"{', '.join(map(repr, values))}")
    value = error.get("input")
    why = error["msg"]
    if kind in ("model_type", "dict_type", "model_attributes_type"):
        why = "expected a table"
    elif kind == "enum":
        why = f"expected one of {error.get('ctx', {}).get('expected', '')}"
    elif kind == "literal_error":
        why = f"expected {error.get('ctx', {}).get('expected', '')}"
    elif kind == "finite_number":
        why = "expected a finite number"
    return f"{key} = {_SHORT.repr(_plain(value))}: {why}"


# --------------------------------------------------------------------------- loading


def nest(changes: Mapping[str, Any]) -> dict[str, Any]:
    """``{"probe.force_n": 0.1}`` -> ``{"probe": {"force_n": 0.1}}`` (nested mappings pass through)."""
    out: dict[str, Any] = {}
    for key, value in changes.items():
        parts = str(key).split(".")
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{key}: {part} is a value, not a table")
        if isinstance(value, Mapping):
            node[parts[-1]] = merge(node.get(parts[-1], {}), nest(value))
        else:
            node[parts[-1]] = value
    return out


def merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``over`` merged in, table by table (a value in ``over`` wins).

    A variant table (``[muscle]``, ``[initial]``, ``[activation]``) whose
    variant key changes is replaced, not merged: the old variant's keys do
    not apply to the new one.
    """
    out = copy.deepcopy(dict(base))
    for key, value in over.items():
        old = out.get(key)
        if isinstance(value, Mapping) and isinstance(old, Mapping):
            tag = VARIANTS.get(key, (None,))[0]
            if tag is not None and tag in value and value[tag] != old.get(tag, value[tag]):
                out[key] = copy.deepcopy(dict(value))
            else:
                out[key] = merge(old, value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def apply_profile(data: Mapping[str, Any], profile: str | None) -> dict[str, Any]:
    """``data`` without its ``[profile.*]`` tables, with ``[profile.<profile>]`` merged in."""
    data = dict(data)
    profiles = data.pop("profile", {})
    if not isinstance(profiles, Mapping):
        raise ConfigError(f"profile = {_SHORT.repr(profiles)}: expected tables [profile.NAME]")
    if profile is None:
        return data
    if profile not in profiles:
        known = ", ".join(profiles) or "none"
        raise ConfigError(f"profile {profile!r} is not in this configuration (profiles: {known})")
    return merge(data, profiles[profile])


def parse_config(data: Mapping[str, Any], *, profile: str | None = None) -> Config:
    """Check a configuration mapping (as read from TOML) and resolve its defaults.

    ``profile``: merge ``[profile.<profile>]`` in first. Raises
    :class:`ConfigError` naming the dotted key and the value for an unknown
    section or key, a value of the wrong type or a bad value.
    """
    cfg = check_schema(data, profile=profile)
    _check_values(cfg)
    return cfg


def check_schema(data: Mapping[str, Any], *, profile: str | None = None) -> Config:
    """:func:`parse_config` without the value checks that need the model (and JAX).

    Raises the same :class:`ConfigError` for an unknown section or key, a
    value of the wrong type or out of its range; imports no JAX, so a
    command can refuse a malformed configuration at once. The returned
    :class:`Config` has not been through the model's builders: use
    :func:`parse_config` for one to run.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"config = {_SHORT.repr(data)}: expected a table")
    data = apply_profile(data, profile)
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_error_line(err.errors()[0], data)) from None


def read_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A TOML file as a dict; :class:`ConfigError` naming the file when it cannot be read."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # a UTF-8 byte-order mark is allowed
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a configuration file") from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the configuration: {err.strerror or err}") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not UTF-8 text: {err.reason}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None


def load_config(path: str | os.PathLike[str], *, profile: str | None = None,
                base: Mapping[str, Any] | None = None) -> Config:
    """Read and check a TOML configuration file (schema in the module docstring).

    ``profile``: apply ``[profile.<profile>]`` (from the file, or from
    ``base``). ``base``: a configuration mapping the file is merged over
    (a study's packaged defaults, :func:`packaged_config`).
    """
    data = read_toml(path)
    if base is not None:
        data = merge(base, data)
    try:
        return parse_config(data, profile=profile)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


#: The configurations shipped in the package (``octoarm/configs/*.toml``).
PACKAGED_CONFIGS = ("reaching", "bending")


def packaged_config_path(name: str) -> Path:
    """Path of the packaged configuration ``name`` (``reaching``, ``bending``)."""
    if name not in PACKAGED_CONFIGS:
        raise ConfigError(f"no packaged configuration {name!r} (known: {', '.join(PACKAGED_CONFIGS)})")
    return Path(str(resources.files("octoarm") / "configs" / f"{name}.toml"))


def packaged_config(name: str) -> dict[str, Any]:
    """The packaged configuration ``name`` as a mapping (profiles included)."""
    return read_toml(packaged_config_path(name))


def resolve_reference(ref: str, relative_to: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """A configuration named by ``ref``: a packaged name, or a TOML path (relative to a folder)."""
    if ref in PACKAGED_CONFIGS:
        return packaged_config(ref)
    path = Path(ref)
    if not path.is_absolute() and relative_to is not None:
        path = Path(relative_to) / path
    return read_toml(path)


# --------------------------------------------------------------------------- building


def _built(section: str, build):
    """``build()``, a builder's ValueError re-raised as a ConfigError naming ``section``."""
    try:
        return build()
    except ConfigError:
        raise
    except (ValueError, RuntimeError) as err:
        raise ConfigError(f"{section}: {' '.join(str(err).split())}") from None


def _check_values(cfg: Config) -> None:
    """Value checks the schema cannot make: every builder except the posture's runs once."""
    params = build_params(cfg)
    build_schedule(cfg, params)


def _fields(table: _Table, *skip: str) -> dict[str, Any]:
    return {k: getattr(table, k) for k in type(table).model_fields if k not in skip}


def build_muscle_law(muscle: HillMuscleConfig | LinearMuscleConfig) -> MuscleLaw:
    """The :class:`~octoarm.model.muscle.MuscleLaw` of ``[muscle]``."""
    from octoarm.model.muscle import (
        HillMuscleLaw,
        LinearMuscleLaw,
        PlaceholderCurves,
        PlaceholderFamilyCurves,
        TabulatedCurves,
    )

    if isinstance(muscle, LinearMuscleConfig):
        return LinearMuscleLaw(**_fields(muscle, "law"))
    family = {key: getattr(muscle, key) for key in FAMILY_KEYS}
    if muscle.curves != "placeholder":
        curves = _built("muscle.curves",
                        lambda: TabulatedCurves.from_tables(**_fields(muscle.curves)))
    elif all(v is None for v in family.values()):
        curves = PlaceholderCurves()
    else:  # any key set: the family (equal to the placeholder where all are at its values)
        values = {key: _FAMILY[key] if v is None else v for key, v in family.items()}
        curves = _built("muscle", lambda: PlaceholderFamilyCurves.from_zeros(
            zero_low=values["active_zero_low"], zero_high=values["active_zero_high"],
            exponent=values["active_exponent"]))
    return HillMuscleLaw(curves=curves, **_fields(muscle, "law", "curves", *FAMILY_KEYS))


def build_params(cfg: Config) -> ArmParams:
    """The :class:`~octoarm.model.params.ArmParams` of ``[arm]``, ``[muscle]`` and the static
    force's definition of ``[probe]``."""
    from octoarm.model.params import build_arm, square_arm, tapered_arm

    arm, muscle = perturbed_parameters(cfg)
    law = build_muscle_law(muscle)
    physics = {name: getattr(arm, name) for name in _keyword_defaults(build_arm)
               if name not in ("muscle_law", "static_pressure_load", "clamp_base")}
    physics["static_pressure_load"] = cfg.probe.static_pressure_load
    for name in ("node_mass_kg", "muscle_area_m2"):
        if physics[name] is not None:
            physics[name] = np.asarray(physics[name], dtype=np.float64)

    def build():
        if arm.shape is ArmShape.SQUARE:
            return square_arm(arm.n_segments, arm.length_m, muscle_law=law, **physics)
        return tapered_arm(arm.n_segments, arm.length_m, arm.width_base_m, arm.width_tip_m,
                           muscle_law=law, **physics)

    return _built("arm", build)


def perturbed_parameters(cfg: Config) -> tuple[ArmConfig, HillMuscleConfig | LinearMuscleConfig]:
    """``cfg.arm`` and ``cfg.muscle`` with ``[perturbation] parameters_relative`` applied.

    See :class:`PerturbationConfig`: each constant of :data:`PERTURBED_PARAMETERS`
    that is set, in that order (an array element by element), is multiplied by
    ``1 + parameters_relative * eta``; unchanged (the same objects) without it.
    """
    pert = cfg.perturbation
    if pert is None or pert.parameters_relative == 0.0:
        return cfg.arm, cfg.muscle
    rng = np.random.default_rng(np.random.SeedSequence([pert.seed, 1]))

    def scaled(value):
        if isinstance(value, tuple):
            return tuple(scaled(v) for v in value)
        return float(value) * (1.0 + pert.parameters_relative * rng.standard_normal())

    tables = []
    for name, table in (("arm", cfg.arm), ("muscle", cfg.muscle)):
        fields = type(table).model_fields
        update = {key: scaled(getattr(table, key)) for key in PERTURBED_PARAMETERS[name]
                  if key in fields and getattr(table, key) is not None}
        tables.append(table.model_copy(update=update))
    return tables[0], tables[1]


def build_initial_state(cfg: Config, params: ArmParams) -> ArmState:
    """The initial :class:`~octoarm.model.posture.ArmState` of ``[initial]``, at rest.

    The bent posture is checked here, against the arm's widths, and projected
    onto the constraint; its errors are :class:`ConfigError` too.
    """
    from octoarm.model.posture import BentPosture, bent_state, straight_state

    if isinstance(cfg.initial, StraightPostureConfig):
        return perturbed_state(cfg, straight_state(params))
    posture = BentPosture(**_fields(cfg.initial, "posture"))
    try:
        return perturbed_state(cfg, bent_state(params, posture))
    except ValueError as err:  # the posture names its field: BentPosture.radius_m = ...
        message = " ".join(str(err).split())
        raise ConfigError(message.replace("BentPosture.", "initial.", 1)
                          if message.startswith("BentPosture.") else f"initial: {message}") from None


def perturbed_state(cfg: Config, state: ArmState) -> ArmState:
    """``state`` with its nodes displaced as ``[perturbation]`` says (unchanged without it).

    See :class:`PerturbationConfig`: boundaries 1..N move by
    ``relative * arm.length_m`` (m) times a standard normal of ``seed``.
    """
    import jax.numpy as jnp

    from octoarm.model.posture import ArmState

    pert = cfg.perturbation
    if pert is None or pert.relative == 0.0:
        return state
    positions = np.array(state.positions, dtype=np.float64)
    xi = np.random.default_rng(pert.seed).standard_normal(positions[1:].shape)
    positions[1:] += pert.relative * cfg.arm.length_m * xi
    return ArmState(jnp.asarray(positions), state.velocities)


def build_schedule(cfg: Config, params: ArmParams) -> ActivationSchedule:
    """The :class:`~octoarm.sim.schedules.ActivationSchedule` of ``[activation]``."""
    from octoarm.sim.schedules import (
        ConstantActivation,
        DifferentialBend,
        TabulatedActivation,
        TravellingWave,
    )

    act = cfg.activation
    values = _fields(act, "kind")

    def build():
        if isinstance(act, WaveActivationConfig):
            return TravellingWave.build(params, **values)
        if isinstance(act, BendActivationConfig):
            return DifferentialBend.build(params, **values)
        if isinstance(act, ConstantActivationConfig):
            vector = (np.full(n_muscles(params.n_segments), act.values)
                      if isinstance(act.values, float) else act.values)
            return ConstantActivation.build(params, vector)
        return TabulatedActivation.build(params, act.times_s, act.values)

    return _built("activation", build)


def output_times(sim: SimulationSettings) -> np.ndarray:
    """Output times 0, output_dt_s, ..., duration_s (s) of ``[simulation]``."""
    n = round(sim.duration_s / sim.output_dt_s)
    return np.linspace(0.0, sim.duration_s, n + 1)


def build_control(cfg: Config, params: ArmParams) -> StepControl:
    """Step control of ``[simulation]``: rtol, atol per state (positions m, velocities m/s),
    and the step ceiling ``max_step_s``."""
    from octoarm.sim.integrators import StepControl

    sim = cfg.simulation
    n = params.rest_positions.size
    atol = np.concatenate([np.full(n, sim.atol_position_m), np.full(n, sim.atol_velocity_m_s)])
    return StepControl(rtol=sim.rtol, atol=atol, h_max=sim.max_step_s)


def build_probe(cfg: Config) -> ProbeSettings:
    """The :class:`~octoarm.stiffness.probe.ProbeSettings` of ``[probe]`` (force, interval,
    directions); the steps and force split go to the probed model."""
    from octoarm.stiffness.probe import ProbeSettings

    p = cfg.probe
    return ProbeSettings(force_n=p.force_n, interval_s=p.interval_s, n_directions=p.n_directions)


def build_run(cfg: Config) -> tuple[ArmParams, ArmState, ActivationSchedule, np.ndarray]:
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
    "ALL_SECTIONS",
    "FAMILY_KEYS",
    "MAX_PERTURBATION_RELATIVE",
    "PACKAGED_CONFIGS",
    "PERTURBED_PARAMETERS",
    "SECTIONS",
    "ArmConfig",
    "ArmShape",
    "BendActivationConfig",
    "BendingLevel",
    "BendingStudyConfig",
    "BentPostureConfig",
    "Config",
    "ConfigError",
    "ConstantActivationConfig",
    "HillMuscleConfig",
    "LinearLimitWhere",
    "LinearMuscleConfig",
    "PerturbationConfig",
    "ProbeConfig",
    "ProbeIntervalStudyConfig",
    "ReachingStudyConfig",
    "RobustnessStudyConfig",
    "SimulationSettings",
    "StraightPostureConfig",
    "StudyTables",
    "TabulatedActivationConfig",
    "TabulatedCurvesConfig",
    "TheoryStudyConfig",
    "WaveActivationConfig",
    "apply_profile",
    "build_control",
    "build_initial_state",
    "build_muscle_law",
    "build_params",
    "build_probe",
    "build_run",
    "build_schedule",
    "builder_defaults",
    "check_schema",
    "load_config",
    "merge",
    "nest",
    "output_times",
    "packaged_config",
    "packaged_config_path",
    "parse_config",
    "perturbed_parameters",
    "perturbed_state",
    "read_toml",
    "resolve_reference",
]
