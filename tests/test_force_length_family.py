"""The force-length family that contains MODEL.md 4.5's placeholder (issue 16).

f_a(lambda) = max(0, 1 - |(lambda - 1)/w|^p), w = 1 - zero_low below lambda = 1 and
zero_high - 1 above; f_p is the placeholder's exponential scaled by the upper width. At
zero_low = 0.4, zero_high = 1.6, p = 2 it is the placeholder, bit for bit: the curves, their
derivatives and a simulation of the arm. Elsewhere it is checked against its closed forms
(value, slope, curvature), its zeros, continuity and monotonicity, and against the
configuration keys that set it.
"""

import tomllib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.io.config import ConfigError, build_control, build_muscle_law, build_run, parse_config
from octoarm.io.netcdf import config_to_toml
from octoarm.io.trajectory import trajectory_to_dataset
from octoarm.model.muscle import HillMuscleLaw, PlaceholderCurves, PlaceholderFamilyCurves
from octoarm.sim.simulate import simulate
from tiny import TINY_REACH_TOML

# a dense grid through both zeros, lambda = 1 and the passive onset, with the exact points
# 0.4, 1 and 1.6 and their float neighbours (where a where() or max() could switch branch)
_SPECIAL = np.array([0.4, 1.0, 1.6])
LAMBDA = np.unique(np.concatenate([
    np.linspace(0.0, 2.2, 4001), _SPECIAL, np.nextafter(_SPECIAL, 0.0),
    np.nextafter(_SPECIAL, 3.0)]))


def _curves_and_derivatives(curves):
    """f_a, f_p and their first and second derivatives over LAMBDA (autodiff, jitted)."""

    @jax.jit
    def evaluate(lam):
        out = []
        for f in (curves.active, curves.passive):
            d1 = jax.grad(f)
            d2 = jax.grad(d1)
            out += [f(lam), jax.vmap(d1)(lam), jax.vmap(d2)(lam)]
        return out

    return [np.asarray(a) for a in evaluate(jnp.asarray(LAMBDA))]


# built in the test, not at collection (no JAX arrays at import)
DEFAULT_FAMILIES = {
    "defaults": lambda: PlaceholderFamilyCurves(),
    "from_zeros": lambda: PlaceholderFamilyCurves.from_zeros(zero_low=0.4, zero_high=1.6,
                                                             exponent=2.0),
    "integer_exponent": lambda: PlaceholderFamilyCurves.from_zeros(zero_low=0.4, zero_high=1.6,
                                                                   exponent=2),
}


@pytest.mark.parametrize("which", list(DEFAULT_FAMILIES))
def test_family_at_its_defaults_is_the_placeholder_bit_for_bit(which):
    """The same arithmetic: 1 - 0.4 and the decimal 1.6's distance to 1 are both the float
    0.6 (1.6 - 1 in binary would be 0.6000000000000001), and p = 2 is the integer power."""
    family = DEFAULT_FAMILIES[which]()
    expected = _curves_and_derivatives(PlaceholderCurves())
    got = _curves_and_derivatives(family)
    names = ["f_a", "f_a'", "f_a''", "f_p", "f_p'", "f_p''"]
    for name, e, g in zip(names, expected, got):
        assert np.array_equal(e, g), (name, np.flatnonzero(e != g)[:5])
    assert family.name == PlaceholderCurves().name == "placeholder"


def test_default_family_tension_rounds_as_the_placeholder_in_a_compiled_law():
    """In HillMuscleLaw.tension, lambda = l / l_m is computed in the same fused kernel (XLA
    multiplies by 1/l_m, LLVM may fuse it with lambda - 1): the family must round as the
    placeholder there too, not only on its own."""
    rng = np.random.default_rng(0)
    lm = jnp.asarray(rng.uniform(0.01, 0.02, 10))
    length = jnp.asarray(rng.uniform(0.3, 1.8, (64, 10))) * lm
    velocity = jnp.asarray(rng.normal(0.0, 0.05, (64, 10)))
    act = jnp.asarray(rng.uniform(0.0, 1.0, (64, 10)))
    area = jnp.asarray(rng.uniform(1e-5, 1e-4, 10))

    @eqx.filter_jit
    def tension(law):
        return jax.vmap(lambda l, v, a: law.tension(l, v, a, area, lm, 0.8 * lm))(
            length, velocity, act)

    expected = tension(HillMuscleLaw(curves=PlaceholderCurves()))
    got = tension(HillMuscleLaw(curves=PlaceholderFamilyCurves()))
    for e, g in zip(expected, got):
        assert np.array_equal(np.asarray(e), np.asarray(g))


