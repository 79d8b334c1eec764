"""Thrust allocation: body wrench -> thrusts, with limits (Fossen 2011, Handbook of Marine
Craft Hydrodynamics and Motion Control, on control allocation).

The configuration matrix T (k x m, k the free body axes, m thrusters) maps thrusts u to the
body wrench ``w = T u``. Every allocator here has fixed iteration counts, so it is jit-able,
vmappable and differentiable; the limits are per thruster and may be asymmetric
(``u_min < 0 < u_max`` typically, the reverse thrust smaller).

``sharpness=None`` uses the hard clip (``jnp.clip``) and 0/1 saturation sets; a number
``b`` (1/N) replaces them by the C-infinity soft clip below and logistic weights, so the
allocated thrusts are smooth functions of the wrench, the limits and the geometry
(gradients agree with finite differences; the values approach the hard ones as b grows,
the soft clip staying inside the limits).

The linear solves use the unrolled Cholesky factorisation of `uvms_jax._scalar` (no LAPACK
call), so the allocators batch and shard like the rest of the closed loop.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import _scalar as S

__all__ = [
    "ALLOCATIONS",
    "allocate",
    "allocate_box_lsq",
    "allocate_clipped",
    "allocate_pinv",
    "allocate_redistributed",
    "outside_limits",
    "saturate",
]

#: Names of the allocation methods understood by `allocate`.
ALLOCATIONS = ("clip", "redistributed", "box_lsq")

# Relative Tikhonov damping of the reduced solves of the redistributed pseudo-inverse (the
# columns of the saturated thrusters are removed, which may leave a rank-deficient T):
# lambda = damping * mean(diag(T T^T)). Soft mode uses a larger one: with soft weights the
# columns of nearly saturated thrusters are tiny but not zero, and the reduced solve would be
# so ill-conditioned that its derivatives lose all accuracy.
_DAMPING = 1e-10
_DAMPING_SMOOTH = 1e-4


def saturate(u, u_min, u_max, sharpness=None):
    """Limit u to [u_min, u_max], hard or soft.

    Soft (``sharpness = b``):
    ``u_min + (softplus(b (u - u_min)) - softplus(b (u - u_max))) / b``, monotone, C-infinity,
    inside (u_min, u_max) up to rounding, within ``log(2)/b`` of the clip everywhere.

    **Arguments:** `u`, `u_min`, `u_max`: broadcastable arrays; `sharpness`: None or b > 0.

    **Returns:** the limited u.
    """
    if sharpness is None:
        return jnp.clip(u, u_min, u_max)
    b = sharpness
    sp = jax.nn.softplus
    # Two equal forms (softplus(x) = x + softplus(-x)); each side uses the one whose terms
    # are small there, so neither rounds past a limit nor loses monotonicity.
    low = u_min + (sp(b * (u - u_min)) - sp(b * (u - u_max))) / b
    high = u_max + (sp(b * (u_min - u)) - sp(b * (u_max - u))) / b
    return jnp.where(u < 0.5 * (u_min + u_max), low, high)


def outside_limits(u, u_min, u_max, sharpness=None):
    """1 where u lies beyond a limit, else 0 (soft: ``sigmoid(b(u - u_max)) + sigmoid(b(u_min - u))``).

    **Returns:** floats of u's shape.
    """
    if sharpness is None:
        return ((u > u_max) | (u < u_min)).astype(jnp.result_type(u, float))
    b = sharpness
    return jax.nn.sigmoid(b * (u - u_max)) + jax.nn.sigmoid(b * (u_min - u))


def _min_norm(T, w, damping=0.0):
    """T^T (T T^T + damping I)^-1 w: the minimum-norm solution of T u = w (damping 0)."""
    k = T.shape[-2]
    A = T @ T.T + damping * jnp.eye(k, dtype=T.dtype)
    return T.T @ S.spd_solve(A, w)


def _concrete(*xs) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in xs)


def _check_inputs(where: str, T, u_min=None, u_max=None) -> None:
    """Concrete inputs (a call outside ``jit``/``grad``) are checked: T of full row rank (the
    minimum-norm solve ``T^T (T T^T)^-1`` is all NaN otherwise) and ``u_min <= u_max``.
    Traced inputs are not: the loop validates its thrusters once, before compiling
    (`uvms_jax.actuators.validate_thrusters`)."""
    import numpy as np

    if not _concrete(T, u_min, u_max):
        return
    t = np.asarray(T, float)
    if t.ndim == 2 and t.size and np.all(np.isfinite(t)):
        rank = int(np.linalg.matrix_rank(t, tol=1e-9 * max(1.0, float(np.abs(t).max()))))
        if rank < t.shape[0]:
            raise ValueError(
                f"{where}: the configuration matrix T {t.shape} has rank {rank} < {t.shape[0]} rows: some wrench "
                "components cannot be produced; give T of full row rank (only the rows of the free axes)"
            )
    if u_min is not None and u_max is not None:
        lo, hi = np.broadcast_arrays(np.asarray(u_min, float), np.asarray(u_max, float))
        bad = np.flatnonzero(~(lo <= hi))
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"{where}: u_min[{i}] = {lo.flat[i]:g} > u_max[{i}] = {hi.flat[i]:g} N: the lower limit must not exceed the upper"
            )


def allocate_pinv(T, w):
    """The unconstrained pseudo-inverse allocation u = T^+ w = T^T (T T^T)^-1 w
    (unweighted); exact for T of full row rank.

    **Arguments:** `T`: configuration matrix, shape (k, m); `w`: wrench, shape (k,).

    **Returns:** thrusts, shape (m,).
    """
    _check_inputs("allocate_pinv", T)
    return _min_norm(T, w)


def allocate_clipped(T, w, u_min, u_max, sharpness=None):
    """The pseudo-inverse allocation with each thrust limited (the baseline).

    **Returns:** thrusts, shape (m,), within the limits.
    """
    _check_inputs("allocate_clipped", T, u_min, u_max)
    return saturate(allocate_pinv(T, w), u_min, u_max, sharpness)


def allocate_redistributed(T, w, u_min, u_max, n_iter=8, sharpness=None):
    """Redistributed pseudo-inverse (Bordignon and Durham 1995).

    Start from u = T^+ w. Each of the ``n_iter`` iterations marks the thrusters beyond a
    limit as saturated (once saturated, always saturated), holds them at their limits and
    re-solves the remaining wrench ``w - T_s u_s`` by the minimum-norm solution over the
    free thrusters; the result is limited at the end, so no limit is ever exceeded. When no
    thruster is beyond a limit the result is T^+ w itself (exact). ``n_iter = m`` lets every
    thruster saturate in turn.

    Soft mode: the saturation set becomes weights s in (0, 1); the free columns are scaled
    by 1 - s, the held thrusters enter with weight s, and the reduced solve is damped
    (Tikhonov, 1e-4 of the mean of diag(T T^T)) so that its derivatives stay accurate.

    **Arguments:** `T` (k, m), `w` (k,), `u_min`, `u_max` (m,); `n_iter`: static iteration
    count; `sharpness`: None (hard) or b > 0 (1/N).

    **Returns:** thrusts, shape (m,), within the limits.
    """
    _check_inputs("allocate_redistributed", T, u_min, u_max)
    u = allocate_pinv(T, w)
    lam = (_DAMPING if sharpness is None else _DAMPING_SMOOTH) * jnp.trace(T @ T.T) / T.shape[-2]

    def body(_, c):
        u, fixed = c
        s = outside_limits(u, u_min, u_max, sharpness)
        fixed = 1.0 - (1.0 - fixed) * (1.0 - jnp.clip(s, 0.0, 1.0))
        held = saturate(u, u_min, u_max, sharpness)
        free = 1.0 - fixed
        v = _min_norm(T * free, w - T @ (fixed * held), lam)
        u_new = fixed * held + free * v
        if sharpness is None:
            # Nothing saturated: keep T^+ w exactly (the damped solve would perturb it).
            u_new = jnp.where(jnp.any(fixed > 0), u_new, u)
        return u_new, fixed

    # A fixed trip count: lowered to a scan, so reverse-mode differentiable.
    u, _ = jax.lax.fori_loop(0, n_iter, body, (u, jnp.zeros_like(u)))
    return saturate(u, u_min, u_max, sharpness)


def allocate_box_lsq(T, w, u_min, u_max, n_iter=200, sharpness=None):
    """Box-constrained least squares ``min ||T u - w||^2, u_min <= u <= u_max`` by
    accelerated projected gradient (FISTA, Beck and Teboulle 2009) with ``n_iter`` steps
    of size 1/L, L = ||T||_F^2 >= lambda_max(T^T T), started from the clipped pseudo-inverse.

    The norm is the plain Euclidean one over the wrench components (N and N m alike). When
    T^+ w is within the limits it is a fixed point (the gradient vanishes), so the result is
    exact. Soft mode replaces the projection by the soft clip.

    **Returns:** thrusts, shape (m,), within the limits.
    """
    _check_inputs("allocate_box_lsq", T, u_min, u_max)
    step = 1.0 / jnp.sum(T * T)
    x0 = allocate_clipped(T, w, u_min, u_max, sharpness)

    def body(_, c):
        x, y, t = c
        x_new = saturate(y - step * (T.T @ (T @ y - w)), u_min, u_max, sharpness)
        t_new = 0.5 * (1.0 + jnp.sqrt(1.0 + 4.0 * t * t))
        return x_new, x_new + ((t - 1.0) / t_new) * (x_new - x), t_new

    # A fixed trip count: lowered to a scan, so reverse-mode differentiable.
    x, _, _ = jax.lax.fori_loop(0, n_iter, body, (x0, x0, jnp.ones((), x0.dtype)))
    return x


def allocate(allocation: str, T, w, u_min, u_max, n_iter: int, sharpness=None):
    """Dispatch on the static method name (one of `ALLOCATIONS`).

    **Returns:** thrusts, shape (m,), within the limits.
    """
    if allocation == "clip":
        return allocate_clipped(T, w, u_min, u_max, sharpness)
    if allocation == "redistributed":
        return allocate_redistributed(T, w, u_min, u_max, n_iter, sharpness)
    if allocation == "box_lsq":
        return allocate_box_lsq(T, w, u_min, u_max, n_iter, sharpness)
    raise ValueError(f"allocation = {allocation!r}: must be one of {ALLOCATIONS}")
