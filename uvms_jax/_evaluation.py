"""The one choice between the two evaluations of the model, and the one place it is read.

The body-level physics is written once (`uvms_jax.dynamics._wrenches`,
`uvms_jax.kinematics._entries.clik_law`); it is evaluated in one of two forms:

- ``"jacobian"``: the kinematics as arrays (body Jacobians, J_b_dot by forward-mode AD),
  few and larger XLA kernels, LAPACK solves: the faster form for one state;
- ``"recursive"``: the outward Newton-Euler recursion entry by entry with the structural
  zeros dropped and unrolled Cholesky solves, no LAPACK call: the faster form under
  ``vmap`` over many states (each entry becomes one contiguous batch array).

The choice is one static field of the model, ``UVMSParams.evaluation``, and the physics
reads it through one predicate, `is_recursive` (as MJX reads ``Model.opt.jacobian``). A
closed loop sets it on its model and plant from ``Loop.evaluation``, which may also be
``"auto"``: `resolve_method` picks "recursive" for batches of at least `AUTO_BATCH`
members and "jacobian" otherwise.

A batch of members runs in one of two ways (`batch_mode`, `over_batch`): ``"vmap"``, one
program vectorised over the batch, or ``"map"``, the one-member program applied to the
members in turn (``jax.lax.map``). On a CPU the Jacobian form is mapped: vectorised, its
small array operations and batched LAPACK calls cost 1.5-2.5x a loop over the members,
while mapped each member runs its own program and its numbers equal an unbatched call's.

With several devices (GPUs, or the host CPU split into XLA devices,
`uvms_jax.runtime.force_cpu_devices`) the batch axis is split over a one-axis mesh named
``"batch"`` (`batch_mesh`, `sharded_over_batch`, `place_on_mesh`): each device runs its
members in the batch mode above. The split program is compiled apart from the unsplit
one, so its members agree with the unsplit ones to rounding (the sweep tests find them
bitwise at XLA's optimisation level 0).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = [
    "DYNAMICS_METHODS",
    "AUTO_BATCH",
    "LOOP_EVALUATIONS",
    "BATCH_MODES",
    "check_method",
    "is_recursive",
    "with_evaluation",
    "resolve_method",
    "calls_lapack",
    "batch_mode",
    "over_batch",
    "batch_mesh",
    "sharded_over_batch",
    "place_on_mesh",
    "batched_like",
]

#: The two evaluations of Eq. (13) and of the CLIKA.
DYNAMICS_METHODS = ("jacobian", "recursive")

#: The values of a loop's evaluation (``Loop.evaluation``, ``SimConfig.dynamics_method``):
#: one of the two, or "auto" (`resolve_method`).
LOOP_EVALUATIONS = ("auto", *DYNAMICS_METHODS)

#: Batch size from which ``"auto"`` picks the recursive evaluation.
AUTO_BATCH = 64


def check_method(evaluation, name: str = "evaluation") -> str:
    """Raise ``ValueError`` naming `name` unless `evaluation` is one of `DYNAMICS_METHODS`."""
    if evaluation not in DYNAMICS_METHODS:
        raise ValueError(f"{name} = {evaluation!r}: allowed values are {DYNAMICS_METHODS}")
    return evaluation


def is_recursive(params) -> bool:
    """The one predicate of the evaluation: whether `params` (a `UVMSParams`) is evaluated
    in the recursive form (``params.evaluation == "recursive"``, a static field)."""
    return params.evaluation == "recursive"


def with_evaluation(params, evaluation: str):
    """`params` evaluated in `evaluation` ("jacobian" or "recursive"): the same leaves with
    the static field ``evaluation`` set (`params` itself when it already is)."""
    check_method(evaluation, "evaluation")
    return params if params.evaluation == evaluation else dataclasses.replace(params, evaluation=evaluation)


def batched_like(tree, *refs):
    """`tree`, bitwise unchanged, carrying the batch axis of any of `refs` that has one
    under ``jax.vmap``.

    Each leaf becomes ``where(flag, leaf, leaf)`` on a flag read from every leaf of `refs`;
    no arithmetic touches the values, and in an unbatched program XLA folds the select
    away. What it is for: JAX batches a ``lax.scan`` body once per round of a fixpoint
    until the set of batched carries stops growing, so a carry that starts unbatched (a
    controller state of zeros from shared gains, an integrator's zero stages) but leaves
    the body batched makes the whole body be batched again, in every scan it is nested
    in. Starting the carries as batched as they end keeps it to one round.
    """
    firsts = [jnp.ravel(x)[:1] for x in jax.tree_util.tree_leaves(refs) if np.size(x)]
    if not firsts:
        return tree
    flag = jnp.any(jnp.concatenate([x == x for x in firsts]))
    return jax.tree_util.tree_map(lambda x: jnp.where(flag, x, x), tree)


def resolve_method(evaluation: str, batch: int = 1) -> str:
    """The evaluation to use: `evaluation` itself, or for ``"auto"`` "recursive" when `batch`
    (the number of members simulated together) is at least `AUTO_BATCH`, else "jacobian"."""
    if evaluation == "auto":
        return "recursive" if batch >= AUTO_BATCH else "jacobian"
    return check_method(evaluation, "evaluation")


def calls_lapack(evaluation: str, batch: int = 1) -> bool:
    """Whether the evaluation calls LAPACK routines: the Jacobian form solves with LU and
    takes sigma_min from an SVD; the recursive form calls none. Batched LAPACK calls split
    over XLA's thread pool, and on a CPU split into several devices those splits can wait
    on each other for ever (seen with jaxlib 0.10.2); the library's own batches of the
    Jacobian form make only unbatched calls there (`batch_mode` maps them on a CPU), a
    hand-written ``jax.vmap`` of it does not. `batch`: the members simulated together
    (resolves ``"auto"``)."""
    return resolve_method(evaluation, batch) == "jacobian"


#: The two ways a batch runs: vectorised (``jax.vmap``) or member by member (``jax.lax.map``).
BATCH_MODES = ("vmap", "map")


def batch_mode(evaluation: str, batch: int = 1, platform: str | None = None) -> str:
    """How a batch of `batch` members of the evaluation `evaluation` runs on `platform`
    (default ``jax.default_backend()``): ``"map"`` for the Jacobian form on a CPU (see the
    module docstring; measured at batches 16 and 32 against a loop of unbatched calls), and
    ``"vmap"`` otherwise: the recursive form is written to be vectorised, and on an
    accelerator the vectorised program fills the device."""
    platform = jax.default_backend() if platform is None else platform
    return "map" if platform == "cpu" and resolve_method(evaluation, batch) == "jacobian" else "vmap"


def over_batch(fn, in_axes: tuple, mode: str):
    """`fn` over a batch, called as ``jax.vmap(fn, in_axes)`` would be: `in_axes` gives
    each positional argument's batch axis (an int) or None (shared). ``mode="vmap"`` is
    ``jax.vmap``; ``"map"`` applies `fn` to one member at a time (``jax.lax.map``) and
    stacks the outputs on a leading axis, so each member computes exactly what an
    unbatched call computes."""
    if mode not in BATCH_MODES:
        raise ValueError(f"mode = {mode!r}: allowed values are {BATCH_MODES}")
    in_axes = tuple(in_axes)
    if any(ax is not None and not isinstance(ax, int) for ax in in_axes):
        raise ValueError(f"in_axes = {in_axes!r}: each entry must be an int (the batch axis) or None")
    if mode == "vmap":
        return jax.vmap(fn, in_axes=in_axes)

    def mapped(*args):
        if len(args) != len(in_axes):
            raise ValueError(f"in_axes = {in_axes!r}: one entry per argument, got {len(args)} arguments")
        pos = [i for i, ax in enumerate(in_axes) if ax is not None]
        xs = tuple(jax.tree_util.tree_map(lambda x, ax=in_axes[i]: jnp.moveaxis(x, ax, 0), args[i]) for i in pos)

        def one(member):
            full = list(args)
            for i, x in zip(pos, member):
                full[i] = x
            return fn(*full)

        return jax.lax.map(one, xs)

    return mapped


def batch_mesh(devices=None) -> Mesh | None:
    """A one-axis mesh named ``"batch"`` over `devices` (default ``jax.local_devices()``, this
    process's: in a multi-process run each process simulates its own members); None for a
    single device."""
    devices = jax.local_devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), ("batch",)) if len(devices) > 1 else None


def _shardings(in_axes, mesh: Mesh):
    batch = NamedSharding(mesh, PartitionSpec("batch"))
    rep = NamedSharding(mesh, PartitionSpec())
    return tuple(rep if ax is None else batch for ax in in_axes), batch


def sharded_over_batch(fn, in_axes: tuple, mode: str, mesh: Mesh | None = None, compiler_options=None):
    """``jax.jit`` of `over_batch` ``(fn, in_axes, mode)``, its batch axis split over
    `mesh`'s ``"batch"`` axis (unsplit for None). Mapped, each device runs
    ``jax.lax.map`` over its own members (``jax.shard_map``); vectorised, XLA partitions the
    one program. `in_axes` entries: 0 (batched, the batch a multiple of the mesh's size)
    or None (shared, replicated); the outputs carry the batch axis first, split the same
    way. `compiler_options` are passed to ``jax.jit``."""
    body = over_batch(fn, in_axes, mode)
    if mesh is None:
        return jax.jit(body, compiler_options=compiler_options)
    if any(ax not in (0, None) for ax in in_axes):
        raise ValueError(f"in_axes = {tuple(in_axes)!r}: split over a mesh, each entry must be 0 (batched) or None (shared)")
    if mode == "map":
        # The split is shard_map's alone (no in/out shardings on the jit): reverse-mode AD
        # then passes its residuals between the two halves as it laid them out.
        specs = tuple(PartitionSpec() if ax is None else PartitionSpec("batch") for ax in in_axes)
        body = jax.shard_map(body, mesh=mesh, in_specs=specs, out_specs=PartitionSpec("batch"), check_vma=False)
        return jax.jit(body, compiler_options=compiler_options)
    ins, out = _shardings(in_axes, mesh)
    return jax.jit(body, in_shardings=ins, out_shardings=out, compiler_options=compiler_options)


def place_on_mesh(args, in_axes: tuple, mesh: Mesh | None):
    """Lay `args` out as `sharded_over_batch` expects: batched arguments (axis 0) split
    along the mesh's ``"batch"`` axis, shared ones (None) replicated; unchanged for None."""
    if mesh is None:
        return tuple(args)
    ins, _ = _shardings(in_axes, mesh)
    return tuple(jax.device_put(a, s) for a, s in zip(args, ins))
