"""The stiffness ellipse of a 2x2 stiffness matrix (STIFFNESS.md 3; Held et al. 2012, III).

The ellipse is drawn from the symmetric part of ``K``::

    K_s = (K + K^T) / 2

with eigenvalues ``lambda_major >= lambda_minor`` (the algebraically larger one
is "major"; for a positive-definite ``K_s`` both are positive) and unit
eigenvectors ``v_major``, ``v_minor``. Following STIFFNESS.md 3::

    size                     = pi * lambda_major * lambda_minor      ("ellipse area", (N/m)^2)
    shape                    = lambda_major / lambda_minor           (1 = circle)
    orientation              = angle of v_major from +x, in (-90, 90] deg
    delta orientation        = signed angle from the arm tangent t to v_major,
                               wrapped into (-90, 90] deg (an axis has no sign)
    tangential stiffness     = t^T K t                               (N/m)
    perpendicular stiffness  = n^T K n,  n = t rotated by +90 deg   (N/m)
    antisymmetric norm       = ||(K - K^T)/2||_F / ||K||_F           (dimensionless)

(``t^T K t = t^T K_s t``: the antisymmetric part never contributes to a
quadratic form.)

The 2x2 symmetric eigen-decomposition is written in closed form: for
``K_s = [[a, b], [b, c]]``::

    m = (a + c)/2,   r = hypot((a - c)/2, b)
    lambda_major = m + r,   lambda_minor = m - r
    phi = atan2(b, (a - c)/2) / 2,   v_major = (cos phi, sin phi)

It is exact for a circle ``k I`` (``r = 0``, shape exactly 1, and
``atan2(0, 0) = 0`` fixes the orientation deterministically at 0), has no
branch on traced values, and is jit- and vmap-friendly. Its absolute
eigenvalue error is of order ``eps * |lambda_major|``, so a shape ratio of
1e6 is still resolved to about 1e-10 relative in float64. (The gradient of
``hypot`` is undefined at an exact circle; nothing here differentiates
through it.)
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from octoarm.runtime import kernel
from octoarm.batching import apply_in_chunks

#: Matrices per compiled call of :func:`ellipse_metrics` and ``fit_stiffness`` on concrete
#: arrays (the last call padded): one compilation serves every number of times and sites.
ELEMENT_CHUNK = 512



class SymmetricEig2(eqx.Module):
    """Eigen-decomposition of the symmetric part of a 2x2 matrix.

    ``major >= minor`` (N/m when the matrix is a stiffness);
    ``major_angle`` (rad, in (-pi/2, pi/2]) is the angle of the major
    eigenvector ``(cos, sin)`` from +x.
    """

    major: Float[Array, "..."]
    minor: Float[Array, "..."]
    major_angle: Float[Array, "..."]

    @property
    def major_axis(self) -> Float[Array, "... 2"]:
        """Unit eigenvector of ``major``, shape (..., 2)."""
        return jnp.stack([jnp.cos(self.major_angle), jnp.sin(self.major_angle)], axis=-1)

    @property
    def minor_axis(self) -> Float[Array, "... 2"]:
        """Unit eigenvector of ``minor`` (the major axis rotated by +90 deg), shape (..., 2)."""
        return jnp.stack([-jnp.sin(self.major_angle), jnp.cos(self.major_angle)], axis=-1)


def wrap_half_turn(angle: Float[Array, "..."]) -> Float[Array, "..."]:
    """Wrap an axis angle (rad) into (-pi/2, pi/2] (axes are defined modulo pi)."""
    angle = jnp.asarray(angle)
    return angle - jnp.pi * jnp.ceil((angle - 0.5 * jnp.pi) / jnp.pi)


def symmetric_eig_2x2(K: Float[Array, "... 2 2"]) -> SymmetricEig2:
    """Closed-form eigen-decomposition of ``(K + K^T)/2`` (module docstring).

    ``K`` has shape (..., 2, 2); every returned field has shape (...).
    """
    K = jnp.asarray(K)
    a = K[..., 0, 0]
    c = K[..., 1, 1]
    b = 0.5 * (K[..., 0, 1] + K[..., 1, 0])
    mean = 0.5 * (a + c)
    half_diff = 0.5 * (a - c)
    radius = jnp.hypot(half_diff, b)
    angle = wrap_half_turn(0.5 * jnp.arctan2(b, half_diff))
    return SymmetricEig2(major=mean + radius, minor=mean - radius, major_angle=angle)


def antisymmetric_norm(K: Float[Array, "... 2 2"]) -> Float[Array, "..."]:
    """``||(K - K^T)/2||_F / ||K||_F`` (dimensionless; 0 for a symmetric K), shape (...).

    For 2x2 matrices ``||(K - K^T)/2||_F = |K_xy - K_yx| / sqrt(2)``. A zero
    matrix gives 0.
    """
    K = jnp.asarray(K)
    anti = jnp.abs(K[..., 0, 1] - K[..., 1, 0]) / jnp.sqrt(2.0)
    total = jnp.sqrt(jnp.sum(K**2, axis=(-2, -1)))
    return jnp.where(total > 0, anti / jnp.where(total > 0, total, 1.0), 0.0)


class EllipseMetrics(eqx.Module):
    """Stiffness-ellipse metrics of STIFFNESS.md 3; every field batched over (...).

    Fields (shapes after the leading batch dims ``...``):

    - ``eig_major``, ``eig_minor``: eigenvalues of ``K_s``, N/m, ``eig_major >= eig_minor``.
    - ``major_axis``: (2,) unit eigenvector of ``eig_major``.
    - ``size``: ``pi * eig_major * eig_minor``, (N/m)^2.
    - ``shape``: ``eig_major / eig_minor`` (1 for a circle; negative or
      infinite if ``K_s`` is not positive definite).
    - ``orientation_deg``: angle of ``major_axis`` from +x, in (-90, 90].
    - ``delta_orientation_deg``: signed angle from the tangent to the major
      axis, in (-90, 90] (positive = major axis counter-clockwise of ``t``).
    - ``tangential_stiffness``, ``perpendicular_stiffness``: ``t^T K t``,
      ``n^T K n``, N/m.
    - ``antisymmetric_norm``: ``||(K - K^T)/2||_F / ||K||_F``.
    """

    eig_major: Float[Array, "..."]
    eig_minor: Float[Array, "..."]
    major_axis: Float[Array, "... 2"]
    size: Float[Array, "..."]
    shape: Float[Array, "..."]
    orientation_deg: Float[Array, "..."]
    delta_orientation_deg: Float[Array, "..."]
    tangential_stiffness: Float[Array, "..."]
    perpendicular_stiffness: Float[Array, "..."]
    antisymmetric_norm: Float[Array, "..."]

    @property
    def minor_axis(self) -> Float[Array, "... 2"]:
        """Unit eigenvector of ``eig_minor`` (major axis rotated by +90 deg), shape (..., 2)."""
        return jnp.stack([-self.major_axis[..., 1], self.major_axis[..., 0]], axis=-1)


def ellipse_metrics(K: Float[Array, "... 2 2"], tangent: Float[Array, "... 2"]) -> EllipseMetrics:
    """Stiffness-ellipse metrics of ``K`` relative to the arm tangent (STIFFNESS.md 3).

    ``K``: (..., 2, 2) stiffness, N/m, with the sign convention ``-dF = K dx``
    (restoring => positive). ``tangent``: (..., 2), any non-zero length (it is
    normalised); STIFFNESS.md 3 takes the direction from the proximal to the
    distal neighbour point. Leading dims of ``K`` and ``tangent`` broadcast.
    Concrete arrays go through one compiled function in chunks
    (:func:`octoarm.batching.apply_in_chunks`); under ``jit``/``vmap`` it is traced inline.
    """
    return apply_in_chunks(_ellipse_metrics, (K, tangent), (2, 1), ELEMENT_CHUNK)


@kernel(few_times=True, jit=jax.jit)  # once per study
def _ellipse_metrics(K, tangent) -> EllipseMetrics:
    """Body of :func:`ellipse_metrics`."""
    K = jnp.asarray(K)
    tangent = jnp.asarray(tangent)
    t = tangent / jnp.linalg.norm(tangent, axis=-1, keepdims=True)
    n = jnp.stack([-t[..., 1], t[..., 0]], axis=-1)
    eig = symmetric_eig_2x2(K)
    tangent_angle = jnp.arctan2(t[..., 1], t[..., 0])
    delta = wrap_half_turn(eig.major_angle - tangent_angle)
    major_axis = eig.major_axis
    return EllipseMetrics(
        eig_major=eig.major,
        eig_minor=eig.minor,
        major_axis=major_axis,
        size=jnp.pi * eig.major * eig.minor,
        shape=eig.major / eig.minor,
        orientation_deg=jnp.degrees(eig.major_angle),
        delta_orientation_deg=jnp.degrees(delta),
        tangential_stiffness=jnp.einsum("...i,...ij,...j->...", t, K, t),
        perpendicular_stiffness=jnp.einsum("...i,...ij,...j->...", n, K, n),
        antisymmetric_norm=antisymmetric_norm(K),
    )


def ellipse_outline(
    K: Float[Array, "... 2 2"],
    center: Float[Array, "... 2"],
    scale: float | Float[Array, "..."],
    n_points: int = 64,
) -> Float[Array, "... n_points 2"]:
    """Points on the stiffness ellipse of ``K_s`` for drawing, shape (..., n_points, 2).

    The ellipse has semi-axes ``scale * |lambda_major|`` along ``v_major`` and
    ``scale * |lambda_minor|`` along ``v_minor``; point ``j`` is
    ``center + scale * (|lambda_major| cos s_j v_major + |lambda_minor| sin s_j v_minor)``,
    ``s_j = 2 pi j / n_points``. For a positive-definite ``K_s`` this is the
    image ``K_s u`` of the unit circle of displacement directions ``u`` (the
    restoring force per unit displacement); the absolute values keep an
    indefinite ``K_s`` drawable. ``scale`` converts N/m into drawing units
    (e.g. m per N/m) and broadcasts over (...); ``center`` (..., 2) is in
    drawing units.
    """
    eig = symmetric_eig_2x2(K)
    s = jnp.linspace(0.0, 2.0 * jnp.pi, n_points, endpoint=False)
    cos_s = jnp.cos(s)[:, None]
    sin_s = jnp.sin(s)[:, None]
    along_major = jnp.abs(eig.major)[..., None, None] * cos_s * eig.major_axis[..., None, :]
    along_minor = jnp.abs(eig.minor)[..., None, None] * sin_s * eig.minor_axis[..., None, :]
    scale = jnp.asarray(scale)
    return jnp.asarray(center)[..., None, :] + scale[..., None, None] * (along_major + along_minor)
