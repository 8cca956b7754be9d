"""The batched path: B runs that differ only in numbers, ``vmap``-ed, equal each run alone.

``jax.vmap`` computes every member with the same operations as the member
alone, so the batch must reproduce each lone run to rounding: the batched
kernels round differently (other loop and vector orders), by ~1e-16
relative per operation, and nothing else may differ. The tiny arm (3
segments, 0.05 s) keeps it cheap.
"""

import numpy as np
import pytest

from octoarm.io.config import build_control, build_probe, build_run, parse_config
from octoarm.model.posture import ArmState
from octoarm.sim.integrators import StepControl
from octoarm.sim.simulate import SimulationUnstable, simulate, simulate_batch
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.stiffness.probe import measure_stiffness, measure_stiffness_batch
from octoarm.io.config import merge, nest, packaged_config

TINY = {
    "arm.n_segments": 3, "arm.length_m": 0.036, "arm.width_base_m": 0.012,
    "arm.width_tip_m": 0.008, "initial.straight_length_m": 0.010, "initial.bend_angle_deg": 90.0,
    "simulation.duration_s": 0.05, "simulation.output_dt_s": 0.01, "simulation.rtol": 1e-4,
}
#: Three runs that differ in numbers only: the wave's speed, the taper, the muscle strength.
MEMBERS = [{}, {"activation.travel_time_s": 0.1, "arm.width_tip_m": 0.006},
           {"activation.travel_time_s": 0.3, "muscle.sigma_max": 6e4}]


def _config(values):
    return parse_config(merge(packaged_config("reaching"), nest({**TINY, **values})))


@pytest.fixture(scope="module")
def runs():
    cfgs = [_config(v) for v in MEMBERS]
    built = [build_run(c) for c in cfgs]
    controls = [build_control(c, b[0]) for c, b in zip(cfgs, built)]
    return cfgs, built, controls


