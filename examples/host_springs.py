"""Probing a simulator that is not JAX: point masses on springs, written in plain NumPy.

The host-side protocol (:class:`octoarm.stiffness.host.HostProbeable`) asks a
simulator for five things: ``n_sites``, ``run(state, activation, push,
duration_s)``, ``site_point``, ``site_tangent`` and ``static_site_force``,
all on NumPy arrays. :func:`octoarm.stiffness.host.measure_host_stiffness`
then runs the unpushed and the 16 pushed copies of every (time, site) on an
executor and fits the stiffness exactly as the JAX engine does.

The model: masses joined by linear springs at rest length, to each other or
to fixed anchors, viscous damping to ground, and optionally a circulatory
force -C (q - q_ref) with C not symmetric (a force field with no potential).
Its static stiffness over all coordinates is K_all = K_springs + C, so

* a short probe (only the pushed mass moves) gives the mass's own block of K_all;
* a long probe (the others settle) gives the Schur complement of that block;

and :func:`octoarm.stiffness.host.host_relaxed_limit` (the model also
implements ``HostMechanics``) gives the latter by finite differences.
tests/test_host.py checks all three. Run this file to see them:

    python examples/host_springs.py
"""

from __future__ import annotations

import dataclasses

import numpy as np

import octoarm
from octoarm.stiffness.host import Push, host_relaxed_limit, measure_host_stiffness
from octoarm.stiffness.probe import ProbeSettings

octoarm.enable_x64()  # a program using octoarm turns on 64-bit floats itself


@dataclasses.dataclass(frozen=True)
class SpringState:
    """Positions (n, 2) m and velocities (n, 2) m/s of the masses."""

    positions: np.ndarray
    velocities: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class NumpySprings:
    """Masses on linear springs, integrated by fixed classical Runge-Kutta steps of ``step_s``.

    ``ends[j] = (i, k)``: spring j pulls mass i towards mass k, or towards
    ``anchors[j]`` (m) when k = -1; ``stiffness`` (N/m) and ``rest_length``
    (m) per spring; ``mass`` (n,) kg; ``damping`` N s/m to ground;
    ``circulation`` (2n, 2n) N/m and ``reference`` (n, 2) m: the force
    -C (q - q_ref). The activation is a gain on every spring stiffness.
    """

    mass: np.ndarray
    ends: tuple[tuple[int, int], ...]
    anchors: np.ndarray
    stiffness: np.ndarray
    rest_length: np.ndarray
    circulation: np.ndarray
    reference: np.ndarray
    damping: float = 2.0
    step_s: float = 2e-3

    @property
    def n_sites(self) -> int:
        return int(self.mass.shape[0])

    def _static_forces(self, pos, activation):
        f = -(self.circulation @ (pos - self.reference).ravel()).reshape(pos.shape)
        for s, (i, j) in enumerate(self.ends):
            d = pos[i] - (self.anchors[s] if j < 0 else pos[j])
            length = np.linalg.norm(d)
            pull = activation * self.stiffness[s] * (length - self.rest_length[s]) * d / length
            f[i] -= pull
            if j >= 0:
                f[j] += pull
        return f

    # HostProbeable
    def run(self, state, activation, push: Push | None, duration_s):
        load = np.zeros_like(state.positions)
        if push is not None:
            load[push.site] = push.force
        n_steps = max(1, round(duration_s / self.step_s))
        h = duration_s / n_steps

        def rate(x, v):
            f = self._static_forces(x, activation) - self.damping * v + load
            return v, f / self.mass[:, None]

        x, v = state.positions.copy(), state.velocities.copy()
        for _ in range(n_steps):  # classical RK4
            k1 = rate(x, v)
            k2 = rate(x + 0.5 * h * k1[0], v + 0.5 * h * k1[1])
            k3 = rate(x + 0.5 * h * k2[0], v + 0.5 * h * k2[1])
            k4 = rate(x + h * k3[0], v + h * k3[1])
            x = x + h / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            v = v + h / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        return SpringState(x, v)

    def site_point(self, state, site):
        return state.positions[site].copy()

    def site_tangent(self, state, site):
        return np.array([1.0, 0.0])

    def static_site_force(self, state, activation, site):
        # the springs' and the circulatory force only: no damping, and not the push
        return self._static_forces(state.positions, activation)[site]

    # HostMechanics
    def configuration(self, state):
        return state.positions.ravel().copy()

    def at_rest(self, state, q):
        pos = np.asarray(q, dtype=np.float64).reshape(state.positions.shape)
        return SpringState(pos, np.zeros_like(pos))

    def static_force_field(self, state, activation):
        return self._static_forces(state.positions, activation).ravel()

    def generalised_force(self, state, site, force):
        out = np.zeros_like(state.positions)
        out[site] = force
        return out.ravel()

    def free_coordinates(self):
        return np.ones(2 * self.n_sites, dtype=bool)