@pytest.fixture(scope="module")
def tiny_runs():
    """The tiny reach for 0.02 s with the placeholder (the default configuration) and with the
    family at its defaults (the three keys written out)."""
    base = tomllib.loads(TINY_REACH_TOML)
    base["simulation"] = {"duration_s": 0.02, "output_dt_s": 0.01}
    family = {**base, "muscle": {"active_zero_low": 0.4, "active_zero_high": 1.6,
                                 "active_exponent": 2.0}}
    runs = []
    for data in (base, family):
        cfg = parse_config(data)
        params, state0, schedule, times = build_run(cfg)
        traj = simulate(params, state0, schedule, times, control=build_control(cfg, params),
                        progress=False)
        runs.append((cfg, params, traj))
    return runs


#: The two runs are two compiled programs (the curves are other classes), whose fusions LLVM
#: may round differently on another CPU: bit for bit on the machine the family was written on,
#: up to 4e-14 of each quantity's scale on an AMD EPYC with AVX-512 (2026-12-25). The curves
#: and the compiled tension, compared with ``==`` above, are where "the same arithmetic" lives.
RUN_ROUNDING = 1e-12


def test_tiny_arm_run_with_the_default_family_is_the_placeholder_run(tiny_runs):
    """The same steps and the same run to rounding (:data:`RUN_ROUNDING` of each quantity's
    scale: the largest force for every force, 1 for the dimensionless area error)."""
    (_, params_p, traj_p), (cfg_f, params_f, traj_f) = tiny_runs
    assert isinstance(params_p.muscle_law.curves, PlaceholderCurves)
    assert isinstance(params_f.muscle_law.curves, PlaceholderFamilyCurves)
    paths = jax.tree_util.tree_flatten_with_path(eqx.filter(traj_p, eqx.is_array))[0]
    leaves_f = jax.tree_util.tree_leaves(eqx.filter(traj_f, eqx.is_array))
    assert len(paths) == len(leaves_f) > 10
    names = [jax.tree_util.keystr(path) for path, _ in paths]
    force_scale = max(float(np.abs(np.asarray(a)).max())
                      for name, (_, a) in zip(names, paths) if name.startswith(".forces"))
    for name, (_, a), b in zip(names, paths, leaves_f):
        a, b = np.asarray(a), np.asarray(b)
        if name.startswith(".forces"):
            scale = force_scale
        elif name == ".area_relative_error":
            scale = 1.0
        else:
            scale = float(np.abs(a).max()) or 1.0
        np.testing.assert_allclose(b, a, rtol=0, atol=RUN_ROUNDING * scale, err_msg=name)
    assert traj_p.n_accepted_steps == traj_f.n_accepted_steps > 0
    assert traj_p.n_rejected_steps == traj_f.n_rejected_steps
    # the record: both runs used the placeholder; the family's keys are in the stored config
    ds = trajectory_to_dataset(traj_f, params_f, cfg_f.to_dict())
    assert ds.attrs["force_length_curves"] == "placeholder"
    stored = parse_config(tomllib.loads(ds.attrs["config_toml"]))
    assert stored == cfg_f and stored.muscle.active_zero_low == 0.4


# ---- the family's mathematics ------------------------------------------------------------

# (zero_low, zero_high, p): the placeholder, the RL benchmark's zero at 0.1, asymmetric widths,
# odd, non-integral, flat-topped and peaked exponents
FAMILIES = [(0.4, 1.6, 2.0), (0.1, 1.6, 2.0), (0.25, 1.5, 3.0), (0.4, 1.8, 2.5),
            (0.3, 1.6, 1.5), (0.4, 1.6, 8.0), (0.1, 1.4, 4.0)]
