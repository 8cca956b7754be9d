"""``simulate(params, state0, schedule, times) -> Trajectory`` (MODEL.md 8, 10).

The arm's first-order system y = (q, qd), y' = (qd, M^-1 (f + G^T p)), is
integrated by the stiff Rodas4 method of :mod:`octoarm.sim.integrators`
with adaptive steps, landing exactly on every requested output time. The
run proceeds in chunks of output times, each one call of a single compiled
function (compiled once per arm size and schedule type, reused across chunks
and runs; the travelling wave and the constant schedules are integrated in
one common form, :meth:`~octoarm.sim.schedules.ActivationSchedule.kernel_form`,
and share one compilation); a progress bar appears on runs longer than a few
seconds.

A run that fails (step size collapsing, too many steps, a non-finite state)
raises :class:`SimulationUnstable` naming the time and the segment; nothing
non-finite is ever returned.
"""

from __future__ import annotations

import time as _time
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from octoarm.progress import ProgressBar
from octoarm.runtime import kernel, require_x64
from octoarm.batching import apply_in_chunks, as_jax, stack, take, time_sharding
from octoarm.model import geometry
from octoarm.model.forces import ForceBreakdown, acceleration, energies, force_breakdown
from octoarm.model.jacobian import acceleration_jacobian
from octoarm.model.params import ArmParams
from octoarm.model.posture import ArmState
from octoarm.sim.integrators import (
    STATUS_MAX_STEPS,
    STATUS_NONFINITE,
    STATUS_OK,
    STATUS_STEP_UNDERFLOW,
    StepControl,
    integrate_adaptive,
    one_lapack_thread,
)
from octoarm.sim.schedules import ActivationSchedule, as_schedule, check_activations

POSITION_ATOL_M = 1e-9  # MODEL.md 8 [REC]
VELOCITY_ATOL_M_S = 1e-7  # MODEL.md 8 [REC]


class SimulationUnstable(RuntimeError):
    """The integration failed; the message names the time (s) and the segment."""

    def __init__(self, message: str, time_s: float, segment: int):
        super().__init__(message)
        self.time_s = time_s
        self.segment = segment


def arm_acceleration_fn(params: ArmParams, schedule: ActivationSchedule, external=None):
    """acc(t, q, v) of the arm for flattened node positions q (m) and velocities v (m/s)."""
    shape = params.rest_positions.shape

    def acc(t, q, v):
        a = acceleration(params, q.reshape(shape), v.reshape(shape), schedule(t), external)
        return a.ravel()

    return acc


def arm_jacobian_fn(params: ArmParams, schedule: ActivationSchedule, external=None):
    """d acc / d(q, v) of the arm, (n, 2n), by the structured exact Jacobian (octoarm.model.jacobian)."""
    shape = params.rest_positions.shape

    def jac(t, q, v):
        return acceleration_jacobian(params, q.reshape(shape), v.reshape(shape), schedule(t), external)

    return jac


def default_control(params: ArmParams, rtol: float = 1e-6, **kwargs) -> StepControl:
    """Step control with MODEL.md 8's per-state absolute tolerances (1e-9 m, 1e-7 m/s)."""
    n = params.rest_positions.size
    atol = jnp.concatenate([jnp.full(n, POSITION_ATOL_M), jnp.full(n, VELOCITY_ATOL_M_S)])
    return StepControl(rtol=rtol, atol=atol, **kwargs)


def _advance(params: ArmParams, schedule, external, t0, y0, targets, h0, control: StepControl,
             reuse_on_retry: bool = True):
    acc = arm_acceleration_fn(params, schedule, external)
    jac = arm_jacobian_fn(params, schedule, external)
    return integrate_adaptive(acc, t0, y0, targets, h0, control, jac,
                              reuse_on_retry=reuse_on_retry)


#: Integrate one chunk of output times: pure, ``jit``- and ``vmap``-able (see integrate_adaptive).
advance = kernel(_advance)


