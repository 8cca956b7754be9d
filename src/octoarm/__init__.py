"""octoarm: a 2D muscular-hydrostat (octopus) arm simulator and stiffness analyser.

The arm model is that of Yekutieli et al. (2005), specified in MODEL.md; the
stiffness method is that of Held, Yekutieli & Flash (ICRA 2012).

Importing octoarm changes nothing in the process: it imports no JAX and sets
no JAX option. octoarm computes in 64-bit floats, so turn them on first
(its entry points raise :class:`Float64Required` otherwise)::

    import octoarm
    octoarm.enable_x64()
    cfg = octoarm.load_config("configs/reaching.toml")
    params, state0, schedule, times = octoarm.build_run(cfg)
    trajectory = octoarm.simulate(params, state0, schedule, times)

The names below are the public API; each is loaded from its module on first
use (so ``import octoarm`` and ``octoarm --help`` stay fast). Using one CPU
device per core is an explicit opt-in: :func:`use_all_cpu_cores`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.2.0"

#: Public name -> the module that defines it.
_API: dict[str, str] = {
    # process setup
    "Float64Required": "octoarm.runtime",
    "enable_x64": "octoarm.runtime",
    "require_x64": "octoarm.runtime",
    "use_all_cpu_cores": "octoarm.runtime",
    "enable_compile_cache": "octoarm.runtime",
    # configuration
    "Config": "octoarm.io.config",
    "ConfigError": "octoarm.io.config",
    "load_config": "octoarm.io.config",
    "parse_config": "octoarm.io.config",
    "build_run": "octoarm.io.config",
    "build_params": "octoarm.io.config",
    "build_control": "octoarm.io.config",
    "build_probe": "octoarm.io.config",
    # the model
    "ArmParams": "octoarm.model.params",
    "StaticPressureLoad": "octoarm.model.params",
    "build_arm": "octoarm.model.params",
    "tapered_arm": "octoarm.model.params",
    "square_arm": "octoarm.model.params",
    "ArmState": "octoarm.model.posture",
    "PlaceholderFamilyCurves": "octoarm.model.muscle",
    "force_breakdown": "octoarm.model.forces",
    "solve_equilibrium": "octoarm.model.equilibrium",
    # simulation
    "simulate": "octoarm.sim.simulate",
    "simulate_batch": "octoarm.sim.simulate",
    "Trajectory": "octoarm.sim.simulate",
    "SimulationUnstable": "octoarm.sim.simulate",
    "StepControl": "octoarm.sim.integrators",
    "TravellingWave": "octoarm.sim.schedules",
    "ConstantActivation": "octoarm.sim.schedules",
    "TabulatedActivation": "octoarm.sim.schedules",
    "CallableActivation": "octoarm.sim.schedules",
    "CoContractionGain": "octoarm.sim.schedules",
    "GrowthRates": "octoarm.sim.sensitivity",
    "trajectory_growth": "octoarm.sim.sensitivity",
    # stiffness
    "ProbeableModel": "octoarm.stiffness.interface",
    "OctopusArmModel": "octoarm.stiffness.interface",
    "ForceSplit": "octoarm.stiffness.interface",
    "ProbeSettings": "octoarm.stiffness.probe",
    "ProbeResult": "octoarm.stiffness.probe",
    "ProbeUnstable": "octoarm.stiffness.probe",
    "StiffnessField": "octoarm.stiffness.probe",
    "probe": "octoarm.stiffness.probe",
    "measure_stiffness": "octoarm.stiffness.probe",
    "measure_stiffness_batch": "octoarm.stiffness.probe",
    "stiffness_field": "octoarm.stiffness.probe",
    "fit_stiffness": "octoarm.stiffness.fit",
    "ellipse_metrics": "octoarm.stiffness.ellipse",
    "linear_response_stiffness": "octoarm.stiffness.linear",
    "instantaneous_limit": "octoarm.stiffness.limits",
    "relaxed_limit": "octoarm.stiffness.limits",
    "ProbeSweep": "octoarm.stiffness.sweep",
    "probe_sweep": "octoarm.stiffness.sweep",
    # impedance: the 3x3 K, B and inertia, design for a target, the reachable set, motions
    "PointImpedance": "octoarm.stiffness.impedance",
    "point_impedance": "octoarm.stiffness.impedance",
    "probe_impedance": "octoarm.stiffness.impedance",
    "DesignProblem": "octoarm.stiffness.design",
    "DesignResult": "octoarm.stiffness.design",
    "design_activations": "octoarm.stiffness.design",
    "ReachableSet": "octoarm.stiffness.reachable",
    "reachable_impedance": "octoarm.stiffness.reachable",
    "StiffnessMeasure": "octoarm.stiffness.motion",
    "stiffness_along": "octoarm.stiffness.motion",
    "quasi_static_gains": "octoarm.stiffness.motion",
    # results
    "write_dataset": "octoarm.io.netcdf",
    "read_dataset": "octoarm.io.netcdf",
    "read_config": "octoarm.io.netcdf",
    # studies
    "STUDIES": "octoarm.experiments.registry",
    "get_study": "octoarm.experiments.registry",
    "run_study": "octoarm.experiments.common",
    "StudyOutput": "octoarm.experiments.common",
    "run_ensemble": "octoarm.experiments.ensemble",
    "run_identify": "octoarm.experiments.identify",
    "IdentifyResult": "octoarm.experiments.identify",
}

__all__ = ["__version__", *_API]


def __getattr__(name: str) -> Any:
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'octoarm' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(__all__)


if TYPE_CHECKING:  # what type checkers and IDEs see: the same names, imported eagerly
    from octoarm.experiments.common import StudyOutput, run_study
    from octoarm.experiments.ensemble import run_ensemble
    from octoarm.experiments.identify import IdentifyResult, run_identify
    from octoarm.experiments.registry import STUDIES, get_study
    from octoarm.io.config import (
        Config,
        ConfigError,
        build_control,
        build_params,
        build_probe,
        build_run,
        load_config,
        parse_config,
    )
    from octoarm.io.netcdf import read_config, read_dataset, write_dataset
    from octoarm.model.equilibrium import solve_equilibrium
    from octoarm.model.forces import force_breakdown
    from octoarm.model.params import (
        ArmParams,
        StaticPressureLoad,
        build_arm,
        square_arm,
        tapered_arm,
    )
    from octoarm.model.muscle import PlaceholderFamilyCurves
    from octoarm.model.posture import ArmState
    from octoarm.runtime import (
        Float64Required,
        enable_compile_cache,
        enable_x64,
        require_x64,
        use_all_cpu_cores,
    )
    from octoarm.sim.integrators import StepControl
    from octoarm.sim.sensitivity import GrowthRates, trajectory_growth
    from octoarm.sim.schedules import (
        CallableActivation,
        CoContractionGain,
        ConstantActivation,
        TabulatedActivation,
        TravellingWave,
    )
    from octoarm.sim.simulate import SimulationUnstable, Trajectory, simulate, simulate_batch
    from octoarm.stiffness.design import DesignProblem, DesignResult, design_activations
    from octoarm.stiffness.ellipse import ellipse_metrics
    from octoarm.stiffness.impedance import PointImpedance, point_impedance, probe_impedance
    from octoarm.stiffness.fit import fit_stiffness
    from octoarm.stiffness.interface import ForceSplit, OctopusArmModel, ProbeableModel
    from octoarm.stiffness.limits import instantaneous_limit, relaxed_limit
    from octoarm.stiffness.linear import linear_response_stiffness
    from octoarm.stiffness.motion import StiffnessMeasure, quasi_static_gains, stiffness_along
    from octoarm.stiffness.probe import (
        ProbeResult,
        ProbeSettings,
        ProbeUnstable,
        StiffnessField,
        measure_stiffness,
        measure_stiffness_batch,
        probe,
        stiffness_field,
    )
    from octoarm.stiffness.reachable import ReachableSet, reachable_impedance
    from octoarm.stiffness.sweep import ProbeSweep, probe_sweep
