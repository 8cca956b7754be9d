"""Arm options a user matching another implementation needs (issue 14): their physics.

Per-node mass and per-muscle cross-section overrides, per-group muscle
damping and the buoyancy cut-off. Each test states what the option must do to
the dynamics and checks it against a derivation or the NumPy reference. Small
arms (N = 2-3) only.
"""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model.forces import acceleration, force_breakdown
from octoarm.model.layout import n_muscles
from octoarm.model.params import square_arm, tapered_arm
from octoarm.reference import numpy_arm

# A uniform acceleration of every node is a rigid translation: the area constraint's
# right-hand side G M^-1 f = a . sum_j dA/dx_j vanishes to rounding (the gradients of a
# translation-invariant area sum to zero), so the pressure is ~eps and qdd = a to ~1e-13.
TRANSLATION_RTOL = 1e-12
# Multiplying every area by 2 is an exact float scaling (a power of two): the muscle forces
# double to the last bit, whatever order the products are taken in.
EXACT_SCALING_RTOL = 1e-15
# Same as tests/test_against_reference.py: the same equations evaluated in another order.
FORCE_RTOL = 1e-10


def _state(params, seed):
    """A perturbed, moving, activated, loaded state with the base boundary at rest."""
    rng = np.random.default_rng(seed)
    rest = np.asarray(params.rest_positions)
    pos = rest + 3e-4 * rng.standard_normal(rest.shape)
    pos[0] = rest[0]
    vel = 0.05 * rng.standard_normal(rest.shape)
    vel[0] = 0.0
    act = rng.uniform(0.0, 1.0, n_muscles(params.n_segments))
    ext = 0.01 * rng.standard_normal(rest.shape)
    return pos, vel, act, ext


# ----------------------------------------------------------------------------- node masses


def _uneven_masses(n_boundaries):
    """Distinct node masses (kg), per node: no two alike, so a mix-up shows."""
    return 1e-4 * (1.0 + np.arange(2 * n_boundaries, dtype=np.float64).reshape(n_boundaries, 2))


def test_node_mass_override_is_stored_per_node_and_per_boundary():
    per_node = _uneven_masses(3)
    arm = square_arm(2, 0.02, node_mass_kg=per_node)
    np.testing.assert_array_equal(np.asarray(arm.node_mass), per_node)
    per_boundary = np.array([1e-4, 2e-4, 3e-4])
    arm = square_arm(2, 0.02, node_mass_kg=per_boundary)
    np.testing.assert_array_equal(np.asarray(arm.node_mass), np.repeat(per_boundary[:, None], 2, 1))


def test_overridden_masses_accelerate_as_force_over_mass():
    """f_n = m_n a on every node of a free, unactivated arm at rest gives qdd_n = a exactly.

    A rigid translation keeps every area, so no pressure answers the load, and
    the muscles (at rest length, lambda = 0.8 < 1, no activation) pull with
    zero force: each node accelerates as f_n / m_n with its own overridden mass.
    With the default masses the same loads would give node-dependent accelerations.
    """
    masses = _uneven_masses(3)
    arm = square_arm(2, 0.02, node_mass_kg=masses, clamp_base=False, gravity=0.0, c_tan=0.0,
                     c_per=0.0)
    a = np.array([0.3, -1.7])  # m/s^2
    load = masses[..., None] * a
    pos = arm.rest_positions
    acc = acceleration(arm, pos, jnp.zeros_like(pos), jnp.zeros(n_muscles(2)), jnp.asarray(load))
    expected = np.broadcast_to(a, acc.shape)
    np.testing.assert_allclose(np.asarray(acc), expected, rtol=0, atol=TRANSLATION_RTOL * np.abs(a).max())
    default = square_arm(2, 0.02, clamp_base=False, gravity=0.0, c_tan=0.0, c_per=0.0)
    acc_default = acceleration(default, pos, jnp.zeros_like(pos), jnp.zeros(n_muscles(2)),
                               jnp.asarray(load))
    assert np.abs(np.asarray(acc_default) - expected).max() > 0.1 * np.abs(a).max()


