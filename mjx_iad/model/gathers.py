"""Index operations of the point backbone whose gradients are gathers, not scatters.

The backbone moves features along index maps: permutations (serialization orders, pooling runs),
points to their grid cell and back (cell means), and the 3x3x3 neighbour map of the CPE. Left to
autodiff, the transpose of every gather is a scatter-add, which on a GPU is a kernel of atomic adds
(with 27 writers per cell for the neighbour map, and in bfloat16); the step of the ``base`` model ran
an order of magnitude below its memory roofline (``bench/RESULTS.md``). Each map here has a known
structure that makes its transpose a gather too:

- a permutation's transpose is its inverse permutation;
- a run broadcast (coarse point -> the ``stride`` fine points of its run) transposes to a sum over
  each run of the points in run order;
- the neighbour map is symmetric: if cell c' is cell c's neighbour at stencil offset k, then c is c''s
  neighbour at the opposite offset 26 - k, so the transpose gathers the cotangent rows of the
  neighbours at the mirrored offsets.

The cell means themselves stay one float32 scatter-add of the points into their cells
(:func:`mjx_iad.model.grid.cell_mean`), whose transpose is already a gather, and its broadcast back to
the points one gather: one writer per point, not 27. Every function takes one cloud (vmap for
batches) and matches the autodiff of the plain gather to rounding (``tests/test_model.py``). Index
arguments get no cotangent.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


@jax.custom_vjp
def permute(x: jax.Array, order: jax.Array, inverse: jax.Array) -> jax.Array:
    """(M, C) features and an (M,) permutation with its inverse -> x[order] (M, C)."""
    return x[order]


def _permute_fwd(x, order, inverse):
    return x[order], (order, inverse)


def _permute_bwd(residuals, g):
    order, inverse = residuals
    return permute(g, inverse, order), None, None


permute.defvjp(_permute_fwd, _permute_bwd)


@jax.custom_vjp
def run_broadcast(coarse: jax.Array, order: jax.Array, parent: jax.Array) -> jax.Array:
    """(M / s, C) coarse features -> (M, C) fine ones, coarse[parent]; fine point ``order[j]`` belongs to
    run ``j // s`` (:class:`mjx_iad.model.grid.Pooling`)."""
    return coarse[parent]


def _run_broadcast_fwd(coarse, order, parent):
    return coarse[parent], (order, parent, coarse.shape[0])


def _run_broadcast_bwd(residuals, g):
    order, parent, runs = residuals
    summed = g[order].reshape(runs, -1, g.shape[-1]).sum(axis=1, dtype=jnp.float32)  # (M / s, C)
    return summed.astype(g.dtype), None, None


run_broadcast.defvjp(_run_broadcast_fwd, _run_broadcast_bwd)


def _stencil_gather(values, neighbours, valid):
    return values[neighbours] * valid[..., None].astype(values.dtype)


@jax.custom_vjp
def stencil_gather(values: jax.Array, neighbours: jax.Array, valid: jax.Array) -> jax.Array:
    """(M, C) per-cell-id values -> (M, 27, C): each cell's 3x3x3 neighbours (zero where absent).

    ``neighbours`` / ``valid`` (M, 27) are the cell-level map (``Neighbourhood.cell_neighbours`` /
    ``cell_valid``), whose symmetry gives the transpose.
    """
    return _stencil_gather(values, neighbours, valid)


def _stencil_gather_fwd(values, neighbours, valid):
    return _stencil_gather(values, neighbours, valid), (neighbours, valid)


def _stencil_gather_bwd(residuals, g):
    neighbours, valid = residuals
    m, k, c = g.shape
    mirrored = g[:, ::-1].reshape(m * k, c)  # row c*27 + k holds g[c, 26 - k]
    rows = neighbours * k + jnp.arange(k, dtype=neighbours.dtype)  # (M, 27)
    picked = mirrored[rows] * valid[..., None].astype(g.dtype)  # (M, 27, C): g[nb(c, k), 26 - k]
    return picked.sum(axis=1, dtype=jnp.float32).astype(g.dtype), None, None


stencil_gather.defvjp(_stencil_gather_fwd, _stencil_gather_bwd)
