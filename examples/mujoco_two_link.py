"""Probing a MuJoCo model: a planar two-link arm with joint stiffness, against its closed form.

The arm moves in the x-y plane: a shoulder hinge at the origin, link 1 of
length l1 with a point mass m1 at the elbow, an elbow hinge, link 2 of length
l2 with a point mass m2 at the hand, and the probe site "hand" at the end.
Each joint has a spring (stiffness k_i about ``springref``) and a damper;
gravity, when on, acts along -y. With J the hand Jacobian and W_1, W_2 the
weights of the two masses, the hand stiffness at a static equilibrium is

    K = J^-T (Kq + K_g) J^-1,      Kq = diag(k1, k2),
    K_g = -d(J_e^T W_1 + J_h^T W_2)/dq
        = [[x_e.W_1 + x_h.W_2,  l2 e_2.W_2], [l2 e_2.W_2,  l2 e_2.W_2]]

(x_e, x_h the elbow and hand positions, e_2 the unit vector of link 2):
Kq alone at an unloaded equilibrium, plus the geometric stiffness of the
load under gravity. With two joints and a planar site, J is square, so the
probe gives this K for any probe interval (only the O(F) nonlinearity of
the arm remains). Run this file to see it:

    python examples/mujoco_two_link.py
"""

from __future__ import annotations

import dataclasses

import numpy as np

import octoarm
from octoarm.adapters.mujoco import MujocoModel
from octoarm.stiffness.host import host_relaxed_limit, measure_host_stiffness
from octoarm.stiffness.probe import ProbeSettings

octoarm.enable_x64()  # a program using octoarm turns on 64-bit floats itself

GRAVITY_M_S2 = 9.81


@dataclasses.dataclass(frozen=True)
class TwoLinkArm:
    """Lengths l1, l2 (m), point masses m1 (elbow), m2 (hand) (kg), joint stiffness k1, k2
    (N m/rad), joint damping (N m s/rad), gravity on or off, time step (s)."""

    l1: float = 0.3
    l2: float = 0.25
    m1: float = 1.0
    m2: float = 0.5
    k1: float = 20.0
    k2: float = 8.0
    damping: float = 0.5
    gravity: bool = False
    timestep_s: float = 1e-4

    def xml(self, springref=(0.0, 0.0)) -> str:
        """The MJCF text, with the joint springs at rest at ``springref`` (rad)."""
        g = -GRAVITY_M_S2 if self.gravity else 0.0
        r = 0.01  # sphere radius (m): it sets the spheres' inertia, not the statics
        return f"""
<mujoco model="two_link">
  <compiler angle="radian"/>
  <option timestep="{self.timestep_s!r}" gravity="0 {g!r} 0" integrator="implicitfast">
    <flag contact="disable" constraint="disable"/>
  </option>
  <worldbody>
    <body name="upper">
      <joint name="shoulder" type="hinge" axis="0 0 1" stiffness="{self.k1!r}"
             springref="{float(springref[0])!r}" damping="{self.damping!r}"/>
      <geom type="capsule" fromto="0 0 0 {self.l1!r} 0 0" size="{r}" mass="0"/>
      <geom type="sphere" pos="{self.l1!r} 0 0" size="{r}" mass="{self.m1!r}"/>
      <body name="fore" pos="{self.l1!r} 0 0">
        <joint name="elbow" type="hinge" axis="0 0 1" stiffness="{self.k2!r}"
               springref="{float(springref[1])!r}" damping="{self.damping!r}"/>
        <geom type="capsule" fromto="0 0 0 {self.l2!r} 0 0" size="{r}" mass="0"/>
        <geom type="sphere" pos="{self.l2!r} 0 0" size="{r}" mass="{self.m2!r}"/>
        <site name="hand" pos="{self.l2!r} 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""

    def kinematics(self, q):
        """(elbow position, hand position, unit vector of link 2, hand Jacobian (2, 2))."""
        q1, q12 = q[0], q[0] + q[1]
        e1 = np.array([np.cos(q1), np.sin(q1)])
        e2 = np.array([np.cos(q12), np.sin(q12)])
        x_e, x_h = self.l1 * e1, self.l1 * e1 + self.l2 * e2
        perp = np.array([[0.0, -1.0], [1.0, 0.0]])
        jac = np.stack([perp @ x_h, self.l2 * perp @ e2], axis=1)
        return x_e, x_h, e2, jac

    def gravity_torque(self, q) -> np.ndarray:
        """J_e^T W_1 + J_h^T W_2 (N m): the weights as joint torques (zero with gravity off)."""
        if not self.gravity:
            return np.zeros(2)
        x_e, _, _, jac = self.kinematics(q)
        perp = np.array([[0.0, -1.0], [1.0, 0.0]])
        w1, w2 = np.array([0.0, -self.m1 * GRAVITY_M_S2]), np.array([0.0, -self.m2 * GRAVITY_M_S2])
        return np.array([(perp @ x_e) @ w1, 0.0]) + jac.T @ w2

    def springref_for_equilibrium(self, q) -> np.ndarray:
        """The spring rest angles that make ``q`` a static equilibrium: Kq (q - q_ref) = tau_g."""
        return np.asarray(q, dtype=np.float64) - self.gravity_torque(q) / np.array([self.k1, self.k2])

    def hand_stiffness(self, q) -> np.ndarray:
        """The closed form K = J^-T (Kq + K_g) J^-1 (N/m) at the equilibrium ``q`` (module
        docstring)."""
        x_e, x_h, e2, jac = self.kinematics(q)
        k_g = np.zeros((2, 2))
        if self.gravity:
            w1, w2 = np.array([0.0, -self.m1 * GRAVITY_M_S2]), np.array([0.0, -self.m2 * GRAVITY_M_S2])
            c = self.l2 * e2 @ w2
            k_g = np.array([[x_e @ w1 + x_h @ w2, c], [c, c]])
        j_inv = np.linalg.inv(jac)
        return j_inv.T @ (np.diag([self.k1, self.k2]) + k_g) @ j_inv

    def model(self, q) -> tuple[MujocoModel, object]:
        """The MuJoCo model with ``q`` as its static equilibrium, and the state at rest there."""
        model = MujocoModel(self.xml(tuple(self.springref_for_equilibrium(q))), ("hand",))
        return model, model.initial_state(q)


#: The probe of the example: 10 mN for 20 ms (200 steps of 0.1 ms).
PROBE = ProbeSettings(force_n=0.01, interval_s=0.02)


def main(verbose: bool = True) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Probe the hand unloaded and under gravity; {case: (probe K, relaxed-limit K, closed form)}."""
    q = np.array([0.4, 1.2])  # rad
    out = {}
    for name, arm in (("unloaded", TwoLinkArm()), ("gravity", TwoLinkArm(gravity=True))):
        model, state = arm.model(q)
        field = measure_host_stiffness(model, [state], [np.zeros(0)], [0], PROBE)
        rel = host_relaxed_limit(model, [state], [np.zeros(0)], [0])
        out[name] = (np.asarray(field.K[0, 0]), np.asarray(rel.stiffness()[0, 0]),
                     arm.hand_stiffness(q))
        if verbose:
            print(f"{name}: probe K (N/m)\n{out[name][0]}\nrelaxed limit\n{out[name][1]}\n"
                  f"closed form J^-T (Kq + K_g) J^-1\n{out[name][2]}")
    return out


if __name__ == "__main__":
    main()