# closed-form values, slopes and curvatures against the jitted curves and autodiff: a few
# float64 roundings of O(1) numbers (|u|^p by pow for non-integral p: ~1 ulp of log and exp)
CLOSED_FORM_RTOL = 1e-13
# f_a at its zeros: (z - 1)/w is 1 to within one rounding of z and one of w, so f_a(z) is
# 0 or a few eps (p eps for the power)
AT_ZERO_ATOL = 1e-14


def _closed_form(lam, zl, zh, p):
    """f_a, f_a', f_a'' of the family in NumPy, inside (zl, zh) and away from lambda = 1."""
    w = np.where(lam < 1.0, 1.0 - zl, zh - 1.0)
    u = (lam - 1.0) / w
    f = 1.0 - np.abs(u) ** p
    d1 = -p * np.sign(u) * np.abs(u) ** (p - 1.0) / w
    d2 = -p * (p - 1.0) * np.abs(u) ** (p - 2.0) / w**2
    return f, d1, d2


@pytest.mark.parametrize("zl,zh,p", FAMILIES)
def test_family_against_its_closed_forms(zl, zh, p):
    curves = PlaceholderFamilyCurves.from_zeros(zero_low=zl, zero_high=zh, exponent=p)
    assert float(curves.active(jnp.asarray(1.0))) == 1.0  # sigma_max at l_m (MODEL.md 4.2)
    for z in (zl, zh):
        assert 0.0 <= float(curves.active(jnp.asarray(z))) <= AT_ZERO_ATOL, z
    beyond = jnp.asarray(np.concatenate([np.linspace(0.0, zl, 50)[:-1],
                                         np.linspace(zh, 3.0, 50)[1:]]))
    assert np.all(np.asarray(curves.active(beyond)) == 0.0)  # nothing below or above the zeros

    # inside, away from lambda = 1 (where p < 2 has an infinite curvature)
    inside = np.concatenate([np.linspace(zl, 1.0, 400)[1:-5], np.linspace(1.0, zh, 400)[5:-1]])
    f, d1, d2 = _curves_and_derivatives_at(curves, inside)
    ef, ed1, ed2 = _closed_form(inside, zl, zh, p)
    np.testing.assert_allclose(f, ef, rtol=CLOSED_FORM_RTOL, atol=CLOSED_FORM_RTOL)
    np.testing.assert_allclose(d1, ed1, rtol=CLOSED_FORM_RTOL)
    np.testing.assert_allclose(d2, ed2, rtol=CLOSED_FORM_RTOL)

    # monotone: rising from the lower zero to 1, falling from 1 to the upper zero; strictly
    # where 1 - f_a is resolved (for p = 8, |u|^8 < eps near lambda = 1 and f_a rounds to 1)
    below = np.asarray(curves.active(jnp.linspace(zl, 1.0, 2001)))
    above = np.asarray(curves.active(jnp.linspace(1.0, zh, 2001)))
    assert np.all(np.diff(below) >= 0) and np.all(np.diff(above) <= 0)
    resolved_below, resolved_above = below[1:] < 1 - 1e-12, above[:-1] < 1 - 1e-12
    assert np.all(np.diff(below)[resolved_below] > 0)
    assert np.all(np.diff(above)[resolved_above] < 0)
    # continuous: no step between neighbouring points of a fine grid larger than the largest
    # slope times the spacing (the slope's bound: p / w at the zeros, for p >= 1)
    grid = np.linspace(0.0, 2.2, 22001)
    values = np.asarray(curves.active(jnp.asarray(grid)))
    max_slope = p / min(1.0 - zl, zh - 1.0)
    assert np.max(np.abs(np.diff(values))) <= max_slope * (grid[1] - grid[0]) * (1 + 1e-9)


def _curves_and_derivatives_at(curves, lam):
    d1 = jax.vmap(jax.grad(curves.active))
    d2 = jax.vmap(jax.grad(jax.grad(curves.active)))
    lam = jnp.asarray(lam)
    return np.asarray(curves.active(lam)), np.asarray(d1(lam)), np.asarray(d2(lam))


