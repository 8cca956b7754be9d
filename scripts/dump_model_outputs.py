"""Dump the model's outputs of one source tree, to compare two trees bit for bit.

    PYTHONPATH=/path/to/treeA/src python scripts/dump_model_outputs.py a.npz
    PYTHONPATH=/path/to/treeB/src python scripts/dump_model_outputs.py b.npz
    python scripts/dump_model_outputs.py --compare a.npz b.npz

Writes every ForceBreakdown field, the acceleration (eager and jit), the
structured Jacobian and the static force of four small arms (tapered clamped
Hill, square free, linear law, Hill with c_visc) at a random state, and a
20 ms travelling-wave run from the bent posture (positions, velocities,
step counts, pressures). ``--compare`` reports every array whose bytes
differ. Used for issue 14 to show that the default (clamped) model is
unchanged by the new arm options.
"""

from __future__ import annotations

import sys

import numpy as np


def dump(path: str) -> None:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from octoarm.model.forces import acceleration, force_breakdown
    from octoarm.model.jacobian import acceleration_jacobian
    from octoarm.model.muscle import HillMuscleLaw, LinearMuscleLaw
    from octoarm.model.params import square_arm, tapered_arm
    from octoarm.model.posture import bent_state
    from octoarm.sim.schedules import TravellingWave
    from octoarm.sim.simulate import simulate

    arms = {
        "tap": tapered_arm(4, 0.048, width_tip_m=0.006),
        "free": square_arm(3, 0.036, clamp_base=False),
        "lin": tapered_arm(4, 0.048, width_tip_m=0.006, muscle_law=LinearMuscleLaw()),
        "visc": tapered_arm(4, 0.048, width_tip_m=0.006, muscle_law=HillMuscleLaw(c_visc=0.2)),
    }
    out = {}
    for name, arm in arms.items():
        rng = np.random.default_rng(0)
        pos = arm.rest_positions + 2e-4 * rng.standard_normal(arm.rest_positions.shape)
        pos = pos.at[0].set(arm.rest_positions[0])
        vel = jnp.asarray(0.05 * rng.standard_normal(pos.shape)).at[0].set(0.0)
        act = jnp.asarray(rng.uniform(0, 1, 3 * arm.n_segments + 1))
        ext = jnp.asarray(0.01 * rng.standard_normal(pos.shape))
        fb = force_breakdown(arm, pos, vel, act, ext)
        for key, value in fb.__dict__.items():
            if hasattr(value, "shape"):
                out[f"{name}_fb_{key}"] = np.asarray(value)
        out[f"{name}_acc"] = np.asarray(acceleration(arm, pos, vel, act, ext))
        out[f"{name}_jac"] = np.asarray(acceleration_jacobian(arm, pos, vel, act, ext))
        out[f"{name}_jitacc"] = np.asarray(jax.jit(acceleration)(arm, pos, vel, act, ext))
        out[f"{name}_static"] = np.asarray(fb.static())
    arm = arms["tap"]
    traj = simulate(arm, bent_state(arm), TravellingWave.build(arm), np.linspace(0, 0.02, 11),
                    progress=False)
    out["sim_pos"] = np.asarray(traj.positions)
    out["sim_vel"] = np.asarray(traj.velocities)
    out["sim_steps"] = np.array([traj.n_accepted_steps, traj.n_rejected_steps])
    out["sim_ptotal"] = np.asarray(traj.forces.p_total)
    np.savez(path, **out)
    print(f"wrote {len(out)} arrays to {path}")


def compare(path_a: str, path_b: str) -> int:
    a, b = np.load(path_a), np.load(path_b)
    if set(a.files) != set(b.files):
        print("different arrays:", sorted(set(a.files) ^ set(b.files)))
        return 1
    bad = [k for k in a.files if a[k].shape != b[k].shape or a[k].tobytes() != b[k].tobytes()]
    print(f"{len(a.files)} arrays compared; differing bytes: {bad}")
    return 1 if bad else 0


if __name__ == "__main__":
    if sys.argv[1] == "--compare":
        sys.exit(compare(sys.argv[2], sys.argv[3]))
    dump(sys.argv[1])
