"""Analytic stiffness of one rectangular segment and of a chain (Held et al. 2012, V, App. A-B).

Model (paper V-A, Fig. 7; STIFFNESS.md 4c): a rectangle of sides ``l_x``,
``l_y`` and constant area ``A = l_x l_y``, four equal corner masses, two
muscles of stiffness ``k_x`` (N/m) along ``x`` and two of stiffness ``k_y``
along ``y``. ``l_x`` is the side along which the stiffness is wanted; the
caller maps the arm's muscles onto ``k_x``, ``k_y`` (from the local slope of
the muscle force-length law, MODEL.md 4). Lengths in m, area in m^2, forces
in N, stiffnesses in N/m. All functions broadcast over their arguments and
are jit/vmap-friendly.

Zero rest lengths (Appendix A). Potential ``V = 2 k_x l_x^2 + 2 k_y l_y^2 -
p (l_x l_y - A)``; with the static part of the pressure (eq. 8 without the
velocity term) and ``l_y = A / l_x``, the static force on the right mass
group is (V-A, unnumbered)::

    F(l_x) = 2 l_x (-k_x l_x^4 + k_y A^2) / (A^2 + l_x^4)

    k_xx = -dF/dl_x = 2 [k_x l_x^8 + (5 k_x + 3 k_y) A^2 l_x^4 - k_y A^4] / (A^2 + l_x^4)^2   (3)

Eq. 3 is the exact derivative at *every* ``l_x`` (checked by ``jax.grad`` in
the tests). Equilibrium (App. A): ``l_xeq = sqrt(A) (k_y/k_x)^(1/4)``, where
eq. 3 becomes ``k_xx_eq = 8 k_x k_y / (k_x + k_y)`` (4).

Non-zero rest lengths ``l_x0``, ``l_y0`` (Appendix B). ``V = 2 k_x (l_x -
l_x0)^2 + 2 k_y (l_y - l_y0)^2 - p (l_x l_y - A)`` gives the static force
(eq. 9 as printed, with its stray parenthesis removed)::

    F(l_x) = [-2 k_x (l_x - l_x0) l_x^4 + 2 k_y (A/l_x - l_y0) A l_x^2] / (A^2 + l_x^4)      (9)

which is zero at the equilibrium, where
``l_x (l_x - l_x0) / (l_y (l_y - l_y0)) = k_y / k_x``. The paper's printed
"equilibrium stiffness" is::

    k_xx_eq = [2 k_x l_x^4 + 4 k_x (l_x - l_x0) l_x^3 + 2 k_y A^2] / (A^2 + l_x^4)           (6)

**Finding on eq. 6.** Differentiating eq. 9 gives the exact stiffness at any
``l_x`` (:func:`k_xx_rest_length_exact`); writing ``N``, ``h = A^2 + l_x^4``
for the numerator and denominator of eq. 9::

    -dF/dl_x = [2 k_x l_x^4 + 8 k_x (l_x - l_x0) l_x^3 - 2 k_y A^2 + 4 k_y l_y0 A l_x] / h
               + N h' / h^2

Eq. 6 follows from it only after using ``N = 0`` twice (the ``N h'/h^2``
term vanishes, and ``l_y0`` is eliminated with the equilibrium condition),
so **eq. 6 equals -dF/dl_x at the equilibrium only**. Away from it::

    -dF/dl_x = eq. 6 + 2 F (l_x^4 - A^2) / (l_x (A^2 + l_x^4))

(an identity checked in the tests). The same holds for ``l_x0 = l_y0 = 0``:
eq. 6 then is ``(6 k_x l_x^4 + 2 k_y A^2)/(A^2 + l_x^4)``, which equals eq. 3
only at ``l_xeq`` (both give eq. 4 there). So the paper's "non-zero rest
length, actual configuration" model, eq. 6 evaluated at the current ``l_x``,
is not the tangent stiffness of eq. 9 unless the segment is in equilibrium;
:func:`k_xx_rest_length` implements eq. 6 as printed,
:func:`k_xx_rest_length_exact` the derivative.

Chain (V-B, eq. 7, Fig. 10; STIFFNESS.md 4c). See :func:`k_series_parallel`
for the index convention.
"""

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from octoarm.runtime import kernel

