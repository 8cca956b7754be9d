# %% [markdown]
# # A reach and its stiffness ellipses
#
# A three-segment arm starts bent, a wave of activation travels from its base
# to its tip (MODEL.md 9.1), and at two instants of the reach every site is
# probed: pushed by a small force in 16 directions for a short interval, the
# displacements and the static force changes are fitted by least squares to
# a 2 x 2 stiffness matrix K (N/m) per site, whose symmetric part is drawn as
# an ellipse (Held, Yekutieli & Flash, ICRA 2012, Section III). The arm is
# tiny and the reach short so that the page runs in about a minute;
# `octoarm reaching` runs the paper's 20-segment arm through its 1.5 s reach.

# %%
import numpy as np
from matplotlib.figure import Figure

import octoarm

octoarm.enable_x64()  # octoarm computes in 64-bit floats
from octoarm.io.trajectory import segment_activation
from octoarm.model.params import StaticPressureLoad, tapered_arm
from octoarm.model.posture import ArmState, BentPosture, bent_state
from octoarm.plot.arm import draw_arm
from octoarm.sim.schedules import TravellingWave
from octoarm.sim.simulate import simulate
from octoarm.stiffness.ellipse import ellipse_outline
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.stiffness.probe import ProbeSettings, measure_stiffness

# the static force as the reproduction reads MODEL.md 5.4 (the pressure's answer to the probe
# force counted as static); octoarm's default, configuration-only, turns the ellipses across the
# arm at a 2 ms probe (docs/stiffness.md, docs/identify.md)
params = tapered_arm(n_segments=3, length_m=0.036, width_base_m=0.012, width_tip_m=0.008,
                     static_pressure_load=StaticPressureLoad.WITH_EXTERNAL)
state0 = bent_state(params, BentPosture(straight_length_m=0.012, radius_m=0.02, bend_angle_deg=30.0))
# the front takes 50 ms from base to tip; tau: the sigmoid's rise time
wave = TravellingWave.build(params, a_max=1.0, tau_s=0.01, travel_time_s=0.05)
times = np.linspace(0.0, 0.06, 7)  # s
traj = simulate(params, state0, wave, times, progress=False)
print("worst relative area error:", traj.max_area_error)

# %% [markdown]
# Probe the three sites (the boundaries between segments and the tip) at
# t = 20 ms, while the front is on the arm, and at 60 ms, when every muscle is
# fully active: the paper's force of 0.01 N, pushed for its probe interval of
# 2 ms (`ProbeSettings`; the probe-interval tutorial shows why the interval
# matters).

# %%
pick = np.array([2, 6])
states = ArmState(traj.positions[pick], traj.velocities[pick])
sites = np.arange(params.n_segments)
field = measure_stiffness(OctopusArmModel(params), states, traj.activations[pick], sites=sites,
                          settings=ProbeSettings(force_n=0.01, interval_s=0.002), progress=False)
K = np.asarray(field.K)  # (time, site, 2, 2), N/m
ellipse = field.ellipse
for ti, t in enumerate(times[pick]):
    print(f"t = {t * 1e3:.0f} ms")
    for s in sites:
        print(f"  site {s}: tangential {float(ellipse.tangential_stiffness[ti, s]):9.4g} N/m, "
              f"perpendicular {float(ellipse.perpendicular_stiffness[ti, s]):9.4g} N/m, "
              f"shape {float(ellipse.shape[ti, s]):6.3g}, "
              f"major axis {float(ellipse.delta_orientation_deg[ti, s]):6.1f} deg from the tangent")

# %% [markdown]
# As in the paper's Fig. 2, every ellipse is long and thin (a shape, the
# ratio of the eigenvalues, of 15 to 100 here) with its major axis within a
# few degrees of the arm's tangent: the arm resists a push along itself far
# more than one across it. The stiffness falls from base to tip, and rises
# at every site as the front of activation passes it. A small force keeps
# the response linear: the 16 pushes are fitted by one matrix K to a small
# relative residual (the rms force misfit over the rms force change).

# %%
print("largest relative residual of the fits:", float(np.max(field.fit.relative_residual)))
assert np.all(np.isfinite(K))
assert float(np.max(field.fit.relative_residual)) < 0.05
assert np.all(np.abs(np.asarray(ellipse.delta_orientation_deg)) < 10.0)  # major axis ~ tangent
tangential = np.asarray(ellipse.tangential_stiffness)  # (time, site), N/m
assert np.all(np.diff(tangential, axis=1) < 0)  # stiffer towards the base
assert np.all(tangential[1] > tangential[0])  # stiffer once fully active

# %% [markdown]
# Draw the arm at both instants, its segments coloured by their mean
# activation, with each site's ellipse scaled to the same major semi-axis
# (3 mm): the drawing shows shape and orientation, the numbers above the
# magnitude.

# %%
fig = Figure(figsize=(8, 2.6), layout="constrained")
axes = fig.subplots(1, 2)
points = np.asarray(field.probes.point) * 1e3  # (time, site, 2), mm
for ti, (ax, i) in enumerate(zip(axes, pick)):
    draw_arm(ax, traj.positions[i], segment_activation(traj.activations[i], params.n_segments))
    for s in sites:
        Ks = 0.5 * (K[ti, s] + K[ti, s].T)
        scale = 3.0 / np.max(np.abs(np.linalg.eigvalsh(Ks)))  # mm per N/m
        outline = np.asarray(ellipse_outline(Ks, center=points[ti, s], scale=scale))
        ax.fill(outline[:, 0], outline[:, 1], color="purple", zorder=3)  # over the arm
    ax.set_title(f"t = {times[i] * 1e3:.0f} ms")
fig.savefig("reach_ellipses.png")
fig

# %% [markdown]
# The figure it saves, `reach_ellipses.png` (the tests run this page; the
# picture here is that figure, from the same code):
#
# ![The arm at 20 and 60 ms with each site's stiffness ellipse](../../images/tutorial_reach_ellipses.png)
