"""A planar Cosserat rod of PyElastica probed on the host (issue 18; needs the ``elastica`` extra).

The rod (PyElastica's ``CosseratRod``, Gazzola et al. 2018) lies in the x-y
plane: n elements between n + 1 nodes, node 0 and element 0 clamped
(``OneEndFixedBC``), each element's normal director d1 along +z and its
tangent director d3 at angle phi_k in the plane, so every planar
configuration is q = (x_0..x_n, y_0..y_n, phi_0..phi_(n-1)).

Probe sites are the nodes 1..n (site s is node s + 1). The push is a
constant force on the node (a PyElastica forcing); the site tangent is the
mean of the two adjacent elements' unit tangents (the last element's at
the tip).

The static force. In PyElastica 1.0 ``CosseratRod.internal_forces`` is the
elastic force of the shear/stretch stresses only,
Delta(Q^T n / e) with n = S (sigma - sigma_rest) (Gazzola et al. 2018,
eq. 2.11; ``elastica/rod/cosserat_rod.py::_compute_internal_forces``): a
function of the positions and directors alone. Damping is not in it: since
PyElastica 0.3 the rod's own ``nu`` is gone and dissipation is a separate
module (``elastica/dissipation.py``: ``AnalyticalLinearDamper`` rescales
the velocities after each step), so the static site force is simply
``internal_forces`` at the node, evaluated at the state, and the push is an
external force that never enters it. The generalised force on phi_k is the
z component of the element's internal torque (d1 = z, so it is component 0
of PyElastica's material-frame torque); with zero angular velocity its
velocity terms (Lagrangian transport, unsteady dilatation) vanish.

Muscle-like activation. The activation is one value a_k in [0, 1] per
element, held constant during a probe. It does what a muscle does to the
arm: it stiffens (shear/stretch matrix S_k and bend matrix B of the
element scaled by 1 + ``active_stiffening`` a) and it changes the rest
shape (rest curvature (1 - a) kappa_curl at each interior node, with a the
mean of the two elements there): an unactivated rod curls with curvature
``curl_per_m``, an activated part straightens. A travelling wave of
activation from base to tip then unrolls the rod distally, with a bend point
travelling along it: a reach in the spirit of Yekutieli et al. (2005) and
Held et al. (2012) (``examples/elastica_reach.py``).

Time stepping: PyElastica's ``PositionVerlet`` with a fixed step
``timestep_s``; a probe of duration_s runs round(duration_s / timestep_s)
steps, the same for every copy.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence

import numpy as np

from octoarm.stiffness.host import Push

#: PyElastica's shear correction factor (elastica/rod/factory_function.py, alpha_c = 27/28).
SHEAR_FACTOR = 27.0 / 28.0


@dataclasses.dataclass(frozen=True)
class RodSpec:
    """A planar clamped Cosserat rod along +x from the origin (SI units).

    ``radius_tip_m`` None: uniform radius; else the radius varies linearly
    from base to tip over the elements (a tapered rod). ``shear_modulus_pa``
    None: E / 3 (PyElastica's default, Poisson ratio 0.5).
    ``damping_per_s``: ``AnalyticalLinearDamper``'s uniform damping
    constant (velocities decay as exp(-damping t)). ``active_stiffening``
    and ``curl_per_m``: the activation model (module docstring).
    """

    n_elements: int
    length_m: float
    radius_base_m: float
    radius_tip_m: float | None = None
    density_kg_m3: float = 1000.0
    youngs_modulus_pa: float = 1e6
    shear_modulus_pa: float | None = None
    damping_per_s: float = 0.0
    timestep_s: float = 1e-4
    active_stiffening: float = 0.0
    curl_per_m: float = 0.0

    def __post_init__(self):
        if not (isinstance(self.n_elements, int) and self.n_elements >= 3):
            raise ValueError(f"RodSpec.n_elements must be an integer >= 3 (PyElastica's minimum), "
                             f"got {self.n_elements!r}")
        for name in ("length_m", "radius_base_m", "density_kg_m3", "youngs_modulus_pa", "timestep_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"RodSpec.{name} must be a finite number > 0, got {v!r}")
        for name in ("radius_tip_m", "shear_modulus_pa"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"RodSpec.{name} must be None or a finite number > 0, got {v!r}")
        for name in ("damping_per_s", "active_stiffening"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"RodSpec.{name} must be a finite number >= 0, got {v!r}")

    @property
    def element_length_m(self) -> float:
        return self.length_m / self.n_elements

    @property
    def radii_m(self) -> np.ndarray:
        """Radius of every element (n,) m."""
        tip = self.radius_base_m if self.radius_tip_m is None else self.radius_tip_m
        centres = (np.arange(self.n_elements) + 0.5) / self.n_elements
        return self.radius_base_m + (tip - self.radius_base_m) * centres

    @property
    def shear_modulus(self) -> float:
        return self.youngs_modulus_pa / 3.0 if self.shear_modulus_pa is None else self.shear_modulus_pa

    @property
    def node_arc_m(self) -> np.ndarray:
        """Rest arc position of every node (n + 1,) m."""
        return np.linspace(0.0, self.length_m, self.n_elements + 1)


@dataclasses.dataclass(frozen=True)
class RodState:
    """A saved rod state: positions and velocities (3, n + 1), directors (3, 3, n) and angular
    velocities (3, n), PyElastica's layout and units."""

    positions: np.ndarray
    velocities: np.ndarray
    directors: np.ndarray
    omegas: np.ndarray


def planar_directors(phi: np.ndarray) -> np.ndarray:
    """Directors (3, 3, n) with rows d1 = +z, d2 = d3 x d1, d3 = (cos phi, sin phi, 0)."""
    c, s = np.cos(phi), np.sin(phi)
    q = np.zeros((3, 3, phi.size))
    q[0, 2] = 1.0
    q[1, 0], q[1, 1] = s, -c
    q[2, 0], q[2, 1] = c, s
    return q


def director_angles(directors: np.ndarray) -> np.ndarray:
    """In-plane angle phi (n,) rad of each element's tangent director d3."""
    return np.arctan2(directors[2, 1], directors[2, 0])


@functools.cache
def _elastica():
    """(elastica, the node-push forcing class, the simulator class), built on first use:
    importing this module needs no PyElastica."""
    try:
        import elastica as ea
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise ImportError("octoarm.adapters.pyelastica needs PyElastica: pip install "
                          "'octoarm[elastica]'") from exc

    class NodePush(ea.NoForces):
        """Adds ``buffer[:3]`` (N) to the external force of node ``int(buffer[3])`` at every
        stage."""

        def __init__(self, buffer: np.ndarray):
            super().__init__()
            self.buffer = buffer

        def apply_forces(self, system, time=0.0):
            system.external_forces[:, int(self.buffer[3])] += self.buffer[:3]

    class Simulator(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
        pass

    return ea, NodePush, Simulator


@dataclasses.dataclass
class _Built:
    simulator: object  # the PyElastica system collection
    rod: object  # elastica.CosseratRod
    push: np.ndarray  # (4,): force (3,) N and node index
    stepper: object  # elastica.PositionVerlet
    shear0: np.ndarray  # (3, 3, n) passive shear/stretch matrices
    bend0: np.ndarray  # (3, 3, n - 1) passive bend matrices
    applied: np.ndarray | None = None  # the activation the rod's material now has


#: One built PyElastica system per RodSpec and process (specs pickle; workers build their own).
_BUILT: dict[RodSpec, _Built] = {}


def _build(spec: RodSpec) -> _Built:
    if spec not in _BUILT:
        ea, node_push, simulator = _elastica()
        kwargs = {} if spec.shear_modulus_pa is None else {"shear_modulus": spec.shear_modulus_pa}
        rod = ea.CosseratRod.straight_rod(
            spec.n_elements, np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]),
            spec.length_m, spec.radii_m, spec.density_kg_m3, youngs_modulus=spec.youngs_modulus_pa,
            **kwargs,
        )
        sim = simulator()
        sim.append(rod)
        sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,),
                                 constrained_director_idx=(0,))
        push = np.zeros(4)
        push[3] = spec.n_elements
        sim.add_forcing_to(rod).using(node_push, buffer=push)
        if spec.damping_per_s > 0:
            sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=spec.damping_per_s,
                                  time_step=spec.timestep_s)
        sim.finalize()
        _BUILT[spec] = _Built(sim, rod, push, ea.PositionVerlet(), rod.shear_matrix.copy(),
                              rod.bend_matrix.copy())
    return _BUILT[spec]