def test_overridden_mass_enters_weight_and_kinetic_energy():
    """Weight -(rho_arm - rho_sea)(m/rho_arm) g per node (MODEL.md 6.1) follows the mass given."""
    masses = _uneven_masses(3)
    arm = square_arm(2, 0.02, node_mass_kg=masses)
    pos = arm.rest_positions
    fb = force_breakdown(arm, pos, jnp.zeros_like(pos), jnp.zeros(n_muscles(2)))
    expected = -(1042.0 - 1022.0) * masses / 1042.0 * 9.81
    np.testing.assert_allclose(np.asarray(fb.gravity[..., 1]), expected, rtol=1e-15)


@pytest.mark.parametrize(
    "value,message",
    [
        (np.ones(4), "node_mass_kg"),  # N+1 = 3 boundaries expected
        (np.ones((3, 3)), "node_mass_kg"),
        (np.array([1e-3, -1e-3, 1e-3]), "entry 1"),
        (np.array([[1e-3, 1e-3], [1e-3, np.nan], [1e-3, 1e-3]]), "nan"),
        (np.array([1e-3, 0.0, 1e-3]), "0.0"),
    ],
)
def test_bad_node_mass_override_names_parameter_and_value(value, message):
    with pytest.raises(ValueError, match="node_mass_kg") as err:
        square_arm(2, 0.02, node_mass_kg=value)
    assert message in str(err.value)


# ----------------------------------------------------------------------------- muscle areas


def test_doubling_every_muscle_area_doubles_the_muscle_forces():
    """F = A sigma_max (a f_a f_v + f_p) (MODEL.md 4.2) and the linear law are linear in A."""
    base = tapered_arm(3, 0.036, width_tip_m=0.008)
    doubled = tapered_arm(3, 0.036, width_tip_m=0.008,
                          muscle_area_m2=2.0 * np.asarray(base.muscle_area))
    pos, vel, act, ext = _state(base, 0)
    args = (jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(act), jnp.asarray(ext))
    one, two = force_breakdown(base, *args), force_breakdown(doubled, *args)
    for name in ("muscle_elastic", "muscle_damping"):
        np.testing.assert_allclose(np.asarray(getattr(two, name)), 2.0 * np.asarray(getattr(one, name)),
                                   rtol=EXACT_SCALING_RTOL, atol=0, err_msg=name)
    np.testing.assert_allclose(np.asarray(two.muscles.tension), 2.0 * np.asarray(one.muscles.tension),
                               rtol=EXACT_SCALING_RTOL, atol=0)
    # and only the muscles: gravity and drag are untouched
    np.testing.assert_array_equal(np.asarray(two.gravity), np.asarray(one.gravity))
    np.testing.assert_array_equal(np.asarray(two.drag), np.asarray(one.drag))


def test_one_muscle_area_changes_only_that_muscle():
    base = square_arm(2, 0.02)
    area = np.asarray(base.muscle_area).copy()
    area[4] *= 3.0  # the dorsal longitudinal muscle of segment 1 (layout.py order)
    changed = square_arm(2, 0.02, muscle_area_m2=area)
    pos, vel, act, ext = _state(base, 1)
    args = (jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(act), jnp.asarray(ext))
    t0 = np.asarray(force_breakdown(base, *args).muscles.tension)
    t1 = np.asarray(force_breakdown(changed, *args).muscles.tension)
    ratio = t1 / t0
    np.testing.assert_allclose(ratio[4], 3.0, rtol=1e-14)
    np.testing.assert_array_equal(np.delete(t1, 4), np.delete(t0, 4))


@pytest.mark.parametrize(
    "value,message",
    [
        (np.ones(6), "7"),  # 3N+1 = 7 muscles expected
        (np.full(7, -1e-6), "entry 0"),
        (np.array([1e-6] * 6 + [np.inf]), "inf"),
    ],
)
def test_bad_muscle_area_override_names_parameter_and_value(value, message):
    with pytest.raises(ValueError, match="muscle_area_m2") as err:
        square_arm(2, 0.02, muscle_area_m2=value)
    assert message in str(err.value)


