"""Least-squares stiffness fit from probe data (Held et al. 2012, III; STIFFNESS.md 2.5-2.6).

Data: for each probe direction ``k = 1..n`` (the paper uses ``n = 16``
forces at angles ``k pi/8``), the displacement of the probed point
``dx_k = x_per,k - x_unper`` (m) and the change of the static force at that
point ``dF_k = F_static,per,k - F_static,unper`` (N).

Sign convention. The paper writes ``F_static = K dx``; octoarm fits

    -dF_k = K dx_k          for all k                               (1)

so that a *restoring* static force (opposite to the displacement) gives a
*positive* stiffness, ``K = -dF_static/dx`` as in STIFFNESS.md 1. The
paper's matrix is the negative of this one.

Least squares. Stacking ``X`` (n x 2, rows ``dx_k^T``) and ``Y`` (n x 2, rows
``-dF_k^T``), (1) is ``Y = X K^T``; each row ``K_r`` of ``K`` is an ordinary
linear regression of the force component ``Y[:, r]`` on ``X`` (no
intercept)::

    K^T = (X^T X)^-1 X^T Y,        R = Y - X K^T  (residuals, N)

Fit quality:

- ``residual_rms = sqrt(mean_k |R_k|^2)`` (N);
- ``relative_residual = residual_rms / sqrt(mean_k |dF_k|^2)``.

Uncertainty (standard multivariate linear regression, noise on the forces,
independent between directions, displacements taken as exact)::

    Sigma = R^T R / (n - 2)                  (2x2 residual covariance, N^2)
    Cov(K_r, K_s) = Sigma_rs (X^T X)^-1       (entries of rows r, s of K)
    K_std[r, c] = sqrt(Sigma_rr [(X^T X)^-1]_cc)       (N/m)

(``Sigma_rr = RSS_r / (n - 2)`` is the per-row ``sigma^2``.)

Eigenvalue errors. With ``K_s = (K + K^T)/2`` and its unit eigenvectors
``v_major``, ``v_minor`` (closed form, :mod:`octoarm.stiffness.ellipse`), the
first-order change of an eigenvalue under a perturbation ``dK`` of the fitted
entries is ``d lambda_i = v_i^T dK_s v_i = v_i^T dK v_i`` (the antisymmetric
part drops out of the quadratic form). Propagating the entry covariance::

    Var(lambda_i) = (v_i^T Sigma v_i) (v_i^T (X^T X)^-1 v_i)
    eig_std_i     = sqrt(Var(lambda_i))                    (N/m)
    eig_error_i   = eig_std_i / |lambda_i|                 (relative, dimensionless)

``eig_error_major`` / ``eig_error_minor`` are the paper's "error in the larger
/ smaller eigenvalue" in this definition (IV-A quotes 3.2 % and 8 % for most of
the reach). They are one-sigma estimates; the true error of a fit with ``n``
directions follows a Student t with ``n - 2`` degrees of freedom in units of
``eig_std`` when the noise is Gaussian and small. First-order propagation
is invalid near a double eigenvalue (a nearly circular ellipse), where the
eigenvectors are ill-defined; the relative error of an eigenvalue near zero
is large by construction (the paper's 150 % at the bend).

Also reported: ``antisymmetric_norm = ||(K - K^T)/2||_F / ||K||_F``.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from octoarm.runtime import kernel
from octoarm.batching import apply_in_chunks, to_jax
from octoarm.stiffness.ellipse import ELEMENT_CHUNK, antisymmetric_norm, symmetric_eig_2x2

MIN_DIRECTIONS = 3  # n - 2 > 0 degrees of freedom are needed for the residual variance


class StiffnessFit(eqx.Module):
    """Result of :func:`fit_stiffness`; every field batched over the leading dims (...).

    - ``K``: (..., 2, 2) stiffness, N/m, with ``-dF = K dx`` (restoring => positive).
    - ``K_std``: (..., 2, 2) standard error of each entry of ``K``, N/m.
    - ``residual_rms``: (...) rms norm of the force residuals, N.
    - ``relative_residual``: (...) ``residual_rms / rms |dF|``.
    - ``eig_std_major``, ``eig_std_minor``: (...) one-sigma errors of the
      eigenvalues of ``K_s``, N/m.
    - ``eig_error_major``, ``eig_error_minor``: (...) the same relative to
      ``|lambda|`` (module docstring).
    - ``antisymmetric_norm``: (...) ``||(K - K^T)/2||_F / ||K||_F``.
    """

    K: Float[Array, "... 2 2"]
    K_std: Float[Array, "... 2 2"]
    residual_rms: Float[Array, "..."]
    relative_residual: Float[Array, "..."]
    eig_std_major: Float[Array, "..."]
    eig_std_minor: Float[Array, "..."]
    eig_error_major: Float[Array, "..."]
    eig_error_minor: Float[Array, "..."]
    antisymmetric_norm: Float[Array, "..."]

    @property
    def eig_major(self) -> Float[Array, "..."]:
        """Larger eigenvalue of ``(K + K^T)/2``, N/m."""
        return symmetric_eig_2x2(self.K).major

    @property
    def eig_minor(self) -> Float[Array, "..."]:
        """Smaller eigenvalue of ``(K + K^T)/2``, N/m."""
        return symmetric_eig_2x2(self.K).minor


def fit_stiffness(
    dx: Float[Array, "... n_dir 2"], dF_static: Float[Array, "... n_dir 2"]
) -> StiffnessFit:
    """Least-squares 2x2 stiffness with ``-dF_k = K dx_k`` for all probe directions k.

    ``dx``: (..., n_dir, 2) displacement of the probed point, perturbed minus
    unperturbed run, m. ``dF_static``: (..., n_dir, 2) static force at that
    point, perturbed minus unperturbed run, N. The minus sign makes a
    restoring force a positive stiffness (the paper's ``F = K dx`` has the
    opposite sign). Implements the least-squares system of Held et al. 2012,
    Section III, and the error definitions of this module's docstring.
    Requires ``n_dir >= 3`` and displacements spanning the plane.
    """
    dx, dF_static = to_jax(dx), to_jax(dF_static)
    if dx.shape != dF_static.shape:
        raise ValueError(f"dx has shape {dx.shape} but dF_static has shape {dF_static.shape}")
    if dx.ndim < 2 or dx.shape[-1] != 2:
        raise ValueError(f"dx must have shape (..., n_dir, 2), got {dx.shape}")
    n_dir = dx.shape[-2]
    if n_dir < MIN_DIRECTIONS:
        raise ValueError(f"n_dir must be >= {MIN_DIRECTIONS}, got n_dir={n_dir}")
    return apply_in_chunks(_fit_stiffness, (dx, dF_static), (2, 2), ELEMENT_CHUNK)


@kernel(few_times=True, jit=jax.jit)  # once per chunk of probe times
def _fit_stiffness(dx, dF_static):
    """Body of :func:`fit_stiffness` after the shape checks (in chunks: one compilation)."""
    n_dir = dx.shape[-2]
    X = dx
    Y = -dF_static
    XtX = jnp.einsum("...ki,...kj->...ij", X, X)
    XtY = jnp.einsum("...ki,...kr->...ir", X, Y)
    K = jnp.swapaxes(jnp.linalg.solve(XtX, XtY), -1, -2)
    R = Y - jnp.einsum("...ki,...ri->...kr", X, K)

    dof = float(n_dir - 2)
    Sigma = jnp.einsum("...kr,...ks->...rs", R, R) / dof
    XtX_inv = jnp.linalg.inv(XtX)
    K_std = jnp.sqrt(
        jnp.diagonal(Sigma, axis1=-2, axis2=-1)[..., :, None]
        * jnp.diagonal(XtX_inv, axis1=-2, axis2=-1)[..., None, :]
    )

    eig = symmetric_eig_2x2(K)

    def eig_std(v: Float[Array, "... 2"]) -> Float[Array, "..."]:
        quad_sigma = jnp.einsum("...i,...ij,...j->...", v, Sigma, v)
        quad_inv = jnp.einsum("...i,...ij,...j->...", v, XtX_inv, v)
        return jnp.sqrt(quad_sigma * quad_inv)

    std_major = eig_std(eig.major_axis)
    std_minor = eig_std(eig.minor_axis)

    residual_rms = jnp.sqrt(jnp.mean(jnp.sum(R**2, axis=-1), axis=-1))
    force_rms = jnp.sqrt(jnp.mean(jnp.sum(dF_static**2, axis=-1), axis=-1))
    return StiffnessFit(
        K=K,
        K_std=K_std,
        residual_rms=residual_rms,
        relative_residual=residual_rms / force_rms,
        eig_std_major=std_major,
        eig_std_minor=std_minor,
        eig_error_major=std_major / jnp.abs(eig.major),
        eig_error_minor=std_minor / jnp.abs(eig.minor),
        antisymmetric_norm=antisymmetric_norm(K),
    )
