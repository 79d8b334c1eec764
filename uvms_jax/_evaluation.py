"""The one choice between the two evaluations of the model, and the one place it is read.

The body-level physics is written once (`uvms_jax.dynamics._wrenches`,
`uvms_jax.kinematics._entries.clik_law`); it is evaluated in one of two forms:

- ``"jacobian"``: the kinematics as arrays (body Jacobians, J_b_dot by forward-mode AD),
  few and larger XLA kernels, LAPACK solves: the faster form for one state;
- ``"recursive"``: the outward Newton-Euler recursion entry by entry with the structural
  zeros dropped and unrolled Cholesky solves, no LAPACK call: the faster form under
  ``vmap`` over many states (each entry becomes one contiguous batch array).

``SimConfig.dynamics_method`` may also be ``"auto"``: `resolve_method` picks "recursive"
for batches of at least `AUTO_BATCH` members and "jacobian" otherwise.
"""

from __future__ import annotations

__all__ = ["DYNAMICS_METHODS", "AUTO_BATCH", "check_method", "resolve_method", "calls_lapack"]

#: The two evaluations of Eq. (13) and of the CLIKA.
DYNAMICS_METHODS = ("jacobian", "recursive")

#: Batch size from which ``"auto"`` picks the recursive evaluation.
AUTO_BATCH = 64


def check_method(method, name: str = "method") -> str:
    """Raise ``ValueError`` naming `name` unless `method` is one of `DYNAMICS_METHODS`."""
    if method not in DYNAMICS_METHODS:
        raise ValueError(f"{name} = {method!r}: allowed values are {DYNAMICS_METHODS}")
    return method


def resolve_method(method: str, batch: int = 1) -> str:
    """The evaluation to use: `method` itself, or for ``"auto"`` "recursive" when `batch`
    (the number of members simulated together) is at least `AUTO_BATCH`, else "jacobian"."""
    if method == "auto":
        return "recursive" if batch >= AUTO_BATCH else "jacobian"
    return check_method(method, "dynamics_method")


def calls_lapack(method: str, batch: int = 1) -> bool:
    """Whether the evaluation calls LAPACK routines: the Jacobian form solves with LU and
    takes sigma_min from an SVD; the recursive form calls none. Batched LAPACK calls split
    over XLA's thread pool, and on a CPU split into several devices those splits can wait
    on each other for ever (seen with jaxlib 0.10.2), so only the recursive form is safe to
    shard there at any batch size. `batch`: the members simulated together (resolves
    ``"auto"``)."""
    return resolve_method(method, batch) == "jacobian"