def test_a_batch_of_runs_equals_each_run_alone(runs):
    cfgs, built, controls = runs
    alone = [simulate(p, s, w, t, control=c, progress=False) for (p, s, w, t), c in zip(built, controls)]
    batch = simulate_batch([b[0] for b in built], [b[1] for b in built], [b[2] for b in built],
                           built[0][3], controls=controls, progress=False)
    for one, many in zip(alone, batch):
        scale = np.max(np.abs(np.asarray(one.positions)))
        np.testing.assert_allclose(np.asarray(many.positions), np.asarray(one.positions),
                                   rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(np.asarray(many.velocities), np.asarray(one.velocities),
                                   rtol=1e-9, atol=1e-12)
        assert (many.n_accepted_steps, many.n_rejected_steps) == (one.n_accepted_steps,
                                                                 one.n_rejected_steps)
    # the members really differ (else the test could not fail on a mixed-up lane)
    tips = [np.asarray(t.positions)[-1, -1, 0] for t in batch]
    assert min(np.linalg.norm(tips[i] - tips[j]) for i in range(3) for j in range(i)) > 1e-4


def test_a_failing_run_leaves_the_others_and_reports_as_alone(runs):
    cfgs, built, controls = runs
    # h_min above h_max: the first step underflows, in this member only (a numeric leaf)
    bad = StepControl(rtol=controls[1].rtol, atol=controls[1].atol, h_min=1.0,
                      h_max=controls[1].h_max)
    mixed = [controls[0], bad, controls[2]]
    with pytest.raises(SimulationUnstable) as alone:
        simulate(*built[1], control=bad, progress=False)
    good = simulate(*built[2], control=controls[2], progress=False)
    # one chunk of outputs, and chunks of 2: the failed run then sits idle through two more
    for chunk in (25, 2):
        batch = simulate_batch([b[0] for b in built], [b[1] for b in built],
                               [b[2] for b in built], built[0][3], controls=mixed,
                               progress=False, return_failures=True, chunk=chunk)
        assert isinstance(batch[1], SimulationUnstable) and str(batch[1]) == str(alone.value)
        np.testing.assert_allclose(np.asarray(batch[2].positions), np.asarray(good.positions),
                                   rtol=0, atol=1e-12 * float(np.max(np.abs(good.positions))))
        assert (batch[2].n_accepted_steps, batch[2].n_rejected_steps) == (
            good.n_accepted_steps, good.n_rejected_steps)
    with pytest.raises(SimulationUnstable):
        simulate_batch([b[0] for b in built], [b[1] for b in built], [b[2] for b in built],
                       built[0][3], controls=mixed, progress=False)


def test_runs_of_other_arm_sizes_cannot_share_a_batch(runs):
    cfgs, built, controls = runs
    other = build_run(_config({"arm.n_segments": 4}))
    with pytest.raises(ValueError, match="run 1 differs from run 0 in structure"):
        simulate_batch([built[0][0], other[0]], [built[0][1], other[1]], [built[0][2], other[2]],
                       built[0][3], progress=False)


def test_a_batch_of_probe_maps_equals_each_map_alone(runs):
    cfgs, built, controls = runs
    trajs = simulate_batch([b[0] for b in built], [b[1] for b in built], [b[2] for b in built],
                           built[0][3], controls=controls, progress=False)
    idx = np.array([0, 2, 5])  # the 3 probe times of tests/test_sweep_batch.py: same shapes
    models = [OctopusArmModel(b[0], probe_steps=c.probe.steps, force_split=c.probe.force_split)
              for b, c in zip(built, cfgs)]
    states = [ArmState(t.positions[idx], t.velocities[idx]) for t in trajs]
    acts = [t.activations[idx] for t in trajs]
    sites = np.arange(models[0].n_sites)
    settings = build_probe(cfgs[0])
    batch = measure_stiffness_batch(models, states, acts, sites, settings, progress=False)
    worst = 0.0
    for model, st, act, field in zip(models, states, acts, batch):
        alone = measure_stiffness(model, st, act, sites, settings, progress=False)
        K, K1 = np.asarray(field.K), np.asarray(alone.K)
        worst = max(worst, float(np.max(np.abs(K - K1)) / np.max(np.abs(K1))))
        np.testing.assert_allclose(np.asarray(field.probes.dx), np.asarray(alone.probes.dx),
                                   rtol=0, atol=1e-10 * float(np.max(np.abs(alone.probes.dx))))
    # dx is a difference of positions ~1e-7 m apart on an arm of ~1e-2 m: rounding of 1e-16 in
    # a position is ~1e-11 of dx, and K inherits it
    assert worst < 1e-9, worst
    Ks = [np.asarray(f.K)[-1, -1] for f in batch]
    assert np.max(np.abs(Ks[0] - Ks[2])) > 1e-3 * np.max(np.abs(Ks[0]))  # the members differ


_SPLIT_SCRIPT = r"""
import json
import numpy as np, jax
import octoarm
octoarm.enable_x64()
import octoarm.sim.simulate as sim
import octoarm.stiffness.probe as probe_mod
from test_batch import MEMBERS, _config
from octoarm.io.config import build_control, build_probe, build_run
from octoarm.model.posture import ArmState
from octoarm.stiffness.interface import OctopusArmModel

cfgs = [_config(v) for v in MEMBERS]  # 3 runs: padded to 4 for 2 devices
built = [build_run(c) for c in cfgs]
controls = [build_control(c, b[0]) for c, b in zip(cfgs, built)]
args = ([b[0] for b in built], [b[1] for b in built], [b[2] for b in built], built[0][3])
calls = []
split_step = sim.advance_batch_split
sim.advance_batch_split = lambda *a: calls.append(1) or split_step(*a)
out = {}
for label in ("split", "one"):
    if label == "one":  # the same calls on one device
        sim.time_sharding = probe_mod.time_sharding = lambda: None
    trajs = sim.simulate_batch(*args, controls=controls, progress=False)
    idx = np.array([0, 2, 5])
    models = [OctopusArmModel(b[0], probe_steps=c.probe.steps, force_split=c.probe.force_split)
              for b, c in zip(built, cfgs)]
    fields = probe_mod.measure_stiffness_batch(
        models, [ArmState(t.positions[idx], t.velocities[idx]) for t in trajs],
        [t.activations[idx] for t in trajs], np.arange(3), build_probe(cfgs[0]), progress=False)
    out[label] = dict(pos=[np.asarray(t.positions).tolist() for t in trajs],
                      steps=[[t.n_accepted_steps, t.n_rejected_steps] for t in trajs],
                      dx=[np.asarray(f.probes.dx).tolist() for f in fields])
print(json.dumps(dict(devices=len(jax.devices()), split_calls=len(calls), **out)))
"""


def test_a_batch_split_over_two_cpu_devices_equals_it_on_one():
    """simulate_batch and measure_stiffness_batch with their runs split over two CPU devices (one
    per core, as the command line asks; 3 runs padded to 4) give the one-device batch's steps
    and numbers to rounding."""
    from two_devices import run_on_two_cpu_devices

    out = run_on_two_cpu_devices(_SPLIT_SCRIPT)
    assert out["devices"] == 2 and out["split_calls"] > 0
    split, one = out["split"], out["one"]
    assert split["steps"] == one["steps"]
    pos, pos_one = np.asarray(split["pos"]), np.asarray(one["pos"])
    np.testing.assert_allclose(pos, pos_one, rtol=0, atol=1e-12 * np.abs(pos_one).max())
    assert np.abs(pos_one[0, -1] - pos_one[1, -1]).max() > 1e-4  # the runs differ
    dx, dx_one = np.asarray(split["dx"]), np.asarray(one["dx"])
    np.testing.assert_allclose(dx, dx_one, rtol=0, atol=1e-9 * np.abs(dx_one).max())
