"""The point impedance of every probe site as study variables (issue 17; STIFFNESS.md 5).

:func:`impedance_variables` evaluates the exact 3x3 impedance of
:mod:`octoarm.stiffness.impedance` (relaxed stiffness K, damping B,
effective inertia Lambda over (x, y, theta) of each boundary) at the states
of a study and writes it as CF variables, one per block of units (a 3x3
matrix over (x, y, theta) mixes N/m, N/rad and N m/rad, and a CF variable
has one unit)::

    impedance_K_xy       K[:2, :2]  N/m      translational block, rotation held
    impedance_K_xy_theta K[:2, 2]   N/rad    force per rotation of the boundary
    impedance_K_theta_xy K[2, :2]   N        couple per displacement (m -> N m/m)
    impedance_K_theta    K[2, 2]    N m/rad  rotational stiffness

and likewise ``impedance_B_*`` (N s/m, N s/rad, N s, N m s/rad) and
``impedance_inertia_*`` (kg, kg m/rad, kg m, kg m^2/rad^2; Lambda is
symmetric, both off-diagonal blocks are kept for uniformity).
``impedance_K_translational`` is the translational stiffness with the
rotation free (Schur complement), in the probe engine's convention (mean
nodal force, :func:`~octoarm.stiffness.impedance.probe_convention`): the
exact relaxed limit of the probe's ``K``, which equals it only at a static
equilibrium with a long probe interval. The relaxed limit is the
quasi-static one: on a moving arm it is the stiffness of the static forces'
Hessian at the instantaneous configuration (``impedance_equilibrium_residual``
says how far from an equilibrium the state is).

Costs one compiled function per arm size (the KKT solve of every site at one
time) and one call per time: exact, no simulation.
"""

from __future__ import annotations

import numpy as np

from octoarm.model.params import ArmParams
from octoarm.stiffness.impedance import point_impedance, probe_convention
from octoarm.stiffness.interface import OctopusArmModel

#: (name, quantity, units of the xy block, xy-theta, theta-xy, theta-theta)
_BLOCKS = (
    ("K", "relaxed stiffness (exact)", "N m-1", "N rad-1", "N", "N m rad-1"),
    ("B", "damping (exact)", "N s m-1", "N s rad-1", "N s", "N m s rad-1"),
    ("inertia", "effective inertia", "kg", "kg m rad-1", "kg m", "kg m2 rad-2"),
)


def impedance_variables(
    params: ArmParams, states, activations, sites, *, dim: str = "time"
) -> dict[str, tuple]:
    """The impedance variables (name -> (dims, values, attrs)) at every state (leading axis T
    of ``states``, an :class:`~octoarm.model.posture.ArmState` with positions (T, N+1, 2, 2) m
    and velocities m/s; ``activations`` (T, 3N+1)) and site of ``sites``; module docstring.
    Dims: (dim, "site"[, "row"[, "col"]]), "row"/"col" the (x, y) labels of the studies."""
    # a plain model: the impedance does not depend on the probe's steps or force split, and
    # one model type per arm size shares one compilation between studies
    imp = point_impedance(OctopusArmModel(params), states, activations, np.asarray(sites))
    d2 = (dim, "site")
    out: dict[str, tuple] = {}
    for name, what, u_xy, u_xt, u_tx, u_tt in _BLOCKS:
        m = np.asarray(getattr(imp, name))
        # K is NaN (missing) where the relaxed limit is singular: impedance_singular
        nan_fill = {"_FillValue": np.nan} if name == "K" else {}
        where = "the boundary's (x, y, theta): midpoint and angle"
        out[f"impedance_{name}_xy"] = ((dim, "site", "row", "col"), m[..., :2, :2], {
            "units": u_xy, "long_name": f"{what}, translational block over {where}", **nan_fill})
        out[f"impedance_{name}_xy_theta"] = ((dim, "site", "row"), m[..., :2, 2], {
            "units": u_xt, "long_name": f"{what}, force per rotation of the boundary", **nan_fill})
        out[f"impedance_{name}_theta_xy"] = ((dim, "site", "col"), m[..., 2, :2], {
            "units": u_tx, "long_name": f"{what}, couple per translation of the boundary",
            **nan_fill})
        out[f"impedance_{name}_theta"] = (d2, m[..., 2, 2], {
            "units": u_tt, "long_name": f"{what}, rotational (couple per rotation of the boundary)",
            **nan_fill})
    out["impedance_K_translational"] = (
        (dim, "site", "row", "col"), np.asarray(probe_convention(imp.K_translational)), {
            "units": "N m-1", "_FillValue": np.nan,
            "long_name": ("relaxed translational stiffness (exact, rotation free) in the probe's "
                          "convention (mean nodal force)")})
    out["impedance_singular"] = (d2, np.asarray(imp.singular).astype(np.int8), {
        "long_name": "whether the relaxed stiffness is singular (K NaN)",
        "flag_values": np.array([0, 1], np.int8), "flag_meanings": "regular singular"})
    out["impedance_stable"] = ((dim,), np.asarray(imp.stable).astype(np.int8), {
        "long_name": "whether the static forces' Hessian on the constraint manifold is positive "
                     "definite", "flag_values": np.array([0, 1], np.int8),
        "flag_meanings": "unstable stable"})
    out["impedance_equilibrium_residual"] = ((dim,), np.asarray(imp.equilibrium_residual), {
        "units": "N", "long_name": "largest static force on the constraint manifold (0 at an "
                                   "equilibrium)"})
    return out

