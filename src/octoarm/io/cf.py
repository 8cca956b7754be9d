"""CF-1.11 metadata for octoarm's result files: one vocabulary of variable names.

Every result file of octoarm follows the CF metadata conventions, version 1.11
(https://cfconventions.org): each variable and coordinate has a ``long_name``
(and a ``standard_name`` where the CF standard-name table has one), every
``units`` string parses under UDUNITS-2, missing values are NaN declared by
``_FillValue`` (or a declared integer fill value, or a flag variable with
``flag_values``/``flag_meanings``), and the global attributes of
:func:`global_attributes` say what the file is and where it comes from.

The studies label the variables whose meaning depends on the study (their
``long_name`` set where the variable is built wins); :func:`annotate` fills
in, from :data:`LONG_NAMES`, the ``long_name`` of every variable named the
same in every study (``tangential_stiffness`` is the same quantity wherever
it appears), so one table, not a copy per study, says what each name means.
:func:`octoarm.io.netcdf.prepare_dataset` calls it on every file written.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import xarray as xr

#: The conventions every file follows (global attribute ``Conventions``).
CONVENTIONS = "CF-1.11"

#: Global attribute ``institution``.
INSTITUTION = "octoarm contributors (open-source software)"

#: Global attribute ``references``: the method and the model octoarm implements.
REFERENCES = (
    "Held, Yekutieli & Flash, 'Characterizing the Stiffness of a Multi-Segment Flexible Arm "
    "During Motion', IEEE International Conference on Robotics and Automation (ICRA 2012); "
    "Yekutieli, Sagiv-Zohar, Aharonov, Engel, Hochner & Flash, 'Dynamic model of the octopus "
    "arm. I. Biomechanics of the octopus reaching movement', J Neurophysiol 94:1443-1458, 2005"
)

#: CF standard names (CF standard-name table) of octoarm's variables that have one.
STANDARD_NAMES: Mapping[str, str] = {
    "time": "time",
}

#: Flag meanings of 0/1 (and boolean) variables, by variable name; others get "false true".
FLAG_MEANINGS: Mapping[str, str] = {
    "has_bend": "no_bend bend",
    "bend_has_bend": "no_bend bend",
    "prediction_defined": "undefined defined",
    "alternative_prediction_defined": "undefined defined",
}

#: Long names of the variables that mean the same in every study (by name).
LONG_NAMES: Mapping[str, str] = {
    # dimensions and their labels
    "time": "time",
    "site": "probe site index (the site is boundary site + 1)",
    "site_boundary": "boundary index of the probe site",
    "site_arc_position": "rest arc position of the probe site",
    "segment": "segment index",
    "boundary": "boundary index",
    "boundary_arc_position": "rest arc position of the boundary",
    "muscle": "muscle index",
    "muscle_group": "muscle group",
    "side": "side of the arm (ventral, dorsal)",
    "component": "vector component (x, y)",
    "row": "row of the 2 x 2 stiffness matrix (x, y)",
    "col": "column of the 2 x 2 stiffness matrix (x, y)",
    "model": "analytic model of the segment's stiffness",
    "alternative": "mapping choice changed from the default",
    "case": "probed arm state",
    "case_description": "description of the probed arm state",
    "case_time_s": "time of the probed arm state",
    "static_pressure_load": "definition of the static force (what the static pressure includes)",
    "probe_interval_s": "probe interval dt_probe",
    "finite_probe_interval_s": "probe interval dt_probe of the finite-force probes",
    "force_n": "probe force F_ext",
    "check_force_n": "probe force of the step-convergence check",
    "check_site": "probe site of the step-convergence check",
    "check_segment": "segment of the step-convergence check's site",
    "bend_angle": "steady bend angle theta_N - theta_1",
    "settle_time": "time since the activation was switched on",
    # the stiffness fit and its ellipse (octoarm.stiffness)
    "K": "stiffness matrix, -dF_static = K dx",
    "K_std": "one-sigma error of the stiffness matrix entries",
    "K_linear": "exact F -> 0 limit of the stiffness matrix",
    "eig_major": "larger eigenvalue of the symmetric part of K",
    "eig_minor": "smaller eigenvalue of the symmetric part of K",
    "size": "stiffness ellipse area pi eig_major eig_minor",
    "shape": "stiffness ellipse shape eig_major / eig_minor",
    "orientation": "angle of the ellipse's major axis from +x",
    "delta_orientation": "ellipse major axis minus the local arm tangent, in (-90, 90]",
    "tangential_stiffness": "tangential stiffness t^T K t, t the local arm tangent",
    "perpendicular_stiffness": "perpendicular stiffness n^T K n, n the local arm normal",
    "eig_error_major": "relative one-sigma error of the larger eigenvalue",
    "eig_error_minor": "relative one-sigma error of the smaller eigenvalue",
    "relative_residual": "relative residual of the least-squares fit -dF = K dx",
    "antisymmetric_norm": "norm of the antisymmetric part of K over the norm of K",
    "site_point": "position of the probe site (midpoint of its two nodes)",
    "site_tangent": "unit arm tangent at the probe site",
    # the arm's motion
    "positions": "node positions",
    "velocities": "node velocities",
    "activations": "muscle activation",
    "segment_activation": "mean activation of the segment's four muscles",
    "site_activation": "mean activation of the muscles next to the probe site",
    "dorsal_activation": "activation of the dorsal longitudinal muscles",
    "ventral_activation": "activation of the ventral longitudinal muscles",
    "area_relative_error": "relative segment area error (A - A0) / A0",
    "has_bend": "whether the arm has a bend point",
    "bend_site": "probe site of the bend point",
    "bend_arc_position": "rest arc position of the bend point",
    "bend_max_turn": "largest signed turn between adjacent segments",
    "target_bend_angle": "bend angle asked for",
    # robustness, probe-interval and theory studies
    "percent_change": "change of the tangential stiffness from the baseline force",
    "percent_error_vs_linear": "error of the tangential stiffness against the exact F -> 0 limit",
    "interval_percent_change": "change of the tangential stiffness from the baseline interval",
    "unstable": "whether the site's probes went non-finite (values NaN)",
    "probed": "whether this probe interval and force were probed (values NaN where not)",
    "linear_unstable": "whether the F -> 0 limit is non-finite (values NaN)",
    "unstable_steps_check": "whether the step check's probes went non-finite",
    "relaxed_stable": "whether the relaxed (quasi-static) limit is stable",
    "relaxed_max_eigenvalue": "largest eigenvalue of H",
    "probe_steps": "fixed Rodas4 steps per probe",
    "mape_sites_other": "number of sites the MAPE against the other definition covers",
    "prediction_defined": "whether the analytic prediction is defined at the site",
    "alternative_prediction_defined": "whether the alternative prediction is defined at the site",
    "approach_status": "status of the simulated approach (0: ok)",
}

#: Name endings that qualify a variable in :data:`LONG_NAMES` (tried longest first).
SUFFIXES: Mapping[str, str] = {
    "_alt": " (the alternative static-force definition)",
    "_other": " (the other static-force definition)",
    "_linear": " (the exact F -> 0 limit)",
    "_steps_check": " (step-convergence check)",
}

#: Name beginnings that qualify a variable in :data:`LONG_NAMES` (probe-interval study).
PREFIXES: Mapping[str, str] = {
    "small_force_": "small-force limit: ",
    "finite_": "finite-force probes: ",
    "instantaneous_": "dt -> 0 limit: ",
    "relaxed_": "relaxed (quasi-static) limit: ",
}


def long_name_of(name: str) -> str | None:
    """The vocabulary's ``long_name`` for variable ``name``, or ``None`` if it has none.

    A name is looked up as is, then as a known name with one of
    :data:`SUFFIXES` after it and/or one of :data:`PREFIXES` before it.
    """
    if name in LONG_NAMES:
        return LONG_NAMES[name]
    for suffix in sorted(SUFFIXES, key=len, reverse=True):
        if name.endswith(suffix):
            base = long_name_of(name[: -len(suffix)])
            if base is not None:
                return base + SUFFIXES[suffix]
    for prefix, text in PREFIXES.items():
        if name.startswith(prefix):
            base = long_name_of(name[len(prefix):])
            if base is not None:
                return text + base
    return None


def _is_flag(name: str, variable: xr.Variable) -> bool:
    if variable.dtype == np.bool_:
        return True
    return name in FLAG_MEANINGS


def annotate(ds: xr.Dataset) -> xr.Dataset:
    """A shallow copy of ``ds`` with the CF attributes the vocabulary gives.

    Sets, where a variable (data variable or coordinate) lacks them: its
    ``long_name`` (:func:`long_name_of`), its ``standard_name``
    (:data:`STANDARD_NAMES`), and on boolean and 0/1 flag variables
    ``flag_values = [0, 1]`` and ``flag_meanings`` (:data:`FLAG_MEANINGS`,
    else ``"false true"``; a flag carries no ``units``).  Attributes already
    set are kept.
    """
    out = ds.copy(deep=False)
    for name, variable in out.variables.items():
        attrs = dict(variable.attrs)
        text = long_name_of(str(name))
        if text is not None:
            attrs.setdefault("long_name", text)
        if name in STANDARD_NAMES:
            attrs.setdefault("standard_name", STANDARD_NAMES[str(name)])
        if _is_flag(str(name), variable):
            attrs.setdefault("flag_values", np.array([0, 1], dtype=np.int8))
            attrs.setdefault("flag_meanings", FLAG_MEANINGS.get(str(name), "false true"))
            if attrs.get("units") == "1":
                del attrs["units"]
        variable.attrs = attrs
    return out


def global_attributes(ds: xr.Dataset, *, version: str, created_utc: str) -> dict[str, str]:
    """The CF global attributes of a file written now from ``ds``.

    Args:
        ds: the dataset about to be written (its ``title`` and ``history``, if
            any, are kept: the new line is appended to the history).
        version: octoarm's version.
        created_utc: ISO 8601 time of writing.

    Returns:
        ``Conventions``, ``title`` (``ds.attrs["title"]`` or "octoarm result"),
        ``institution``, ``source`` ("octoarm <version>"), ``references``
        (:data:`REFERENCES`) and ``history``.
    """
    line = f"{created_utc} written by octoarm {version} (octoarm.io.netcdf.write_dataset)"
    previous = str(ds.attrs.get("history", "")).strip()
    return {
        "Conventions": CONVENTIONS,
        "title": str(ds.attrs.get("title", "octoarm result")),
        "institution": INSTITUTION,
        "source": f"octoarm {version}",
        "references": REFERENCES,
        "history": f"{previous}\n{line}" if previous else line,
    }


__all__ = [
    "CONVENTIONS",
    "FLAG_MEANINGS",
    "INSTITUTION",
    "LONG_NAMES",
    "PREFIXES",
    "REFERENCES",
    "STANDARD_NAMES",
    "SUFFIXES",
    "annotate",
    "global_attributes",
    "long_name_of",
]