def test_overrides_agree_with_the_numpy_reference_force_by_force():
    """The reference given the same node masses and muscle areas gives the same forces."""
    n = 3
    rng = np.random.default_rng(5)
    ref0 = numpy_arm.build_tapered_arm(n, length=0.036, width_tip=0.008)
    masses = np.asarray(ref0.node_mass) * rng.uniform(0.5, 2.0, ref0.node_mass.shape)
    areas = np.asarray(ref0.muscle_area) * rng.uniform(0.5, 2.0, ref0.muscle_area.shape)
    ref = dataclasses.replace(ref0, node_mass=masses, muscle_area=areas)
    params = tapered_arm(n, 0.036, width_tip_m=0.008, node_mass_kg=masses, muscle_area_m2=areas)
    pos, vel, act, ext = _state(params, 2)
    r = numpy_arm.forces(ref, pos, vel, act, ext)
    fb = force_breakdown(params, jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(act), jnp.asarray(ext))
    ours = {
        "muscle_elastic": fb.muscle_elastic,
        "muscle_damping": fb.muscle_damping,
        "gravity": fb.gravity,
        "drag": fb.drag,
        "pressure_static": fb.pressure_static + fb.pressure_external,
        "pressure_dynamic": fb.pressure_dynamic,
        "pressure_baumgarte": fb.pressure_baumgarte,
    }
    for name, value in ours.items():
        scale = max(np.abs(r[name]).max(), 1e-300)
        np.testing.assert_allclose(np.asarray(value) / scale, r[name] / scale, atol=FORCE_RTOL,
                                   err_msg=name)
    acc_ref = numpy_arm.acceleration(ref, pos, vel, act, ext)
    acc = acceleration(params, jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(act), jnp.asarray(ext))
    scale = np.abs(acc_ref).max()
    np.testing.assert_allclose(np.asarray(acc) / scale, acc_ref / scale, atol=FORCE_RTOL)


# ----------------------------------------------------------------------------- damping per group

#: (ventral longitudinal, dorsal longitudinal, transverse) coefficients, all distinct
GROUP_C_VISC = (0.7, 2.0, 5.0)
GROUP_LINEAR_DAMPING = (3.0, 9.0, 20.0)  # N s/m^2


def _group_of_each_muscle(n):
    return np.concatenate([np.zeros(n, int), np.ones(n, int), np.full(n + 1, 2)])


def _damping_tension(law, n=3, seed=3):
    arm = tapered_arm(n, 0.036, width_tip_m=0.008, muscle_law=law)
    pos, vel, act, ext = _state(arm, seed)
    fb = force_breakdown(arm, jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(act), jnp.asarray(ext))
    return fb


def test_hill_damping_of_each_group_scales_with_its_own_c_visc():
    """Damping tension c_visc sigma_max A v* (MODEL.md 4.7) per muscle, with the group's own c.

    With f_v = 1 the damping tension is that term alone, so group g's tension
    is c_g times the tension at c = 1, and the other groups' coefficients do
    not enter it. The f_v part (velocity_dependent) adds the same amount at
    every c, so differences against c = 0 isolate the c_visc term.
    """
    from octoarm.model.muscle import HillMuscleLaw

    groups = _group_of_each_muscle(3)
    c = np.asarray(GROUP_C_VISC)
    for fv in (False, True):
        unit = np.asarray(_damping_tension(HillMuscleLaw(c_visc=1.0, velocity_dependent=fv))
                          .muscles.tension_damping)
        zero = np.asarray(_damping_tension(HillMuscleLaw(c_visc=0.0, velocity_dependent=fv))
                          .muscles.tension_damping)
        grouped = np.asarray(_damping_tension(HillMuscleLaw(c_visc=c, velocity_dependent=fv))
                             .muscles.tension_damping)
        np.testing.assert_allclose(grouped - zero, c[groups] * (unit - zero), rtol=1e-12,
                                   atol=1e-14 * np.abs(unit).max())
        # every muscle but the base transverse one (its two nodes at rest) is damped: the check bites
        moving = np.abs(unit - zero) > 0
        assert moving.sum() == moving.size - 1 and not moving[6]
        # one group's coefficient changed alone changes that group only
        for g in range(3):
            only = np.where(np.arange(3) == g, c, 0.0)
            t = np.asarray(_damping_tension(HillMuscleLaw(c_visc=only, velocity_dependent=fv))
                           .muscles.tension_damping)
            np.testing.assert_array_equal(t[groups != g], zero[groups != g])