def _unit(deg):
    a = np.deg2rad(deg)
    return np.array([np.cos(a), np.sin(a)])


def two_mass_chain(circulation: np.ndarray | None = None):
    """Mass 0 (10 g) at the origin, mass 1 (20 g) 1 m away along 10 deg, springs of 1 m at rest.

    Returns (model, state, K_all): K_all (4, 4) N/m the static stiffness of all four coordinates
    (springs assembled, plus ``circulation``).
    """
    x1 = _unit(10.0)
    springs = [  # (i, j, anchor, k N/m)
        (0, -1, -_unit(200.0), 300.0),
        (0, -1, -_unit(100.0), 80.0),
        (0, 1, np.zeros(2), 150.0),
        (1, -1, x1 - _unit(70.0), 60.0),
        (1, -1, x1 - _unit(-30.0), 40.0),
    ]
    c = np.zeros((4, 4)) if circulation is None else np.asarray(circulation, dtype=np.float64)
    positions = np.stack([np.zeros(2), x1])
    model = NumpySprings(
        mass=np.array([0.01, 0.02]),
        ends=tuple((i, j) for i, j, _, _ in springs),
        anchors=np.stack([a for _, _, a, _ in springs]),
        stiffness=np.array([k for *_, k in springs]),
        rest_length=np.ones(len(springs)),
        circulation=c,
        reference=positions.copy(),
    )

    def block(deg, k):
        return k * np.outer(_unit(deg), _unit(deg))

    k0 = block(200.0, 300.0) + block(100.0, 80.0)
    k01 = block(10.0, 150.0)
    k1 = block(70.0, 60.0) + block(-30.0, 40.0)
    k_all = np.block([[k0 + k01, -k01], [-k01, k1 + k01]]) + c
    return model, SpringState(positions, np.zeros((2, 2))), k_all


def closed_forms(k_all: np.ndarray, site: int) -> tuple[np.ndarray, np.ndarray]:
    """(instantaneous, relaxed) point stiffness (N/m) of mass ``site``: its own 2x2 block of K_all,
    and the Schur complement of that block (the other mass in equilibrium)."""
    own = slice(2 * site, 2 * site + 2)
    other = slice(2 - 2 * site, 4 - 2 * site)
    inst = k_all[own, own]
    return inst, inst - k_all[own, other] @ np.linalg.solve(k_all[other, other], k_all[other, own])


#: A circulatory C: mass 1 pulls mass 0 at +90 deg of its displacement (no reaction), and mass 0
#: feels a follower-like term of its own displacement.
CIRCULATION = np.block([[40.0 * np.array([[0.0, 1.0], [-1.0, 0.0]]),
                         60.0 * np.array([[0.0, -1.0], [1.0, 0.0]])],
                        [np.zeros((2, 2)), np.zeros((2, 2))]])


def main(verbose: bool = True) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Probe mass 0 of the circulatory chain short and long, and take its relaxed limit.

    Returns {name: (estimate, closed form)} in N/m: ``short`` (1 N for 1 us: dx ~ 5e-11 m, well
    above round-off; only the pushed mass moves), ``long`` (1 mN for 0.5 s: the other mass has
    settled) and ``relaxed`` (finite differences of the model's statics).
    """
    model, state, k_all = two_mass_chain(CIRCULATION)
    k_inst, k_rel = closed_forms(k_all, 0)
    out = {}
    for name, probe, k_exact in (("short", ProbeSettings(1.0, 1e-6), k_inst),
                                 ("long", ProbeSettings(1e-3, 0.5), k_rel)):
        field = measure_host_stiffness(model, [state], [1.0], [0], probe)
        out[name] = (np.asarray(field.K[0, 0]), k_exact)
    rel = host_relaxed_limit(model, [state], [1.0], [0])
    out["relaxed"] = (np.asarray(rel.stiffness()[0, 0]), k_rel)
    if verbose:
        for name, (k, k_exact) in out.items():
            print(f"{name}: K (N/m)\n{k}\nclosed form\n{k_exact}")
    return out


if __name__ == "__main__":
    main()