N_BISECTION = 64  # halvings of the initial bracket: width * 2^-64 is below float64 resolution


@kernel(jit=jax.jit)
def static_force_zero_rest(l_x, A, k_x, k_y) -> Float[Array, "..."]:
    """Static force (N) on the right mass group, zero rest lengths (V-A; App. A).

    ``F = 2 l_x (-k_x l_x^4 + k_y A^2) / (A^2 + l_x^4)``; positive pushes ``l_x``
    longer. ``l_x`` m, ``A`` m^2, ``k_x``, ``k_y`` N/m; all broadcast.
    """
    l_x, A, k_x, k_y = jnp.broadcast_arrays(*map(jnp.asarray, (l_x, A, k_x, k_y)))
    return 2.0 * l_x * (-k_x * l_x**4 + k_y * A**2) / (A**2 + l_x**4)


@kernel(jit=jax.jit)
def k_xx_zero_rest(l_x, A, k_x, k_y) -> Float[Array, "..."]:
    """Stiffness ``-dF/dl_x`` (N/m), zero rest lengths, eq. 3 (exact at every ``l_x``)."""
    l_x, A, k_x, k_y = jnp.broadcast_arrays(*map(jnp.asarray, (l_x, A, k_x, k_y)))
    l4 = l_x**4
    A2 = A**2
    return 2.0 * (k_x * l4**2 + (5.0 * k_x + 3.0 * k_y) * A2 * l4 - k_y * A2**2) / (A2 + l4) ** 2


@kernel(jit=jax.jit)
def equilibrium_length_zero_rest(A, k_x, k_y) -> Float[Array, "..."]:
    """Equilibrium ``l_xeq = sqrt(A) (k_y/k_x)^(1/4)`` (m), zero rest lengths (App. A)."""
    A, k_x, k_y = jnp.broadcast_arrays(*map(jnp.asarray, (A, k_x, k_y)))
    return jnp.sqrt(A) * (k_y / k_x) ** 0.25


@kernel(jit=jax.jit)
def k_xx_equilibrium_zero_rest(k_x, k_y) -> Float[Array, "..."]:
    """Equilibrium stiffness ``8 k_x k_y / (k_x + k_y)`` (N/m), zero rest lengths, eq. 4."""
    k_x, k_y = jnp.broadcast_arrays(*map(jnp.asarray, (k_x, k_y)))
    return 8.0 * k_x * k_y / (k_x + k_y)


@kernel(jit=jax.jit)
def static_force_rest_length(l_x, A, k_x, k_y, l_x0, l_y0) -> Float[Array, "..."]:
    """Static force (N) on the right mass group with rest lengths ``l_x0``, ``l_y0`` (m), eq. 9.

    ``F = [-2 k_x (l_x - l_x0) l_x^4 + 2 k_y (A/l_x - l_y0) A l_x^2] / (A^2 + l_x^4)``.
    Reduces to :func:`static_force_zero_rest` for ``l_x0 = l_y0 = 0``.
    """
    l_x, A, k_x, k_y, l_x0, l_y0 = jnp.broadcast_arrays(
        *map(jnp.asarray, (l_x, A, k_x, k_y, l_x0, l_y0))
    )
    numerator = -2.0 * k_x * (l_x - l_x0) * l_x**4 + 2.0 * k_y * (A / l_x - l_y0) * A * l_x**2
    return numerator / (A**2 + l_x**4)


def _equilibrium_residual(l_x, A, k_x, k_y, l_x0, l_y0):
    """``G = N / (2 l_x)`` with ``N`` the numerator of eq. 9: ``G(0) = k_y A^2 > 0``, N m^2."""
    return -k_x * (l_x - l_x0) * l_x**3 + k_y * A * (A - l_y0 * l_x)