def test_linear_law_damping_of_each_group_scales_with_its_own_coefficient():
    """F = (A / l_r)[(T_p + a T_a)(l - l_0) + alpha_0 dl/dt] (MODEL.md 4.6), alpha_0 per group.

    Where the total stays above the clip at 0, the damping tension is
    (A / l_r) alpha_0 dl/dt: linear in the group's own alpha_0.
    """
    from octoarm.model.muscle import LinearMuscleLaw

    groups = _group_of_each_muscle(3)
    c = np.asarray(GROUP_LINEAR_DAMPING)
    unit = _damping_tension(LinearMuscleLaw(damping_coefficient=1.0)).muscles
    grouped = _damping_tension(LinearMuscleLaw(damping_coefficient=c)).muscles
    static = np.asarray(grouped.tension_static)
    assert np.all(static > 2 * np.abs(np.asarray(grouped.tension_damping)))  # no clipping
    # the law returns damping = clip(elastic + damping) - elastic: exact up to a few ulps of
    # the elastic tension, hence the absolute tolerance on that scale
    np.testing.assert_allclose(np.asarray(grouped.tension_damping),
                               c[groups] * np.asarray(unit.tension_damping), rtol=1e-12,
                               atol=1e-14 * static.max())


@pytest.mark.parametrize("law_name", ["hill", "linear"])
def test_static_force_does_not_depend_on_any_damping_coefficient(law_name):
    """ForceBreakdown.static() (STIFFNESS.md 1) excludes every damping term, of every group."""
    from octoarm.model.muscle import HillMuscleLaw, LinearMuscleLaw

    def law(c):
        return HillMuscleLaw(c_visc=c) if law_name == "hill" else LinearMuscleLaw(damping_coefficient=c)

    ref = _damping_tension(law(np.zeros(3)))
    for c in (np.array([1.0, 0.0, 0.0]), np.array([0.0, 4.0, 0.0]), np.array([0.0, 0.0, 9.0]),
              np.array(GROUP_C_VISC)):
        fb = _damping_tension(law(c))
        for definition in (True, False):
            np.testing.assert_allclose(np.asarray(fb.static(definition)),
                                       np.asarray(ref.static(definition)), rtol=0,
                                       atol=1e-15 * float(np.abs(np.asarray(ref.static(definition))).max()))
        assert np.abs(np.asarray(fb.muscle_damping - ref.muscle_damping)).max() > 0


def test_scalar_damping_equals_the_same_value_for_every_group():
    """The scalar form (the default) is the per-group form with three equal entries."""
    from octoarm.model.muscle import HillMuscleLaw, LinearMuscleLaw

    assert HillMuscleLaw().c_visc.shape == () and LinearMuscleLaw().damping_coefficient.shape == ()
    for scalar, grouped in ((HillMuscleLaw(c_visc=0.3), HillMuscleLaw(c_visc=np.full(3, 0.3))),
                            (LinearMuscleLaw(), LinearMuscleLaw(damping_coefficient=np.full(3, 9.0)))):
        a = _damping_tension(scalar).muscles
        b = _damping_tension(grouped).muscles
        np.testing.assert_allclose(np.asarray(b.tension_damping), np.asarray(a.tension_damping),
                                   rtol=1e-15, atol=0)


