"""The small-vector algebra in two representations, so that each formula is written once.

Pinocchio writes each algorithm once and gets its other evaluations from the scalar type;
here the body-level physics (`uvms_jax.dynamics._wrenches`) and the CLIKA law
(`uvms_jax.kinematics._entries.clik_law`) are written once against a namespace of vector
operations, and the two evaluations pass their own:

- `ARRAY`: a 3- or 6-vector is an array whose last axis holds the entries (any leading
  axes: bodies, quadrature points); the operations are those of `jax.numpy`, so the array
  evaluation compiles to the same few, large kernels as hand-written array code;
- `ENTRIES`: a vector is a tuple of entries (`uvms_jax._scalar`), an entry an array or a
  Python constant, so structural zeros drop out at trace time and, under ``vmap``, every
  entry is one contiguous batch array.
"""

from __future__ import annotations

import jax.numpy as jnp

from . import _linalg as L
from . import _scalar as S

__all__ = ["ARRAY", "ENTRIES"]


class _Array:
    """Vectors as arrays with the entries on the last axis."""

    name = "array"

    @staticmethod
    def lin(V):
        return V[..., :3]

    @staticmethod
    def ang(V):
        return V[..., 3:]

    @staticmethod
    def cat(a, b):
        return jnp.concatenate([a, b], -1)

    @staticmethod
    def add(a, b):
        return a + b

    @staticmethod
    def sub(a, b):
        return a - b

    @staticmethod
    def mul(a, b):
        """Entry by entry."""
        return a * b

    @staticmethod
    def abs(a):
        return jnp.abs(a)

    @staticmethod
    def scale(s, v):
        """A scalar (or one scalar per leading index) times a vector."""
        return s * v if jnp.ndim(s) == 0 else jnp.asarray(s)[..., None] * v

    @staticmethod
    def cross(a, b):
        return jnp.cross(a, b)

    @staticmethod
    def dot(a, b):
        return jnp.sum(a * b, -1)

    @staticmethod
    def normal_part(v, e):
        """The part of v normal to the unit axis e: v - (v . e) e."""
        return v - jnp.sum(v * e, -1, keepdims=True) * e

    @staticmethod
    def mv(A, x):
        return L.mv(A, x)

    @staticmethod
    def mtv(A, x):
        return L.mv(A.T, x)

    @staticmethod
    def mm(A, B):
        return L.mm(A, B)

    @staticmethod
    def vector(x):
        """A parameter vector (an array, entries on the last axis) in this representation."""
        return jnp.asarray(x)

    @staticmethod
    def matrix(rows, like):
        """A (..., m, k) array from m rows of k entries (structural constants broadcast to `like`)."""
        return jnp.stack([S.join(r, like) for r in rows], -2)

    @staticmethod
    def block(M, rows, cols):
        """``M[rows, cols]`` over the last two axes (a slice or an index each)."""
        return M[..., rows, cols]

    @staticmethod
    def barrier(tree):
        """Nothing to materialise: the array evaluation leaves fusion to XLA."""
        return tree

    @staticmethod
    def gram(J, damping):
        """J J^T + damping^2 I."""
        return L.mm(J, J.T) + (damping**2) * jnp.eye(J.shape[0], dtype=J.dtype)


class _Entries:
    """Vectors as tuples of entries (`uvms_jax._scalar`), matrices as tuples of rows."""

    name = "entries"

    @staticmethod
    def lin(V):
        return tuple(V[:3])

    @staticmethod
    def ang(V):
        return tuple(V[3:])

    @staticmethod
    def cat(a, b):
        return tuple(a) + tuple(b)

    add = staticmethod(S.vadd)
    sub = staticmethod(S.vsub)

    @staticmethod
    def mul(a, b):
        """Entry by entry."""
        return tuple(S.mul(x, y) for x, y in zip(a, b))

    @staticmethod
    def abs(a):
        return tuple(jnp.abs(x) for x in a)

    scale = staticmethod(S.vscale)
    cross = staticmethod(S.cross)
    dot = staticmethod(S.dot)

    @staticmethod
    def normal_part(v, e):
        """(I - e e^T) v, with the structural zeros of a constant axis e dropped."""
        P = tuple(tuple(S.sub(1.0 if i == j else 0.0, S.mul(e[i], e[j])) for j in range(3)) for i in range(3))
        return S.mv(P, v)

    mv = staticmethod(S.mv)
    mtv = staticmethod(S.mtv)
    mm = staticmethod(S.mm)
    vector = staticmethod(S.split)

    @staticmethod
    def matrix(rows, like):
        """Rows of entries are already this representation's matrix."""
        del like
        return tuple(tuple(r) for r in rows)

    @staticmethod
    def block(M, rows, cols):
        """``M[rows, cols]`` of the rows of M (a slice or an index each)."""
        if isinstance(rows, int):
            return M[rows][cols]
        return tuple(tuple(r[cols]) if isinstance(cols, slice) else r[cols] for r in M[rows])

    barrier = staticmethod(S.barrier)

    @staticmethod
    def gram(J, damping):
        """Rows of the lower triangle of J J^T + damping^2 I."""
        lam2 = S.mul(damping, damping)
        n = len(J)
        return [[S.add(S.dot(J[i], J[k]), lam2 if i == k else 0.0) for k in range(i + 1)] for i in range(n)]


#: Vectors as arrays (the Jacobian form).
ARRAY = _Array()
#: Vectors as tuples of entries (the recursive form).
ENTRIES = _Entries()