def _advance_each(params: ArmParams, schedule, external, t0, y0, targets, h0,
                  control: StepControl):
    """:func:`advance` of B runs one after another (``lax.map``): each run is :func:`advance`'s
    own adaptive loop, with its own steps, its Jacobian kept on a rejected step's retry, and no
    wait for the other runs.

    Not a ``vmap`` of the loop: on XLA CPU a lockstep batch buys nothing per run (the runs'
    arrays are laid out runs-first and every part of a step costs per run what one run costs
    alone, ``benchmarks/profile_batch.py``), while its selects and its 19 MB of batched
    Jacobians (N = 20, 170 runs) cost more. 340 reaches for 10 ms ran 1.5-2.5x faster this way
    (median 1.77x, ``bench_simulate.py``'s batched measurement, in turns).
    """
    def one(run):
        p, s, t, y, tg, h, c = run
        return _advance(p, s, external, t, y, tg, h, c)

    return jax.lax.map(one, (params, schedule, t0, y0, targets, h0, control))


@kernel
def advance_batch(params: ArmParams, schedule, external, t0, y0, targets, h0,
                  control: StepControl):
    """:func:`advance` of B runs at once: every argument but ``external`` has a leading axis B.

    The runs are integrated one after another in one compiled call (:func:`_advance_each`),
    each with its own adaptive steps; the results equal :func:`advance`'s run by run.
    """
    return _advance_each(params, schedule, external, t0, y0, targets, h0, control)


@kernel
def advance_batch_split(params: ArmParams, schedule, external, t0, y0, targets, h0,
                        control: StepControl):
    """:func:`advance_batch` with the B runs split over the CPU devices, B a multiple of their
    number (:func:`octoarm.batching.time_sharding`).

    Each device integrates its share of the runs one after another (``shard_map``, no exchange
    between the devices), one device per core. Every factorisation and solve is of one matrix,
    one LAPACK call each: jaxlib's batched LAPACK kernels deadlock when two devices call them
    at once (:func:`octoarm.sim.integrators.lu_factor_each`). Same numbers as
    :func:`advance_batch` to rounding.
    """
    from jax.sharding import PartitionSpec

    mesh = time_sharding().mesh
    runs = PartitionSpec(mesh.axis_names[0])

    # check_vma off: the loops' carries start replicated (zeros) and become per-device
    return jax.shard_map(_advance_each, mesh=mesh,
                         in_specs=(runs, runs, PartitionSpec(), runs, runs, runs, runs, runs),
                         out_specs=runs, check_vma=False)(
        params, schedule, external, t0, y0, targets, h0, control)


class Trajectory(eqx.Module):
    """A simulated run sampled at the output times.

    Shapes: T output times, N segments, M = 3N+1 muscles.
    """

    times: Float[Array, " T"]  # s
    positions: Float[Array, "T N+1 2 2"]  # m
    velocities: Float[Array, "T N+1 2 2"]  # m/s
    activations: Float[Array, "T M"]  # 1
    forces: ForceBreakdown  # every field with a leading T axis
    areas: Float[Array, "T N"]  # m^2
    area_relative_error: Float[Array, "T N"]  # (A - A0)/A0
    energy_kinetic: Float[Array, " T"]  # J
    energy_elastic: Float[Array, " T"]  # J (muscle elastic, reference lambda = 1)
    energy_gravitational: Float[Array, " T"]  # J
    n_accepted_steps: int
    n_rejected_steps: int
    wall_time_s: float

    def state_at(self, index: int) -> ArmState:
        """Full state at output index ``index`` (to restart from, e.g. for probes)."""
        return ArmState(self.positions[index], self.velocities[index])

    @property
    def max_area_error(self) -> float:
        """Worst absolute relative area error over all segments and saved times."""
        return float(jnp.max(jnp.abs(self.area_relative_error)))


#: Saved times per compiled call of :func:`diagnostics` in :func:`simulate` (the last call padded):
#: one compilation serves every number of output times.
DIAGNOSTICS_CHUNK = 64


@kernel(few_times=True)  # once per simulate call
def diagnostics(params: ArmParams, external, activations, positions, velocities):
    """Forces, areas and energies at saved states and their activations (vectorised over time).

    The activations are an argument, not the schedule, so that one
    compilation serves every kind of schedule.
    """

    def one(a, pos, vel):
        fb = force_breakdown(params, pos, vel, a, external)
        area = geometry.segment_areas(pos)
        en = energies(params, pos, vel, a)
        return fb, area, en

    return jax.vmap(one)(activations, positions, velocities)


