"""Small dense products written as broadcast-multiply-and-sum.

On CPU, XLA runs every ``dot`` as its own kernel, while elementwise products and
reductions fuse into a few loops; the kinematics and dynamics here are made of many
3x3 .. 16x16 products, where the fused form is several times faster (and it is what
``vmap`` batches best). Use these on the hot path; the results equal ``jnp.einsum``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["einsum", "mm", "mv", "mtv", "eigvalsh_jacobi"]


def einsum(spec: str, *ops):
    """``jnp.einsum`` for explicit specs (``"ab,kbn->kan"``) by broadcasting, no dots."""
    ins, out = spec.replace(" ", "").split("->")
    ins = ins.split(",")
    if len(ins) != len(ops):
        raise ValueError(f"einsum {spec!r}: {len(ops)} operands for {len(ins)} inputs")
    contracted = sorted(set("".join(ins)) - set(out))
    order = list(out) + contracted
    terms = []
    for sub, op in zip(ins, ops):
        op = jnp.asarray(op)
        if len(set(sub)) != len(sub) or op.ndim != len(sub):
            raise ValueError(f"einsum {spec!r}: operand subscripts {sub!r} do not fit shape {op.shape}")
        present = [c for c in order if c in sub]
        op = jnp.transpose(op, [sub.index(c) for c in present])
        shape = [op.shape[present.index(c)] if c in sub else 1 for c in order]
        terms.append(op.reshape(shape))
    prod = terms[0]
    for t in terms[1:]:
        prod = prod * t
    if contracted:
        prod = jnp.sum(prod, axis=tuple(range(len(out), len(order))))
    return prod


def mm(A, B):
    """Matrix product A @ B over the last two axes (broadcast batch axes)."""
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def mv(A, x):
    """Matrix-vector product A @ x."""
    return jnp.sum(A * x[..., None, :], axis=-1)


def mtv(A, x):
    """A^T @ x."""
    return jnp.sum(A * x[..., :, None], axis=-2)


def eigvalsh_jacobi(A, sweeps: int = 8):
    """Eigenvalues of a small symmetric matrix A (..., n, n), ascending, by cyclic Jacobi
    rotations (Golub and Van Loan, Algorithm 8.5.3) with a fixed number of sweeps.

    Written with elementwise operations only: no LAPACK call, so it batches under ``vmap``
    without the batched ``syevd``/``gesdd`` custom calls (which, on a CPU split into several
    XLA devices, can wait forever on each other's thread-pool tasks). Each rotation zeroes
    A[p, q] exactly in exact arithmetic; convergence is quadratic, and 8 sweeps bring the
    off-diagonal norm of a 6 x 6 matrix to rounding level. Not meant for gradients (the
    rotation angles are not differentiated through at repeated eigenvalues).
    """
    A = jnp.asarray(A)
    n = A.shape[-1]
    if A.shape[-2] != n:
        raise ValueError(f"eigvalsh_jacobi: A must be square, got shape {A.shape}")

    def sweep(_, stacked):
        rows = [[stacked[..., i, j] for j in range(n)] for i in range(n)]
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = rows[p][q]
                small = apq == 0
                tau = (rows[q][q] - rows[p][p]) / (2.0 * jnp.where(small, 1.0, apq))
                t = jnp.where(small, 0.0, jnp.sign(tau + (tau == 0)) / (jnp.abs(tau) + jnp.sqrt(1.0 + tau * tau)))
                c = 1.0 / jnp.sqrt(1.0 + t * t)
                s = t * c
                # A <- G^T A G with G the rotation in the (p, q) plane
                col_p = [c * rows[k][p] - s * rows[k][q] for k in range(n)]
                col_q = [s * rows[k][p] + c * rows[k][q] for k in range(n)]
                for k in range(n):
                    rows[k][p], rows[k][q] = col_p[k], col_q[k]
                row_p = [c * rows[p][k] - s * rows[q][k] for k in range(n)]
                row_q = [s * rows[p][k] + c * rows[q][k] for k in range(n)]
                rows[p], rows[q] = row_p, row_q
        return jnp.stack([jnp.stack(r, -1) for r in rows], -2)

    # one sweep is written out, the sweeps are a loop: the program holds the rotations once
    A = jax.lax.fori_loop(0, sweeps, sweep, A)
    return jnp.sort(jnp.diagonal(A, axis1=-2, axis2=-1), axis=-1)
