"""Tiny configurations shared by the study tests (a 3-segment arm, a 0.3 s reach)."""

#: A 3-segment tapered arm bent at 30 deg, reaching with a 0.2 s wave, 0.3 s simulated.
TINY_REACH_TOML = """
[arm]
shape = "tapered"
n_segments = 3
length_m = 0.036
width_base_m = 0.012
width_tip_m = 0.008
[initial]
posture = "bent"
straight_length_m = 0.012
radius_m = 0.02
bend_angle_deg = 30.0
[activation]
kind = "wave"
travel_time_s = 0.2
[simulation]
duration_s = 0.3
output_dt_s = 0.1
"""


#: The sweep tests' arm, as dotted keys: 3 segments bent at 90 deg, a 0.05 s reach.
TINY_SWEEP = {
    "arm.n_segments": 3, "arm.length_m": 0.036, "arm.width_base_m": 0.012,
    "arm.width_tip_m": 0.008, "initial.straight_length_m": 0.010, "initial.bend_angle_deg": 90.0,
    "simulation.duration_s": 0.05, "simulation.output_dt_s": 0.01, "simulation.rtol": 1e-4,
}

#: :data:`TINY_SWEEP` as a reaching study probed at 0.025 s intervals.
TINY_SWEEP_REACH = {**TINY_SWEEP, "initial.radius_m": 0.02, "study.reaching.probe_dt_s": 0.025,
                    "study.reaching.figure1_time_s": 0.025}