@pytest.mark.parametrize("zl,zh", [(0.4, 1.6), (0.1, 1.6), (0.25, 1.5)])
def test_parabola_curvature_at_the_optimum(zl, zh):
    """p = 2: f_a''(1) = -2/w^2 on each side of lambda = 1, with its own width; the slope is 0."""
    curves = PlaceholderFamilyCurves.from_zeros(zero_low=zl, zero_high=zh, exponent=2.0)
    d1 = jax.grad(curves.active)
    d2 = jax.grad(d1)
    one = jnp.asarray(1.0)
    assert float(d1(one)) == 0.0
    below = jnp.nextafter(one, jnp.asarray(0.0))
    np.testing.assert_allclose(float(d2(below)), -2.0 / (1.0 - zl) ** 2, rtol=CLOSED_FORM_RTOL)
    np.testing.assert_allclose(float(d2(one)), -2.0 / (zh - 1.0) ** 2, rtol=CLOSED_FORM_RTOL)


@pytest.mark.parametrize("p", [2.5, 3.0, 4.0, 8.0])
def test_flatter_and_more_peaked_tops(p):
    """p > 2: flatter top (f_a above the parabola inside the zeros, zero curvature at 1);
    p < 2: more peaked (below it)."""
    lam = jnp.linspace(0.45, 1.55, 221)
    lam = lam[jnp.abs(lam - 1.0) > 1e-9]
    parabola = np.asarray(PlaceholderCurves().active(lam))
    flat = np.asarray(PlaceholderFamilyCurves(exponent=p).active(lam))
    peaked = np.asarray(PlaceholderFamilyCurves(exponent=1.5).active(lam))
    assert np.all(flat > parabola) and np.all(peaked < parabola)
    curvature = jax.grad(jax.grad(PlaceholderFamilyCurves(exponent=p).active))
    assert float(curvature(jnp.asarray(1.0))) == 0.0


def test_passive_curve_is_scaled_by_the_upper_width():
    """f_p(lambda) = (exp(4 (lambda - 1)/w) - 1)/(e^4 - 1) above 1, w = zero_high - 1:
    f_p = 0 up to lambda = 1, 1 at the upper zero; the lower zero and p do not enter."""
    curves = PlaceholderFamilyCurves.from_zeros(zero_low=0.1, zero_high=1.4, exponent=3.0)
    lam = np.linspace(1.0, 1.6, 61)
    expected = np.expm1(4.0 * (lam - 1.0) / 0.4) / np.expm1(4.0)
    np.testing.assert_allclose(np.asarray(curves.passive(jnp.asarray(lam))), expected,
                               rtol=CLOSED_FORM_RTOL, atol=1e-16)
    np.testing.assert_allclose(float(curves.passive(jnp.asarray(1.4))), 1.0, rtol=1e-14)
    assert np.all(np.asarray(curves.passive(jnp.linspace(0.0, 1.0, 50))) == 0.0)
    other = PlaceholderFamilyCurves.from_zeros(zero_low=0.4, zero_high=1.4, exponent=2.0)
    assert np.array_equal(np.asarray(curves.passive(jnp.asarray(lam))),
                          np.asarray(other.passive(jnp.asarray(lam))))


def test_family_zeros_are_array_leaves_and_vmap():
    """A sweep over the zeros needs no recompilation: they are float64 leaves, and a batch of
    families evaluates as each one does."""
    fams = [PlaceholderFamilyCurves.from_zeros(zero_low=z, zero_high=1.6) for z in (0.1, 0.4)]
    leaves = jax.tree_util.tree_leaves(fams[0])
    assert all(isinstance(a, jax.Array) and a.dtype == jnp.float64 for a in leaves)
    assert jax.tree_util.tree_structure(fams[0]) == jax.tree_util.tree_structure(fams[1])
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *fams)
    lam = jnp.linspace(0.0, 2.0, 41)
    both = jax.vmap(lambda c: c.active(lam))(stacked)
    for i, fam in enumerate(fams):
        assert np.array_equal(np.asarray(both[i]), np.asarray(fam.active(lam)))