def _equilibrium_residual_slope(l_x, A, k_x, k_y, l_x0, l_y0):
    """``dG/dl_x``, N m."""
    return -k_x * (4.0 * l_x**3 - 3.0 * l_x0 * l_x**2) - k_y * A * l_y0


@kernel(jit=jax.jit)
def equilibrium_length_rest_length(A, k_x, k_y, l_x0, l_y0) -> Float[Array, "..."]:
    """Equilibrium ``l_x`` (m) of eq. 9 (``F = 0``) with rest lengths, solved numerically.

    Solves ``G(l_x) = -k_x (l_x - l_x0) l_x^3 + k_y A (A - l_y0 l_x) = 0`` (eq. 9's
    numerator divided by ``2 l_x``) by bisection on the bracket::

        lo = 0                                    G(lo) = k_y A^2 > 0
        hi = max(l_x0, 0) + (k_y A^2 / k_x)^(1/4) G(hi) <= 0

    (valid for ``A, k_x, k_y > 0`` and ``l_y0 >= 0``), ``N_BISECTION`` halvings
    in ``jax.lax.fori_loop`` (fixed count: vmap-able), then one Newton step
    from the (stop-gradient) bisection result, which polishes the root and
    makes its derivative with respect to the parameters the implicit-function
    one. Bisection keeps ``G(lo) > 0 >= G(hi)``, so it ends at a downward
    crossing of ``G``: a *stable* equilibrium (F pushes back towards it).
    The root is unique when the constrained potential is convex,
    ``4 k_x A^2 > k_y l_y0^4``; otherwise several stable equilibria may lie
    in the bracket and this returns one of them.
    For ``l_x0 = l_y0 = 0`` it returns :func:`equilibrium_length_zero_rest`.
    """
    args = jnp.broadcast_arrays(*map(jnp.asarray, (A, k_x, k_y, l_x0, l_y0)))
    A, k_x, k_y, l_x0, l_y0 = args
    lo = jnp.zeros_like(A)
    hi = jnp.maximum(l_x0, 0.0) + (k_y * A**2 / k_x) ** 0.25

    def halve(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        positive = _equilibrium_residual(mid, *args) > 0
        return jnp.where(positive, mid, lo), jnp.where(positive, hi, mid)

    lo, hi = jax.lax.fori_loop(0, N_BISECTION, halve, (lo, hi))
    root = jax.lax.stop_gradient(0.5 * (lo + hi))
    slope = _equilibrium_residual_slope(root, *args)
    safe_slope = jnp.where(slope != 0, slope, 1.0)
    step = jnp.where(slope != 0, _equilibrium_residual(root, *args) / safe_slope, 0.0)
    return root - step


@kernel(jit=jax.jit)
def k_xx_rest_length(l_x, A, k_x, k_y, l_x0) -> Float[Array, "..."]:
    """Eq. 6 as printed (N/m), ``[2k_x l_x^4 + 4k_x (l_x - l_x0) l_x^3 + 2k_y A^2]/(A^2 + l_x^4)``.

    Equals ``-dF/dl_x`` of eq. 9 **only at the equilibrium** of eq. 9 (module
    docstring); at other ``l_x`` it differs from
    :func:`k_xx_rest_length_exact` by ``2 F (l_x^4 - A^2)/(l_x (A^2 + l_x^4))``.
    It does not depend on ``l_y0`` (eliminated with the equilibrium condition).
    """
    l_x, A, k_x, k_y, l_x0 = jnp.broadcast_arrays(*map(jnp.asarray, (l_x, A, k_x, k_y, l_x0)))
    l4 = l_x**4
    return (2.0 * k_x * l4 + 4.0 * k_x * (l_x - l_x0) * l_x**3 + 2.0 * k_y * A**2) / (A**2 + l4)


@kernel(jit=jax.jit)
def k_xx_rest_length_exact(l_x, A, k_x, k_y, l_x0, l_y0) -> Float[Array, "..."]:
    """Exact ``-dF/dl_x`` (N/m) of eq. 9 at any ``l_x`` (not printed in the paper).

    With ``N`` the numerator and ``h = A^2 + l_x^4`` the denominator of eq. 9,
    ``-dF/dl_x = (-N' h + N h') / h^2``. Equals eq. 6 at equilibrium and eq. 3
    for ``l_x0 = l_y0 = 0``.
    """
    l_x, A, k_x, k_y, l_x0, l_y0 = jnp.broadcast_arrays(
        *map(jnp.asarray, (l_x, A, k_x, k_y, l_x0, l_y0))
    )
    l3 = l_x**3
    l4 = l_x**4
    numerator = (
        -2.0 * k_x * (l_x - l_x0) * l4 + 2.0 * k_y * A**2 * l_x - 2.0 * k_y * l_y0 * A * l_x**2
    )
    numerator_slope = (
        -2.0 * k_x * l4
        - 8.0 * k_x * (l_x - l_x0) * l3
        + 2.0 * k_y * A**2
        - 4.0 * k_y * l_y0 * A * l_x
    )
    h = A**2 + l4
    return (-numerator_slope * h + numerator * 4.0 * l3) / h**2


@kernel(jit=jax.jit)
def k_xx_equilibrium_rest_length(A, k_x, k_y, l_x0, l_y0) -> Float[Array, "..."]:
    """Eq. 6 at the equilibrium of eq. 9 (N/m): the "non-zero rest length, equilibrium" model."""
    l_eq = equilibrium_length_rest_length(A, k_x, k_y, l_x0, l_y0)
    return k_xx_rest_length(l_eq, A, k_x, k_y, l_x0)


@kernel(jit=jax.jit)
def k_series_parallel(k_segments: Float[Array, "... N"]) -> Float[Array, "... N_plus_1"]:
    """Stiffness of each boundary of a nearly straight chain, eq. 7 (N/m), shape (..., N + 1).

    ``k_segments`` (..., N): the tangential stiffness of segment ``j = 0..N-1``
    (0-based, segment ``j`` spans boundaries ``j`` and ``j + 1``; e.g. eq. 4 or
    eq. 6 per segment). Eq. 7 (paper indices)::

        k_eq(i) = 1 / (1/k(i-1) + 1/k(i)) + k(i+1)

    "the two proximal springs are in series, and both are in parallel with
    the distal spring". Index convention chosen here: the paper's ``k(i)`` is
    the segment ending at point ``i`` (1-based segment numbering), so for
    boundary ``b`` with 0-based segments::

        k_eq(b) = 1 / (1/k[b-2] + 1/k[b-1]) + k[b]

    i.e. the two segments proximal to ``b`` in series plus the one segment
    distal to it. Ends: the clamped base acts as an infinitely stiff spring
    (``k[-1] = k[-2] = inf``), so at the first boundary ``k_eq(1) = k[0] +
    k[1]`` and at the base ``k_eq(0) = inf`` (the node is fixed); the free tip
    has no distal segment (``k[N] = 0``), so ``k_eq(N) = 1/(1/k[N-2] +
    1/k[N-1])`` (for ``N = 1``: ``k[0]``). The paper's remark that only "one
    neighbouring distal segment" is included refers to the single distal
    term of eq. 7.
    """
    k = jnp.asarray(k_segments)
    batch = k.shape[:-1]
    inf = jnp.full(batch + (2,), jnp.inf, dtype=k.dtype)
    zero = jnp.zeros(batch + (1,), dtype=k.dtype)
    padded = jnp.concatenate([inf, k, zero], axis=-1)  # padded[j + 2] = k[j], j = -2..N
    n_boundaries = k.shape[-1] + 1
    second_proximal = padded[..., 0:n_boundaries]  # k[b - 2]
    first_proximal = padded[..., 1 : n_boundaries + 1]  # k[b - 1]
    distal = padded[..., 2 : n_boundaries + 2]  # k[b]
    series = 1.0 / (1.0 / second_proximal + 1.0 / first_proximal)
    return series + distal
