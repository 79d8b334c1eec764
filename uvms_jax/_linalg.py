"""Small dense products written as broadcast-multiply-and-sum.

On CPU, XLA runs every ``dot`` as its own kernel, while elementwise products and
reductions fuse into a few loops; the kinematics and dynamics here are made of many
3x3 .. 16x16 products, where the fused form is several times faster (and it is what
``vmap`` batches best). Use these on the hot path; the results equal ``jnp.einsum``.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["einsum", "mm", "mv", "mtv"]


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
