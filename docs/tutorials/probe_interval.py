# %% [markdown]
# # The probe-interval question
#
# The paper does not say how long each probe lasts. The estimate K(dt)
# depends on the probe interval dt: for a short interval the arm's inertia
# dominates (K grows like C / dt^2, the mass seen by the push), for a long
# one the arm has moved on. `linear_response_stiffness` gives the F -> 0
# limit of the estimate exactly, for any interval, from one linearisation;
# here it is evaluated at the bent rest arm for intervals from 0.1 ms to 20 ms.

# %%
import numpy as np

import octoarm

octoarm.enable_x64()
from octoarm.model.params import tapered_arm
from octoarm.model.posture import ArmState, BentPosture, bent_state
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.stiffness.linear import linear_response_stiffness

params = tapered_arm(n_segments=3, length_m=0.036, width_base_m=0.012, width_tip_m=0.008)
state = bent_state(params, BentPosture(straight_length_m=0.012, radius_m=0.02, bend_angle_deg=30.0))
states = ArmState(state.positions[None], state.velocities[None])  # one instant
activation = np.full((1, 3 * params.n_segments + 1), 0.5)         # every muscle half active
model = OctopusArmModel(params)
intervals = np.array([1e-4, 1e-3, 2e-3, 2e-2])                    # s
K = np.stack([np.asarray(linear_response_stiffness(model, states, activation, [1], dt).K)
              for dt in intervals])
print("K shape:", K.shape)  # (interval, time, site, static-force variant, 2, 2)
norm = np.linalg.norm(K.reshape(len(intervals), -1, 2, 2), axis=(-1, -2))[:, 0]  # N/m
for dt, n in zip(intervals, norm):
    print(f"dt = {dt * 1e3:5.1f} ms: |K| = {n:10.4g} N/m, dt^2 |K| = {dt**2 * n:.3g} N s^2/m")

# %% [markdown]
# The estimate grows by orders of magnitude as the interval shortens (on
# this arm about 640 N/m at 20 ms, 1.2e5 N/m at 0.1 ms): a short push
# measures the arm's inertia as well as its stiffness, so the interval is
# part of what "the stiffness" means. `octoarm probe-interval` runs the full
# study, with both limits (its figure and summary say which interval octoarm
# uses and why).

# %%
assert np.all(np.isfinite(norm))
assert norm[0] > norm[-1]  # inertia inflates the short-interval estimate
