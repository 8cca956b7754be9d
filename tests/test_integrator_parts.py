"""The integrator's building blocks that issue 19 changed for speed: each gives the numbers of
the plain computation it replaces.

Closed-form linear systems keep the compilations small.
"""

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from threadpoolctl import threadpool_info

import octoarm.sim.simulate as simulate_module
from octoarm.model.params import square_arm
from octoarm.model.posture import straight_state
from octoarm.sim.integrators import integrate_fixed_shared, one_lapack_thread

# Grouping the copies changes only how XLA batches the same operations: rounding.
ROUNDING_RTOL = 1e-13


def _blas_threads():
    return {i["filepath"]: i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}


def test_one_lapack_thread_limits_and_restores():
    before = _blas_threads()
    assert before  # premise: jaxlib's LAPACK (SciPy's OpenBLAS) is loaded and seen
    with one_lapack_thread():
        assert set(_blas_threads().values()) == {1}
    assert _blas_threads() == before


def test_simulate_integrates_with_one_lapack_thread(monkeypatch):
    """simulate calls its compiled integrator with one BLAS thread (the N = 40 slowdown of
    issue 19: OpenBLAS's threaded LU against a loaded machine)."""
    seen = []

    class Seen(Exception):
        pass

    def spy(*args, **kwargs):  # records the BLAS threads and stops before compiling anything
        seen.append(set(_blas_threads().values()))
        raise Seen

    monkeypatch.setattr(simulate_module, "advance", spy)
    arm = square_arm(1, 0.01, clamp_base=False, gravity=0.0, c_tan=0.0, c_per=0.0)
    with pytest.raises(Seen):
        simulate_module.simulate(
            arm, straight_state(arm), np.full(4, 0.5), np.array([0.0, 1e-3]), progress=False
        )
    assert seen == [{1}]
    assert set(_blas_threads().values()) != {1} or os.cpu_count() == 1  # restored


# q'' = -k q - c q' + load on two coordinates; loads as the copies' external forces
_KC = (40.0, 2.0)


def _acc_of_load(load):
    k, c = _KC
    return lambda t, q, v: -k * q - c * v + (0.0 if load is None else load)


@functools.partial(jax.jit, static_argnums=(1,))
def _shared_run(loads, group):
    y0 = jnp.array([0.01, -0.02, 0.3, 0.1])
    return integrate_fixed_shared(_acc_of_load, y0, loads, jnp.asarray(1e-3), 10, group=group)


def test_grouped_copies_equal_one_batch():
    """Loaded copies in groups of 3 (7 copies: the last group padded) and of 16 (one group,
    clamped to the batch) against all 7 in one batch; the reference copy is unaffected."""
    loads = jnp.asarray(np.random.default_rng(1).standard_normal((7, 2)))
    ref_one, ys_one = _shared_run(loads, 7)
    for group in (3, 16):
        ref, ys = _shared_run(loads, group)
        assert ys.shape == (7, 4)
        np.testing.assert_allclose(ys, ys_one, rtol=ROUNDING_RTOL, atol=0)
        np.testing.assert_array_equal(ref, ref_one)
    # premise: the loads moved the copies apart
    assert float(jnp.min(jnp.abs(ys_one[:, 2:] - ref_one[2:]))) > 1e-5


def test_a_rejected_step_retries_with_the_same_derivatives():
    """A rejected Rodas4 step is retried from the same (t, y), so the adaptive loop evaluates
    the Jacobian once per accepted step, not once per attempt; the damped oscillator
    q'' = -w^2 q - 2 zeta w q' still ends on its closed form."""
    from octoarm.sim.integrators import StepControl, integrate_adaptive

    w, zeta = 40.0, 0.1  # rad/s, 1
    evaluations = []

    def acc(t, q, v):
        return -w**2 * q - 2.0 * zeta * w * v

    def jac_fn(t, q, v):
        jax.debug.callback(lambda: evaluations.append(1))
        return jnp.array([[-w**2, -2.0 * zeta * w]])

    targets = jnp.array([0.05, 0.2, 0.5])  # s
    ys, _, stats = integrate_adaptive(acc, 0.0, jnp.array([1.0, 0.0]), targets,
                                      jnp.asarray(0.3), StepControl(rtol=1e-8, atol=1e-12),
                                      jac_fn=jac_fn)
    jax.effects_barrier()
    assert int(stats.status) == 0
    assert int(stats.n_rejected) >= 3  # premise: a first step of 0.3 s is rejected repeatedly
    assert len(evaluations) == int(stats.n_accepted)
    wd = w * np.sqrt(1.0 - zeta**2)
    t = np.asarray(targets)
    exact = np.exp(-zeta * w * t) * (np.cos(wd * t) + zeta * w / wd * np.sin(wd * t))
    np.testing.assert_allclose(np.asarray(ys)[:, 0], exact, rtol=0, atol=1e-6)