@dataclasses.dataclass(frozen=True, eq=False)
class ElasticaRod:
    """A :class:`RodSpec` rod as a :class:`~octoarm.stiffness.host.HostProbeable` and
    :class:`~octoarm.stiffness.host.HostMechanics` (module docstring). Pickles as its spec."""

    spec: RodSpec

    @property
    def n_sites(self) -> int:
        return self.spec.n_elements

    # ---- state and material ---------------------------------------------------------------

    def _check_activation(self, activation) -> np.ndarray:
        a = np.asarray(activation, dtype=np.float64)
        if a.shape != (self.spec.n_elements,):
            raise ValueError(f"rod activation must have shape ({self.spec.n_elements},), one per "
                             f"element, got {a.shape}")
        if not (np.isfinite(a).all() and (a >= 0).all() and (a <= 1).all()):
            raise ValueError(f"rod activation must lie in [0, 1], got {a!r}")
        return a

    def _apply(self, built: _Built, activation) -> None:
        a = self._check_activation(activation)
        if built.applied is not None and np.array_equal(built.applied, a):
            return
        a_node = 0.5 * (a[1:] + a[:-1])
        gain = self.spec.active_stiffening
        rod = built.rod
        rod.shear_matrix[:] = built.shear0 * (1.0 + gain * a)
        rod.bend_matrix[:] = built.bend0 * (1.0 + gain * a_node)
        rod.rest_kappa[:] = 0.0
        rod.rest_kappa[0] = (1.0 - a_node) * self.spec.curl_per_m
        built.applied = a.copy()

    def _load(self, state: RodState, velocities: bool = True) -> _Built:
        built = _build(self.spec)
        rod = built.rod
        rod.position_collection[:] = state.positions
        rod.director_collection[:] = state.directors
        rod.velocity_collection[:] = state.velocities if velocities else 0.0
        rod.omega_collection[:] = state.omegas if velocities else 0.0
        return built

    @staticmethod
    def _save(rod) -> RodState:
        return RodState(rod.position_collection.copy(), rod.velocity_collection.copy(),
                        rod.director_collection.copy(), rod.omega_collection.copy())

    def planar_state(self, phi: np.ndarray) -> RodState:
        """The rod at rest with element angles ``phi`` (n,) rad, elements at their rest length and
        directors along them (no shear or stretch), base at the origin."""
        phi = np.asarray(phi, dtype=np.float64)
        dl = self.spec.element_length_m
        steps = dl * np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)])
        pos = np.concatenate([np.zeros((3, 1)), np.cumsum(steps, axis=1)], axis=1)
        n = self.spec.n_elements
        return RodState(pos, np.zeros((3, n + 1)), planar_directors(phi), np.zeros((3, n)))

    def straight_state(self) -> RodState:
        """The straight rod along +x at rest."""
        return self.planar_state(np.zeros(self.spec.n_elements))

    def curled_state(self, activation=None) -> RodState:
        """The static equilibrium of the unloaded rod under ``activation`` (default zero): element
        angles step by the rest curvature times the element length (discrete curvature
        phi_k+1 - phi_k over the Voronoi length dl), no shear or stretch."""
        a = np.zeros(self.spec.n_elements) if activation is None else self._check_activation(activation)
        kappa = (1.0 - 0.5 * (a[1:] + a[:-1])) * self.spec.curl_per_m
        # PyElastica's kappa about d1 = +z is the turn rate of d3 for these directors
        phi = np.concatenate([[0.0], np.cumsum(kappa * self.spec.element_length_m)])
        return self.planar_state(phi)

    # ---- HostProbeable ----------------------------------------------------------------------

    def run(self, state: RodState, activation, push: Push | None, duration_s: float) -> RodState:
        built = self._load(state)
        self._apply(built, activation)
        dt = self.spec.timestep_s
        n_steps = round(duration_s / dt)
        if n_steps < 1 or abs(n_steps * dt - duration_s) > 1e-9 * duration_s:
            raise ValueError(f"probe duration {duration_s!r} s is not a whole number of rod time "
                             f"steps ({dt!r} s)")
        built.push[:] = 0.0
        built.push[3] = self.spec.n_elements
        if push is not None:
            built.push[:2] = push.force
            built.push[3] = push.site + 1
        t = np.float64(0.0)
        try:
            for _ in range(n_steps):
                t = built.stepper.step(built.simulator, t, np.float64(dt))
        finally:
            built.push[:3] = 0.0
        return self._save(built.rod)

    def site_point(self, state: RodState, site: int) -> np.ndarray:
        return state.positions[:2, site + 1].copy()

    def site_tangent(self, state: RodState, site: int) -> np.ndarray:
        d = np.diff(state.positions[:2], axis=1)
        t = d / np.linalg.norm(d, axis=0)
        node = site + 1
        v = t[:, node - 1] if node == self.spec.n_elements else t[:, node - 1] + t[:, node]
        return v / np.linalg.norm(v)

    def _internal(self, state: RodState, activation):
        built = self._load(state, velocities=False)
        self._apply(built, activation)
        built.rod.compute_internal_forces_and_torques(np.float64(0.0))
        return built.rod

    def static_site_force(self, state: RodState, activation, site: int) -> np.ndarray:
        return self._internal(state, activation).internal_forces[:2, site + 1].copy()

    # ---- HostMechanics -----------------------------------------------------------------------

    def configuration(self, state: RodState) -> np.ndarray:
        return np.concatenate([state.positions[0], state.positions[1],
                               director_angles(state.directors)])

    def at_rest(self, state: RodState, q) -> RodState:
        n = self.spec.n_elements
        q = np.asarray(q, dtype=np.float64)
        pos = np.zeros((3, n + 1))
        pos[0], pos[1] = q[: n + 1], q[n + 1: 2 * n + 2]
        return RodState(pos, np.zeros((3, n + 1)), planar_directors(q[2 * n + 2:]), np.zeros((3, n)))

    def static_force_field(self, state: RodState, activation) -> np.ndarray:
        rod = self._internal(state, activation)
        return np.concatenate([rod.internal_forces[0], rod.internal_forces[1],
                               rod.internal_torques[0]])

    def generalised_force(self, state: RodState, site: int, force) -> np.ndarray:
        n = self.spec.n_elements
        out = np.zeros(3 * n + 2)
        out[site + 1] = force[0]
        out[n + 1 + site + 1] = force[1]
        return out

    def free_coordinates(self) -> np.ndarray:
        n = self.spec.n_elements
        free = np.ones(3 * n + 2, dtype=bool)
        free[[0, n + 1, 2 * n + 2]] = False  # node 0 (x, y) and element 0 (phi) are clamped
        return free

    # ---- the nominal motion -----------------------------------------------------------------

    def simulate(self, state: RodState, activation_at: Callable[[float], np.ndarray],
                 times_s: Sequence[float]) -> tuple[list[RodState], list[np.ndarray]]:
        """Run from ``state`` at t = 0 with the activation ``activation_at(t)`` (n,) refreshed
        every step, unpushed; return the states and activations at ``times_s`` (ascending,
        each a whole number of steps)."""
        dt = self.spec.timestep_s
        steps = [round(t / dt) for t in times_s]
        if any(abs(k * dt - t) > 1e-9 * max(t, dt) for k, t in zip(steps, times_s)) or \
                steps != sorted(steps) or steps[0] < 0:
            raise ValueError(f"times_s must be ascending whole numbers of rod time steps "
                             f"({dt!r} s), got {list(times_s)!r}")
        built = self._load(state)
        built.push[:3] = 0.0
        states, acts = [], []
        k, t = 0, np.float64(0.0)
        for target in steps:
            while k < target:
                self._apply(built, activation_at(k * dt))
                t = built.stepper.step(built.simulator, t, np.float64(dt))
                k += 1
            states.append(self._save(built.rod))
            acts.append(self._check_activation(activation_at(k * dt)).copy())
        return states, acts


def cantilever_stiffness(spec: RodSpec, node: int) -> tuple[float, float, float]:
    """Closed forms for the clamped uniform rod at ``node`` (its clamped sub-beam of length x):
    (Euler-Bernoulli transverse 3EI/x^3, Timoshenko transverse 1/(x^3/(3EI) + x/(alpha G A)),
    axial EA/x), N/m. alpha = :data:`SHEAR_FACTOR`."""
    x = node * spec.element_length_m
    r = spec.radius_base_m
    area, inertia = math.pi * r * r, math.pi * r**4 / 4.0
    e, g = spec.youngs_modulus_pa, spec.shear_modulus
    eb = 3.0 * e * inertia / x**3
    timoshenko = 1.0 / (x**3 / (3.0 * e * inertia) + x / (SHEAR_FACTOR * g * area))
    return eb, timoshenko, e * area / x
