"""Sparse grid structure of a point cloud with static shapes: cells, 3x3x3 neighbour maps and pooling runs.

This is what a sparse-convolution library (spconv, MinkowskiEngine) provides, rebuilt from sorting:

- **cells**: points are grouped by their integer grid key; cell ids are the ranks of the distinct keys
  in sorted order (so they do not depend on the order of the input points), at most N cells;
- **neighbour map**: for each point and each of the 27 offsets of a 3x3x3 stencil, the id of the
  neighbouring cell, found by ``jnp.searchsorted`` in the sorted keys, and whether it exists. A
  submanifold convolution then gathers cell features along this map and multiplies by per-offset
  weights (:mod:`mjx_iad.model.backbone`);
- **pooling runs**: the points sorted along the z-order curve and cut into runs of ``stride``
  consecutive points. Because the z-order curve visits every octree cell in one stretch, a run lies
  in one coarse cell or a few adjacent ones; unlike unique-cell pooling, every level keeps a static
  size N / stride**s without padding or masks, and with no host synchronisation.

One cloud per call (vmap for batches); the cell coordinates come from
:func:`mjx_iad.model.serialization.grid_coordinates`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_iad.model import serialization

# (27, 3) offsets of the 3x3x3 stencil, x slowest; index 13 is the centre.
STENCIL = (
    np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), axis=-1).reshape(-1, 3).astype(np.int32)
)


@struct.dataclass
class Neighbourhood:
    """Cells of one cloud and their 3x3x3 neighbour map (indices are cell ids in [0, N))."""

    cell: jax.Array  # (N,) int32 cell id of each point
    count: jax.Array  # (N,) float32 points per cell id (0 for unused ids)
    neighbours: jax.Array  # (N, 27) int32 cell id of each stencil offset (0 where absent)
    valid: jax.Array  # (N, 27) bool the neighbouring cell holds points
    cell_neighbours: jax.Array  # (N, 27) int32 the neighbour map per cell id (its points share it)
    cell_valid: jax.Array  # (N, 27) bool per cell id (False for unused ids)


def cell_key(grid: jax.Array, depth: int) -> jax.Array:
    """(..., 3) int32 cell coordinates in [0, 2**depth) -> (...,) int32 keys (x, y, z bit fields)."""
    return (grid[..., 0] << (2 * depth)) | (grid[..., 1] << depth) | grid[..., 2]


def neighbourhood(grid: jax.Array, depth: int) -> Neighbourhood:
    """(N, 3) int32 cell coordinates -> cells and the 27-neighbour map of every point."""
    n = grid.shape[0]
    keys = cell_key(grid, depth)
    order = jnp.argsort(keys, stable=True)
    sorted_keys = keys[order]
    first = jnp.concatenate([jnp.ones(1, bool), sorted_keys[1:] != sorted_keys[:-1]])
    sorted_cell = (jnp.cumsum(first) - 1).astype(jnp.int32)  # (N,) cell id along the sorted keys
    cell = jnp.zeros(n, jnp.int32).at[order].set(sorted_cell)
    count = jnp.zeros(n, jnp.float32).at[cell].add(1.0)

    around = grid[:, None, :] + jnp.asarray(STENCIL)  # (N, 27, 3)
    inside = jnp.all((around >= 0) & (around < (1 << depth)), axis=-1)
    query = cell_key(jnp.clip(around, 0, (1 << depth) - 1), depth)  # (N, 27)
    at = jnp.minimum(jnp.searchsorted(sorted_keys, query.reshape(-1)), n - 1).reshape(query.shape)
    valid = inside & (sorted_keys[at] == query)
    neighbours = jnp.where(valid, sorted_cell[at], 0)

    ids = jnp.arange(n, dtype=jnp.int32)
    start = jnp.searchsorted(sorted_cell, ids, side="left")  # (N,) first sorted point; N past the last cell
    used = start < n
    first_point = order[jnp.minimum(start, n - 1)]  # (N,) a point of each cell id: its neighbour row
    return Neighbourhood(
        cell=cell,
        count=count,
        neighbours=neighbours,
        valid=valid,
        cell_neighbours=jnp.where(used[:, None], neighbours[first_point], 0),
        cell_valid=used[:, None] & valid[first_point],
    )


def cell_mean(features: jax.Array, cells: Neighbourhood) -> jax.Array:
    """(N, C) per-point features -> (N, C) mean feature of each cell id (0 for unused ids)."""
    # float32 accumulation: exact enough in bfloat16 compute, and native atomics on a GPU
    total = jnp.zeros(features.shape, jnp.float32).at[cells.cell].add(features.astype(jnp.float32))
    return (total / jnp.maximum(cells.count, 1.0)[:, None]).astype(features.dtype)


@struct.dataclass
class Pooling:
    """How the points of one level merge into the next (coarser) level."""

    order: jax.Array  # (N,) int32 points along the z-order curve; run j is order[j*stride:(j+1)*stride]
    parent: jax.Array  # (N,) int32 coarse point of each fine point
    inverse: jax.Array  # (N,) int32 position of each fine point along the curve: parent = inverse // stride
    xyz: jax.Array  # (N / stride, 3) coarse points: the mean of their run (metres)


def pooling_runs(xyz: jax.Array, grid_size: float, stride: int, depth: int) -> Pooling:
    """(N, 3) points -> their pooling into N / stride coarse points (N must be a multiple of ``stride``).

    The mean of the coarse points equals the mean of the fine points, so every level's grid is
    centred on the same point.
    """
    n = xyz.shape[0]
    codes = serialization.z_order_code(serialization.grid_coordinates(xyz, grid_size, depth), depth)
    order = jnp.argsort(codes, stable=True).astype(jnp.int32)
    inverse = serialization.inverse_permutation(order)
    coarse = xyz[order].reshape(n // stride, stride, 3).mean(axis=1)
    return Pooling(order=order, parent=inverse // stride, inverse=inverse, xyz=coarse)
