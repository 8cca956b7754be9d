"""The probeable-model interface: what a model must expose to have its stiffness measured.

Held et al. (2012) claim their perturbation method works "for any motion for
any dynamic model". This interface is how: the probe engine
(:mod:`octoarm.stiffness.probe`) calls a model only through these methods,
all pure and ``vmap``-able over states, activations, sites and forces.

A model has a *state* pytree (e.g. node positions and velocities), an
*activation* pytree (its control input u, held constant during a probe),
and ``n_sites`` probe sites indexed 0..n_sites-1 (an integer that may be a
traced array). It implements:

* ``site_point(state, site) -> (2,)``: position of the probed point (m);
* ``site_tangent(state, site) -> (2,)``: local unit tangent of the body there;
* ``point_load(site, force) -> load``: the external load pytree that pushes
  the site with ``force`` (2,) N (``zero_load()`` is the unpushed load);
* ``static_site_force(state, activation, load, site) -> (2,)``: the static
  force acting at the point (N, STIFFNESS.md 1: no damping, no drag, no
  velocity-dependent constraint force, and not the applied force itself);
* ``run(state, activation, load, duration_s) -> state``: advance the state
  for ``duration_s`` with the activation and the load held constant.

Implementations here: :class:`OctopusArmModel` (the arm of MODEL.md); in
``examples/`` and :mod:`octoarm.stiffness.springs`: a chain of point masses
and springs with a closed-form stiffness.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from octoarm.model import geometry
from octoarm.model.forces import force_breakdown
from octoarm.model.layout import DORSAL, VENTRAL
from octoarm.model.params import ArmParams, StaticPressureLoad
from octoarm.model.posture import ArmState
from octoarm.sim.integrators import integrate_fixed, integrate_fixed_shared
from octoarm.sim.schedules import ConstantActivation
from octoarm.sim.simulate import arm_acceleration_fn, arm_jacobian_fn
from octoarm.stiffness.options import DEFAULT_PROBE_STEPS, ForceSplit


class ProbeableModel(eqx.Module):
    """Strategy: a dynamic model whose point stiffness can be probed (see module docstring)."""

    @property
    @abc.abstractmethod
    def n_sites(self) -> int:
        """Number of probe sites."""

    @abc.abstractmethod
    def site_point(self, state, site) -> Float[Array, " 2"]:
        """Position of probe site ``site`` (m)."""

    @abc.abstractmethod
    def site_tangent(self, state, site) -> Float[Array, " 2"]:
        """Unit tangent of the body at ``site``."""

    @abc.abstractmethod
    def zero_load(self):
        """The load pytree with no external force."""

    @abc.abstractmethod
    def point_load(self, site, force: Float[Array, " 2"]):
        """Load pytree pushing ``site`` with ``force`` (N)."""

    @abc.abstractmethod
    def static_site_force(self, state, activation, load, site) -> Float[Array, " 2"]:
        """Static force at ``site`` (N), STIFFNESS.md 1."""

    @abc.abstractmethod
    def run(self, state, activation, load, duration_s):
        """State after ``duration_s`` (s) with activation and load held constant."""

    def static_site_force_variants(self, state, activation, load, site) -> Float[Array, "V 2"]:
        """Static force (N) under every definition the model offers, (V, 2); row 0 is
        :meth:`static_site_force`. Lets one set of probe runs be fitted under several
        definitions. The default offers one."""
        return self.static_site_force(state, activation, load, site)[None]

    def run_batch(self, state, activation, loads, duration_s):
        """Unloaded run and one run per load (leading axis B) from one state.

        Returns (unloaded end state, batched end states). The default runs
        each copy with :meth:`run` under ``vmap``; a model may override it
        with something cheaper that gives the same numbers to its stated
        accuracy.
        """
        ref = self.run(state, activation, self.zero_load(), duration_s)
        ends = jax.vmap(lambda load: self.run(state, activation, load, duration_s))(loads)
        return ref, ends


class OctopusArmModel(ProbeableModel):
    """The arm of MODEL.md as a probeable model.

    Sites are the boundaries 1..N (site s is boundary s + 1): the base
    boundary 0 is clamped and cannot be displaced. The probed point is the
    midpoint of the boundary's ventral and dorsal nodes; its static force is
    the mean of the two nodes' static forces (the paper, Section III). A
    probe run is ``probe_steps`` fixed Rodas4 steps (default 16: 0.125 ms steps
    for the 2 ms default interval; 8 steps let the fast-moving thin tip go
    unstable at t = 0.405-0.435 s of the default reach) (the same step function
    as ``simulate``), identical for every copy of a batch, so the
    pushed-minus-unpushed differences are smooth in the force.

    ``shared_jacobian`` (default True): in :meth:`run_batch` the pushed
    copies reuse the unpushed copy's Jacobian and factorisation at every
    step (:func:`octoarm.sim.integrators.integrate_fixed_shared`); they
    differ from it by ~1e-7 m, so the stage matrix is off by a relative
    O(1e-4) at most and the probe results by far less than the fit error
    (tested against the exact per-copy runs). False runs every copy exactly.
    """

    params: ArmParams
    probe_steps: int = eqx.field(static=True, default=DEFAULT_PROBE_STEPS)
    force_split: ForceSplit = eqx.field(static=True, default=ForceSplit.EACH)
    shared_jacobian: bool = eqx.field(static=True, default=True)

    @property
    def n_sites(self) -> int:
        return self.params.n_segments

    def site_point(self, state: ArmState, site):
        return geometry.centreline(state.positions)[site + 1]

    def site_tangent(self, state: ArmState, site):
        return geometry.boundary_tangents(state.positions)[site + 1]

    def zero_load(self):
        return jnp.zeros_like(self.params.rest_positions)

    def point_load(self, site, force):
        factor = 1.0 if self.force_split is ForceSplit.EACH else 0.5
        node_force = factor * jnp.asarray(force)
        load = self.zero_load()
        return load.at[site + 1, VENTRAL].set(node_force).at[site + 1, DORSAL].set(node_force)

    def static_site_force(self, state: ArmState, activation, load, site):
        fb = force_breakdown(self.params, state.positions, state.velocities, activation, load)
        return jnp.mean(fb.static()[site + 1], axis=0)

    @property
    def static_variants(self) -> tuple[StaticPressureLoad, StaticPressureLoad]:
        """The two static-force definitions of :meth:`static_site_force_variants`, in order."""
        primary = self.params.static_pressure_load
        other = next(v for v in StaticPressureLoad if v is not primary)
        return primary, other

    def static_site_force_variants(self, state: ArmState, activation, load, site):
        """Row 0: the params' StaticPressureLoad definition; row 1: the other one."""
        fb = force_breakdown(self.params, state.positions, state.velocities, activation, load)
        by_kind = {
            kind: jnp.mean(
                fb.static(kind is StaticPressureLoad.WITH_EXTERNAL)[site + 1], axis=0
            )
            for kind in StaticPressureLoad
        }
        return jnp.stack([by_kind[v] for v in self.static_variants])

    def run(self, state: ArmState, activation, load, duration_s):
        schedule = ConstantActivation(activation)
        acc = arm_acceleration_fn(self.params, schedule, load)
        jac = arm_jacobian_fn(self.params, schedule, load)
        h = duration_s / self.probe_steps
        y, _ = integrate_fixed(acc, 0.0, state.flat(), h, self.probe_steps, True, jac)
        return ArmState.from_flat(y, self.params.rest_positions.shape)

    def run_batch(self, state: ArmState, activation, loads, duration_s, n_steps=None):
        """:meth:`ProbeableModel.run_batch`; ``n_steps`` (with ``shared_jacobian`` only): the
        number of fixed steps in place of ``probe_steps``, which may be a traced integer, so
        that one compiled probe serves every step count
        (:func:`octoarm.stiffness.probe.probe_runs`)."""
        if not self.shared_jacobian:
            if n_steps is not None:
                raise ValueError("n_steps applies to the shared-Jacobian runs only")
            return super().run_batch(state, activation, loads, duration_s)
        schedule = ConstantActivation(activation)

        def acc_of_load(load):
            return arm_acceleration_fn(self.params, schedule, load)

        steps = self.probe_steps if n_steps is None else n_steps
        h = duration_s / jnp.asarray(steps, dtype=jnp.float64)
        jac = arm_jacobian_fn(self.params, schedule, None)
        y_ref, ys = integrate_fixed_shared(acc_of_load, state.flat(), loads, h, steps, jac)
        shape = self.params.rest_positions.shape
        return ArmState.from_flat(y_ref, shape), ArmState.from_flat(ys, shape)
