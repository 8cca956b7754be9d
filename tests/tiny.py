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
