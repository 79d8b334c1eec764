"""Small vectors and matrices held as Python tuples of scalar arrays ("scalar style").

The recursive dynamics (`uvms_jax.dynamics._recursive`) and the entry-wise CLIKA
(`uvms_jax.kinematics._entries`) are written entry by entry: a 3-vector is
a tuple of three arrays of the same (batch) shape, a 3x3 matrix a tuple of three rows.
XLA then sees only elementwise arithmetic, which it fuses into few loops; under ``vmap``
every entry becomes one contiguous (batch,) array, so the loops vectorise over the batch
instead of over axes of length 3. Python ``0.0`` and ``1.0`` entries are structural:
`mul` and `add` skip them at trace time, so the known zeros of rotations, joint axes and
Jacobian columns cost nothing.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = [
    "is_zero",
    "mul",
    "add",
    "sub",
    "neg",
    "total",
    "unstack",
    "split",
    "join",
    "vadd",
    "vsub",
    "vscale",
    "cross",
    "dot",
    "mv",
    "mtv",
    "mm",
    "stack",
    "full_matrix",
    "sym_mv",
    "cholesky",
    "cho_solve",
    "spd_solve",
    "rate",
    "barrier",
]


def _const(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def is_zero(x) -> bool:
    """True for a structural (Python) zero."""
    return _const(x) and x == 0


def mul(a, b):
    """a * b, skipping structural zeros and ones."""
    if is_zero(a) or is_zero(b):
        return 0.0
    if _const(a) and a == 1:
        return b
    if _const(b) and b == 1:
        return a
    return a * b


def add(a, b):
    """a + b, skipping structural zeros."""
    if is_zero(a):
        return b
    if is_zero(b):
        return a
    return a + b


def neg(a):
    return 0.0 if is_zero(a) else -a


def sub(a, b):
    """a - b, skipping structural zeros."""
    if is_zero(b):
        return a
    if is_zero(a):
        return -b
    return a - b


def total(terms):
    """Sum of an iterable, skipping structural zeros."""
    out = 0.0
    for t in terms:
        out = add(out, t)
    return out


def unstack(x, n=None):
    """The entries of a 1-D array (or of the leading axis) as a tuple."""
    n = x.shape[0] if n is None else n
    return tuple(x[i] for i in range(n))


def split(x):
    """The entries of an array along its last axis, as a tuple (the other axes stay)."""
    x = jnp.asarray(x)
    return tuple(x[..., i] for i in range(x.shape[-1]))


def join(entries, like=None):
    """The inverse of `split`: stack entries on a new last axis, broadcasting them (and any
    structural constant) to a common shape; `like` sets the dtype (and a minimum shape)."""
    arrays = [e for e in entries if not _const(e)]
    if like is not None:
        arrays.append(jnp.asarray(like))
    shape = jnp.broadcast_shapes(*[jnp.shape(a) for a in arrays]) if arrays else ()
    dtype = jnp.result_type(*arrays) if arrays else jnp.result_type(float)
    return jnp.stack([jnp.broadcast_to(jnp.asarray(e, dtype), shape) for e in entries], -1)


def vadd(a, b):
    return tuple(add(x, y) for x, y in zip(a, b))


def vsub(a, b):
    return tuple(sub(x, y) for x, y in zip(a, b))


def vscale(s, a):
    return tuple(mul(s, x) for x in a)


def cross(a, b):
    """a x b for 3-tuples."""
    return (
        sub(mul(a[1], b[2]), mul(a[2], b[1])),
        sub(mul(a[2], b[0]), mul(a[0], b[2])),
        sub(mul(a[0], b[1]), mul(a[1], b[0])),
    )


def dot(a, b):
    return total(mul(x, y) for x, y in zip(a, b))


def mv(A, x):
    """A x for A a tuple of rows."""
    return tuple(dot(row, x) for row in A)


def mtv(A, x):
    """A^T x for A a tuple of rows."""
    return tuple(total(mul(A[r][c], x[r]) for r in range(len(A))) for c in range(len(A[0])))


def mm(A, B):
    """A B for tuples of rows."""
    cols = range(len(B[0]))
    return tuple(tuple(total(mul(row[k], B[k][c]) for k in range(len(B))) for c in cols) for row in A)


def stack(entries, like):
    """One array from a (nested) tuple of entries; structural constants become arrays of
    the shape and dtype of `like` (the leading axes follow the nesting)."""
    if isinstance(entries, (tuple, list)):
        return jnp.stack([stack(e, like) for e in entries])
    if _const(entries):
        return jnp.full(jnp.shape(like), entries, jnp.result_type(like))
    return jnp.broadcast_to(entries, jnp.shape(like)).astype(jnp.result_type(like))


def full_matrix(M):
    """Rows of the full symmetric matrix from the rows of its lower triangle."""
    n = len(M)
    return tuple(tuple(M[max(i, j)][min(i, j)] for j in range(n)) for i in range(n))


def sym_mv(M, x):
    """M x for a symmetric M held as the rows of its lower triangle."""
    n = len(M)
    return tuple(total(mul(M[max(i, j)][min(i, j)], x[j]) for j in range(n)) for i in range(n))


def cholesky(A):
    """Lower Cholesky factor L (rows of a lower triangle) of a symmetric positive definite A
    given as rows (only the lower triangle A[i][j], j <= i, is read)."""
    n = len(A)
    L = [[0.0] * n for _ in range(n)]
    inv_diag = [0.0] * n
    for j in range(n):
        d = sub(A[j][j], total(mul(L[j][k], L[j][k]) for k in range(j)))
        L[j][j] = jnp.sqrt(d)
        inv_diag[j] = 1.0 / L[j][j]
        for i in range(j + 1, n):
            s = sub(A[i][j], total(mul(L[i][k], L[j][k]) for k in range(j)))
            L[i][j] = mul(s, inv_diag[j])
    return L, inv_diag


def cho_solve(factor, b):
    """x with L L^T x = b from `cholesky`'s ``(L, inv_diag)``; both substitutions are
    materialised (`barrier`), so that consumers of x do not each recompute them (measured
    in `benchmarks/profile_step.py`)."""
    L, inv_diag = factor
    n = len(L)
    y = [0.0] * n
    for i in range(n):
        y[i] = mul(sub(b[i], total(mul(L[i][k], y[k]) for k in range(i))), inv_diag[i])
    y = barrier(y)  # each y_i is read by every later row (and by the jvp's tangent rows)
    x = [0.0] * n
    for i in reversed(range(n)):
        x[i] = mul(sub(y[i], total(mul(L[k][i], x[k]) for k in range(i + 1, n))), inv_diag[i])
    return barrier(tuple(x))


def spd_solve(A, b):
    """Solve A x = b for a small symmetric positive definite array A (..., n, n) by an
    unrolled Cholesky factorisation (no LAPACK call; fuses and batches under ``vmap``)."""
    A = jnp.asarray(A)
    b = jnp.asarray(b)
    n = A.shape[-1]
    rows = [[A[..., i, j] for j in range(i + 1)] for i in range(n)]
    x = cho_solve(cholesky(rows), [b[..., i] for i in range(n)])
    return jnp.stack(jnp.broadcast_arrays(*x), -1)


def rate(f, x, x_dot):
    """The rate of f along x_dot, d/dt f(x(t)) at x(t) = x with x' = x_dot, by forward-mode
    differentiation (``jax.jvp``); `x`, `x_dot` and f's value are (nested) tuples of entries.

    Structural constants stay structural: an entry of x whose rate is a structural zero is
    held fixed (not differentiated), an entry f returns as a constant has the rate 0.0, and
    with no entry moving every rate is 0.0 (f is then evaluated only for the structure of
    its value). An array entry of f's value that does not depend on the moving entries has
    a zero array as its rate.
    """
    leaves, tree = jax.tree_util.tree_flatten(x)
    rates = tree.flatten_up_to(x_dot)
    moving = [i for i, d in enumerate(rates) if not is_zero(d)]
    const_out = []

    def g(*vals):
        xs = list(leaves)
        for i, v in zip(moving, vals):
            xs[i] = v
        out, out_tree = jax.tree_util.tree_flatten(f(jax.tree_util.tree_unflatten(tree, xs)))
        const_out[:] = [out_tree, [_const(y) for y in out]]
        return out

    if not moving:
        out, out_tree = jax.tree_util.tree_flatten(f(x))
        return jax.tree_util.tree_unflatten(out_tree, [0.0] * len(out))
    primals, tangents = [], []
    for i in moving:
        a, d = jnp.asarray(leaves[i]), jnp.asarray(rates[i])
        dtype, shape = jnp.result_type(a, d), jnp.broadcast_shapes(a.shape, d.shape)
        primals.append(jnp.broadcast_to(a, shape).astype(dtype))
        tangents.append(jnp.broadcast_to(d, shape).astype(dtype))
    _, dout = jax.jvp(g, primals, tangents)
    out_tree, is_const = const_out
    return jax.tree_util.tree_unflatten(out_tree, [0.0 if c else y for c, y in zip(is_const, dout)])


def barrier(tree):
    """Materialise the array entries of a nested tuple/list (structural constants pass
    through) so that XLA computes them once.

    XLA's CPU fusion copies every elementwise producer into each consumer fusion, so a
    scalar computed once here and read by many later entries would be recomputed in all of
    them (the program, and its compile time, grow many-fold). ``optimization_barrier`` is
    removed before fusion on CPU; a product with the 2x2 identity matrix is not fused, so
    it cuts the copying at the cost of one small library call per pair of entries.
    """
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    idx = [i for i, x in enumerate(leaves) if not _const(x)]
    if not idx:
        return tree
    for start in range(0, len(idx), BARRIER_GROUP):
        group = idx[start : start + BARRIER_GROUP]
        vals = jnp.stack(jnp.broadcast_arrays(*[leaves[i] for i in group]), -1)
        eye = jnp.eye(len(group), dtype=vals.dtype)
        vals = jax.lax.dot_general(vals, eye, (((vals.ndim - 1,), (0,)), ((), ())), precision=jax.lax.Precision.HIGHEST)
        for k, i in enumerate(group):
            leaves[i] = vals[..., k]
    return jax.tree_util.tree_unflatten(treedef, leaves)


#: Entries per identity product in `barrier`. Pairs: the cost grows with the group size
#: (`benchmarks/bench_model.py` times the alternatives), and XLA rewrites a 1x1 product
#: into a fusible multiply.
BARRIER_GROUP = 2