def test_family_names_tell_non_default_curves_apart():
    names = {PlaceholderFamilyCurves.from_zeros(zero_low=zl, zero_high=zh, exponent=p).name
             for zl, zh, p in FAMILIES}
    assert len(names) == len(FAMILIES)
    assert "placeholder" in names
    name = PlaceholderFamilyCurves.from_zeros(zero_low=0.1, zero_high=1.6, exponent=2.0).name
    assert name != "placeholder" and "zero_low=0.1" in name and "zero_high=1.6" in name
    assert PlaceholderFamilyCurves(passive_shape=5.0).name != "placeholder"
    curves = PlaceholderFamilyCurves.from_zeros(zero_low=0.1, zero_high=1.6, exponent=2.0)
    assert curves.zero_low == pytest.approx(0.1, abs=1e-15) and curves.zero_high == 1.6


@pytest.mark.parametrize("kwargs,culprit", [
    ({"zero_low": 0.0}, "zero_low"), ({"zero_low": 1.0}, "zero_low"),
    ({"zero_low": float("nan")}, "zero_low"), ({"zero_high": 1.0}, "zero_high"),
    ({"zero_high": float("inf")}, "zero_high"), ({"exponent": 1.0}, "exponent"),
    ({"exponent": 9.0}, "exponent"), ({"exponent": float("nan")}, "exponent"),
])
def test_family_refuses_bad_parameters(kwargs, culprit):
    with pytest.raises(ValueError, match=culprit):
        PlaceholderFamilyCurves.from_zeros(**kwargs)


# ---- configuration -------------------------------------------------------------------------


def test_config_keys_build_the_family_and_round_trip():
    data = tomllib.loads(TINY_REACH_TOML)
    data["muscle"] = {"active_zero_low": 0.1, "active_zero_high": 1.5, "active_exponent": 3.0}
    cfg = parse_config(data)
    curves = build_muscle_law(cfg.muscle).curves
    assert isinstance(curves, PlaceholderFamilyCurves)
    assert float(curves.width_below) == 0.9 and float(curves.width_above) == 0.5
    assert curves.exponent == 3.0 and curves.name != "placeholder"
    again = parse_config(tomllib.loads(config_to_toml(cfg.to_dict())))
    assert again == cfg and again.muscle.active_zero_low == 0.1
    assert again.muscle.active_exponent == 3.0
    # one key set: the others take the placeholder's values
    one = parse_config(tomllib.loads(TINY_REACH_TOML)).replace({"muscle.active_zero_low": 0.1})
    curves = build_muscle_law(one.muscle).curves
    assert float(curves.width_below) == 0.9 and float(curves.width_above) == 0.6
    assert curves.exponent == 2.0
    # none set: the placeholder itself, as before (same identity of every stored result)
    plain = parse_config(tomllib.loads(TINY_REACH_TOML))
    assert isinstance(build_muscle_law(plain.muscle).curves, PlaceholderCurves)
    assert "active_zero_low" not in plain.to_dict()["muscle"]


@pytest.mark.parametrize("muscle,culprit", [
    ({"active_zero_low": 1.2}, "muscle.active_zero_low"),
    ({"active_zero_low": 0.0}, "muscle.active_zero_low"),
    ({"active_zero_high": 0.9}, "muscle.active_zero_high"),
    ({"active_exponent": 10.0}, "muscle.active_exponent"),
    ({"active_exponent": 1.0}, "muscle.active_exponent"),
    ({"active_exponent": "2"}, "muscle.active_exponent"),
    ({"law": "linear", "active_zero_low": 0.1}, "muscle.active_zero_low"),
    ({"active_exponent": 3.0, "curves": {"active_lambda": [0.5, 1.0, 1.5],
                                         "active_value": [0.0, 1.0, 0.0],
                                         "passive_lambda": [1.0, 1.5],
                                         "passive_value": [0.0, 1.0]}},
     "muscle.active_exponent"),
])
def test_config_refuses_bad_family_keys(muscle, culprit):
    with pytest.raises(ConfigError, match=culprit) as err:
        parse_config({"muscle": muscle})
    assert len(str(err.value).splitlines()) == 1