@pytest.mark.parametrize(
    "kwargs,message",
    [
        ({"c_visc": np.ones(2)}, "c_visc"),
        ({"c_visc": np.array([0.1, -0.1, 0.1])}, "-0.1"),
        ({"c_visc": np.array([0.1, np.nan, 0.1])}, "nan"),
    ],
)
def test_bad_group_damping_names_field_and_value(kwargs, message):
    from octoarm.model.muscle import HillMuscleLaw, LinearMuscleLaw

    with pytest.raises(ValueError, match="c_visc") as err:
        HillMuscleLaw(**kwargs)
    assert message in str(err.value)
    with pytest.raises(ValueError, match="damping_coefficient"):
        LinearMuscleLaw(damping_coefficient=kwargs["c_visc"])


# ----------------------------------------------------------------------------- buoyancy cut-off


def test_buoyancy_acts_only_below_the_surface():
    """[RL]: gravity is cancelled by buoyancy only below a surface level. With the surface at
    y = 0 the ventral nodes (y = -w/2) keep the net weight -(rho_arm - rho_sea)(m/rho_arm) g of
    MODEL.md 6.1; the dorsal nodes (y = +w/2) above it feel the full weight -m g."""
    from octoarm.model.forces import gravity_force

    arm = square_arm(2, 0.02, surface_height_m=0.0)
    m = np.asarray(arm.node_mass)
    f = np.asarray(gravity_force(arm, arm.rest_positions))
    g, rho_arm, rho_sea = 9.81, 1042.0, 1022.0
    np.testing.assert_allclose(f[:, 0, 1], -(rho_arm - rho_sea) * m[:, 0] / rho_arm * g, rtol=1e-15)
    np.testing.assert_allclose(f[:, 1, 1], -m[:, 1] * g, rtol=1e-15)
    np.testing.assert_array_equal(f[..., 0], 0.0)
    # the default (no surface: always submerged) is MODEL.md 6.1 everywhere, as before
    default = square_arm(2, 0.02)
    assert default.surface_height_m is None
    np.testing.assert_allclose(np.asarray(gravity_force(default, default.rest_positions))[..., 1],
                               -(rho_arm - rho_sea) * m / rho_arm * g, rtol=1e-15)
    # a surface above the whole arm is the same as none
    deep = square_arm(2, 0.02, surface_height_m=1.0)
    np.testing.assert_array_equal(np.asarray(gravity_force(deep, deep.rest_positions)),
                                  np.asarray(gravity_force(default, default.rest_positions)))


def test_buoyancy_cut_off_force_is_minus_gradient_of_its_potential():
    """U = sum m g y - rho_sea (m / rho_arm) g min(y, h): continuous, and -dU/dy is the force
    on each node away from the surface (where the force jumps, U has a kink)."""
    import jax

    from octoarm.model.forces import energies, force_breakdown

    arm = square_arm(2, 0.02, surface_height_m=0.0)
    pos = arm.rest_positions + 1e-3  # no node on the surface
    zero_act = jnp.zeros(n_muscles(2))

    def potential(p):
        return energies(arm, p, jnp.zeros_like(p), zero_act)["gravitational"]

    grad = np.asarray(jax.grad(potential)(pos))
    fb = force_breakdown(arm, pos, jnp.zeros_like(pos), zero_act)
    np.testing.assert_allclose(-grad, np.asarray(fb.gravity), rtol=1e-14, atol=0)
    # continuity across the surface: U moved by dy through it changes by O(dy)
    dy = 1e-9
    below = pos.at[0, 1, 1].set(-dy)
    above = pos.at[0, 1, 1].set(dy)
    jump = float(potential(above) - potential(below))
    assert abs(jump) <= 2 * dy * float(arm.node_mass[0, 1]) * 9.81 * 1.001


@pytest.mark.parametrize("value", [float("nan"), float("inf"), "sea"])
def test_bad_surface_height_names_the_parameter(value):
    with pytest.raises(ValueError, match="surface_height_m"):
        square_arm(2, 0.02, surface_height_m=value)