@kernel
def _activations(schedule: ActivationSchedule, times):
    """The schedule at every output time, (T, 3N+1): compiled once per schedule type and length.

    (A fresh ``jax.jit`` of the schedule compiled it again on every ``simulate`` call.)
    """
    return jax.vmap(schedule)(times)


def _failure(status: int, t_fail: float, worst: int, params: ArmParams) -> SimulationUnstable:
    per_half = params.rest_positions.size
    boundary = (worst % per_half) // 4
    # a node at boundary b belongs to segments b-1 and b (only one at the base and the tip)
    segments = [k for k in (boundary - 1, boundary) if 0 <= k < params.n_segments]
    reason = {
        STATUS_STEP_UNDERFLOW: "the step size fell below its minimum",
        STATUS_MAX_STEPS: "the step budget ran out",
        STATUS_NONFINITE: "the state became non-finite",
    }.get(status, f"status {status}")
    names = " and ".join(str(k) for k in segments)
    return SimulationUnstable(
        f"simulation unstable at t = {t_fail:.6g} s: {reason}; the largest error is at "
        f"boundary {boundary} (segment{'s' if len(segments) > 1 else ''} {names})",
        t_fail,
        segments[-1],
    )


def simulate(
    params: ArmParams,
    state0: ArmState,
    schedule,
    times_s,
    *,
    external=None,
    control: StepControl | None = None,
    chunk: int = 25,
    progress: bool = True,
) -> Trajectory:
    """Simulate the arm from ``state0`` and sample it at ``times_s`` (s, increasing, first = start).

    ``schedule``: an :class:`ActivationSchedule`, a constant (3N+1,) vector
    or a JAX-traceable callable. ``external``: optional constant nodal forces
    (N+1, 2, 2) in N. ``control``: step control (default rtol 1e-6 with
    MODEL.md 8 tolerances). Raises :class:`SimulationUnstable` on failure and
    ``ActivationError`` when the schedule leaves [0, 1] at an output time.
    """
    require_x64("simulate")
    schedule, times, y0, acts, control = _prepared(params, state0, schedule, times_s, control)
    kernel_schedule = schedule.kernel_form()  # the wave and constant schedules share one compilation

    start = _time.perf_counter()
    targets = times[1:]
    n_chunks = -(-targets.size // chunk) if targets.size else 0
    ys = [y0[None, :]]
    t = times[0]
    y = as_jax(y0)
    # strongly typed float64 from the start, so every chunk reuses one compilation
    h = jnp.asarray(control.h_initial, dtype=jnp.float64)
    n_acc = n_rej = 0
    bar = _bar(float(times[-1] - times[0]), progress)
    try:
        with one_lapack_thread():  # see one_lapack_thread: N >= 24 would split the LU
            for c in range(n_chunks):
                block = targets[c * chunk : (c + 1) * chunk]
                padded = np.concatenate([block, np.full(chunk - block.size, block[-1])])
                out, h, stats = advance(params, kernel_schedule, external, t, y,
                                        as_jax(padded), h, control)
                status = int(stats.status)
                if status != STATUS_OK:
                    raise _failure(status, float(stats.fail_time), int(stats.worst_component),
                                   params)
                out = np.asarray(out)[: block.size]
                ys.append(out)
                y = as_jax(out[-1])
                bar.update(float(block[-1] - t))
                t = block[-1]
                n_acc += int(stats.n_accepted)
                n_rej += int(stats.n_rejected)
    finally:
        bar.close()
    return _trajectory(params, external, times, acts, np.concatenate(ys, axis=0), n_acc, n_rej,
                       _time.perf_counter() - start)


def _prepared(params: ArmParams, state0: ArmState, schedule, times_s, control):
    """Checked inputs of one run: (schedule, times, y0, activations at the times, control)."""
    schedule = as_schedule(params, schedule)
    times = np.asarray(times_s, dtype=np.float64)
    if times.ndim != 1 or times.size < 1 or not np.all(np.isfinite(times)):
        raise ValueError(f"times_s must be a 1-D array of finite times, got {times_s!r}")
    if np.any(np.diff(times) <= 0):
        raise ValueError("times_s must increase strictly")
    y0 = np.asarray(state0.flat())
    if not np.all(np.isfinite(y0)):
        raise ValueError("initial state contains non-finite values")
    acts = np.asarray(_activations(schedule, as_jax(times)))
    check_activations(acts, params.n_segments, "schedule output")
    control = control if control is not None else default_control(params)
    return schedule, times, y0, acts, control


def _bar(total_s: float, progress: bool):
    return ProgressBar(
        total=total_s,
        unit="sim-s",
        delay=3.0,
        disable=not progress,
        bar_format="{l_bar}{bar}| {n:.3f}/{total:.3f} s [{elapsed}<{remaining}]",
    )


def _trajectory(params: ArmParams, external, times, acts, ys, n_acc: int, n_rej: int,
                wall_time_s: float) -> Trajectory:
    """The :class:`Trajectory` of saved flat states ``ys`` (T, 2n) at ``times``: its diagnostics."""
    saved = ArmState.from_flat(ys, params.rest_positions.shape)  # NumPy
    states = ArmState(as_jax(saved.positions), as_jax(saved.velocities))
    fb, area, en = apply_in_chunks(
        lambda a, q, v: diagnostics(params, external, a, q, v),
        (acts, saved.positions, saved.velocities), (1, 3, 3), DIAGNOSTICS_CHUNK)
    return Trajectory(
        times=as_jax(times),
        positions=states.positions,
        velocities=states.velocities,
        activations=as_jax(acts),
        forces=fb,
        areas=area,
        area_relative_error=(area - params.rest_area) / params.rest_area,
        energy_kinetic=en["kinetic"],
        energy_elastic=en["elastic"],
        energy_gravitational=en["gravitational"],
        n_accepted_steps=n_acc,
        n_rejected_steps=n_rej,
        wall_time_s=wall_time_s,
    )


def simulate_batch(
    params: Sequence[ArmParams],
    states0: Sequence[ArmState],
    schedules: Sequence,
    times_s,
    *,
    external=None,
    controls: Sequence[StepControl] | StepControl | None = None,
    chunk: int = 25,
    progress: bool = True,
    return_failures: bool = False,
) -> list[Trajectory | SimulationUnstable]:
    """:func:`simulate` of B runs that differ only in numbers, as one batch.

    ``params``, ``states0``, ``schedules``: one per run (B of each). The runs
    must share the arm size and every non-numeric option (the same tree
    structure and shapes after :meth:`~octoarm.sim.schedules.ActivationSchedule.kernel_form`;
    a ``ValueError`` names the first run that differs): e.g. arms of other
    widths, lengths or muscle strengths, waves of other travel times,
    other tolerances. ``times_s``: the output times (s), (T,) shared or
    (B, T), one row per run (the same count T). ``controls``: one
    :class:`StepControl` per run, one for all, or None (the default of each
    arm). ``external``: constant nodal forces (N+1, 2, 2) N shared by all.

    Each run takes its own adaptive steps, one run after another inside one
    compiled call per chunk of output times for all B runs (:func:`advance_batch`),
    so its cost is the sum of its runs' with the dispatch overheads shared.
    With several CPU devices (``octoarm.use_all_cpu_cores()``, as the command
    line does) the runs are split over them, one share per core
    (:func:`advance_batch_split`). Each run's trajectory equals :func:`simulate`'s to
    rounding (see ``tests/test_batch.py``). A run that fails takes no more
    steps; with
    ``return_failures`` its :class:`SimulationUnstable` takes its place in
    the returned list, otherwise the first failure is raised after the batch.
    Returns one :class:`Trajectory` per run, in order; each one's
    ``wall_time_s`` is the whole batch's.
    """
    require_x64("simulate_batch")
    params, states0, schedules = list(params), list(states0), list(schedules)
    n = len(params)
    if n < 1 or len(states0) != n or len(schedules) != n:
        raise ValueError(f"simulate_batch needs as many states0 ({len(states0)}) and schedules "
                         f"({len(schedules)}) as params ({n}), at least one")
    times_all = np.asarray(times_s, dtype=np.float64)
    if times_all.ndim == 1:
        times_all = np.broadcast_to(times_all, (n,) + times_all.shape)
    if times_all.ndim != 2 or times_all.shape[0] != n:
        raise ValueError(f"times_s must have shape (T,) or (B, T) with B = {n} runs, got "
                         f"{np.shape(times_s)}")
    if controls is None or isinstance(controls, StepControl):
        controls = [controls] * n
    controls = list(controls)
    if len(controls) != n:
        raise ValueError(f"give one StepControl per run ({n}), one for all or None, got "
                         f"{len(controls)}")
    prepared = []
    for b in range(n):
        try:
            prepared.append(_prepared(params[b], states0[b], schedules[b], times_all[b],
                                      controls[b]))
        except ValueError as err:
            raise type(err)(f"run {b}: {err}") from None
    p_b = stack(params, "run")
    times_all = np.stack([p[1] for p in prepared])
    y_all = np.stack([p[2] for p in prepared])
    s_b = stack([p[0].kernel_form() for p in prepared], "run's schedule")
    c_b = stack([p[4] for p in prepared], "run's step control")

    start = _time.perf_counter()
    targets = times_all[:, 1:]
    n_t = targets.shape[1]
    n_chunks = -(-n_t // chunk) if n_t else 0
    ys = [y_all[:, None, :]]
    t = times_all[:, 0].copy()
    y = y_all.copy()
    h = np.asarray(c_b.h_initial, dtype=np.float64).copy()
    n_acc = np.zeros(n, dtype=np.int64)
    n_rej = np.zeros(n, dtype=np.int64)
    failures: dict[int, SimulationUnstable] = {}
    # split over the CPU devices when there are several and at least one run for each
    sharding = time_sharding()
    n_dev = sharding.num_devices if sharding is not None and n >= sharding.num_devices else 1
    step = advance_batch_split if n_dev > 1 else advance_batch
    # the runs padded to a multiple of the devices (repeats of the last); a padding lane, and a
    # run that has failed, is given no time to integrate (its targets are its own time), so it
    # takes no step
    sel = np.concatenate([np.arange(n), np.full((-n) % n_dev, n - 1)])
    idle = np.arange(sel.size) >= n
    run_p, run_s, run_c = (take(tree, sel) for tree in (p_b, s_b, c_b))
    bar = _bar(float(times_all[0, -1] - times_all[0, 0]), progress)
    try:
        with one_lapack_thread():
            for c in range(n_chunks):
                block = targets[:, c * chunk : (c + 1) * chunk]
                m = block.shape[1]
                padded = np.concatenate([block, np.repeat(block[:, -1:], chunk - m, axis=1)],
                                        axis=1)[sel]
                padded[idle] = t[sel][idle, None]
                out, h_new, stats = step(
                    run_p, run_s, external, jnp.asarray(t[sel]), jnp.asarray(y[sel]),
                    jnp.asarray(padded), jnp.asarray(h[sel]), run_c)
                stats = jax.tree_util.tree_map(lambda a: np.asarray(a)[:n], stats)
                h_new = np.asarray(h_new)[:n]
                status = np.asarray(stats.status)
                out = np.asarray(out)[:n, :m]
                alive = np.array([b not in failures for b in range(n)])
                for b in np.flatnonzero(alive & (status != STATUS_OK)):
                    failures[int(b)] = _failure(int(status[b]), float(stats.fail_time[b]),
                                                int(stats.worst_component[b]),
                                                take(p_b, int(b)))
                alive = np.array([b not in failures for b in range(n)])
                if not alive.any():
                    break
                ys.append(out)
                y = np.where(alive[:, None], out[:, -1], y)
                h = np.where(alive, h_new, h)
                t = np.where(alive, block[:, -1], t)
                n_acc += np.where(alive, np.asarray(stats.n_accepted), 0)
                n_rej += np.where(alive, np.asarray(stats.n_rejected), 0)
                bar.update(float(block[0, -1] - times_all[0, 0]) - bar.n)
                idle[:n] = ~alive  # a failed run takes no more steps
    finally:
        bar.close()
    wall = _time.perf_counter() - start
    saved = np.concatenate(ys, axis=1)
    results: list[Trajectory | SimulationUnstable] = []
    for b in range(n):
        if b in failures:
            results.append(failures[b])
            continue
        results.append(_trajectory(params[b], external, times_all[b], prepared[b][3], saved[b],
                                   int(n_acc[b]), int(n_rej[b]), wall))
    if failures and not return_failures:
        raise failures[min(failures)]
    return results
