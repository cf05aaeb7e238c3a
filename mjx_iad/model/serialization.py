"""Point cloud serialization: grid cells and their z-order / Hilbert codes, as in PTv3 (Wu et al., 2024).

A cloud is quantised into cubic cells of ``grid_size`` metres around the mean of its points (so codes do
not depend on where the object sits in the camera frame, about 5 m away), ``depth`` bits per axis: cell
coordinates lie in [0, 2**depth) with the mean at the centre of the cube, and points further than
``2**(depth - 1) * grid_size`` from the mean are clipped onto the cube's faces. Codes interleave
``3 * depth <= 30`` bits, so they fit uint32. Sorting the points by a code (a space-filling curve) gives
a 1-D sequence in which neighbours in the sequence are neighbours in space.

Orders: ``z`` (Morton), ``hilbert`` (Skilling's transpose algorithm), and their ``-trans`` variants with
x and y swapped before encoding. Ties (points in one cell) keep their input order (stable sort). Every
function works on one cloud with static shapes; ``jax.vmap`` batches clouds.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp

from mjx_iad.model.config import MAX_SERIALIZATION_DEPTH, ORDERS


def grid_coordinates(xyz: jax.Array, grid_size: float, depth: int = MAX_SERIALIZATION_DEPTH) -> jax.Array:
    """(N, 3) metres -> (N, 3) int32 cell coordinates in [0, 2**depth), the cloud's mean at 2**(depth - 1)."""
    centred = xyz - jnp.mean(xyz, axis=0)
    cells = jnp.floor(centred / grid_size).astype(jnp.int32) + (1 << (depth - 1))
    return jnp.clip(cells, 0, (1 << depth) - 1)


def _spread_bits(v: jax.Array) -> jax.Array:
    """uint32 with 10 significant bits -> the same bits at positions 0, 3, 6, ... (room for 2 more axes)."""
    v = v & jnp.uint32(0x3FF)
    v = (v | (v << 16)) & jnp.uint32(0x030000FF)
    v = (v | (v << 8)) & jnp.uint32(0x0300F00F)
    v = (v | (v << 4)) & jnp.uint32(0x030C30C3)
    return (v | (v << 2)) & jnp.uint32(0x09249249)


def _interleave(a: jax.Array, b: jax.Array, c: jax.Array) -> jax.Array:
    """Three uint32 words -> one code whose bit triples are (a, b, c) from the most significant."""
    return (_spread_bits(a) << 2) | (_spread_bits(b) << 1) | _spread_bits(c)


def z_order_code(grid: jax.Array, depth: int = MAX_SERIALIZATION_DEPTH) -> jax.Array:
    """(..., 3) int cell coordinates -> (...,) uint32 Morton codes (x bits most significant in each triple)."""
    del depth  # interleaving does not depend on it (high bits are zero)
    g = grid.astype(jnp.uint32)
    return _interleave(g[..., 0], g[..., 1], g[..., 2])


def hilbert_code(grid: jax.Array, depth: int = MAX_SERIALIZATION_DEPTH) -> jax.Array:
    """(..., 3) int cell coordinates in [0, 2**depth) -> (...,) uint32 Hilbert codes.

    Skilling (2004), "Programming the Hilbert curve": the axes are turned into the curve's transposed
    index by undoing the excess work level by level (a reflection of axis 0 or an exchange with axis
    i), then Gray-decoded; the transposed bits interleave into the index. Consecutive codes over the
    full cube are face-adjacent cells. The loops run over the static depth and axes (trace time).
    """
    x = [grid[..., i].astype(jnp.uint32) for i in range(3)]
    q = 1 << (depth - 1)
    while q > 1:
        p = jnp.uint32(q - 1)
        for i in range(3):
            high = (x[i] & jnp.uint32(q)) != 0
            if i == 0:
                x[0] = jnp.where(high, x[0] ^ p, x[0])
            else:
                t = (x[0] ^ x[i]) & p
                x[0], x[i] = jnp.where(high, x[0] ^ p, x[0] ^ t), jnp.where(high, x[i], x[i] ^ t)
        q >>= 1
    x[1] = x[1] ^ x[0]
    x[2] = x[2] ^ x[1]
    t = jnp.zeros_like(x[0])
    q = 1 << (depth - 1)
    while q > 1:
        t = jnp.where((x[2] & jnp.uint32(q)) != 0, t ^ jnp.uint32(q - 1), t)
        q >>= 1
    return _interleave(x[0] ^ t, x[1] ^ t, x[2] ^ t)


def encode(grid: jax.Array, order: str, depth: int = MAX_SERIALIZATION_DEPTH) -> jax.Array:
    """(..., 3) cell coordinates -> (...,) uint32 codes of the named order (one of ``ORDERS``)."""
    if order not in ORDERS:
        raise ValueError(f"unknown serialization order {order!r}; use one of {ORDERS}")
    if order.endswith("-trans"):
        grid = grid[..., jnp.array([1, 0, 2])]
    curve = z_order_code if order.startswith("z") else hilbert_code
    return curve(grid, depth)


def inverse_permutation(order: jax.Array) -> jax.Array:
    """(..., N) permutations -> (..., N) inverses: inverse[order[j]] = j."""
    n = order.shape[-1]
    rows = order.reshape(-1, n)
    ranks = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32), rows.shape)
    inverse = jax.vmap(lambda o, r: jnp.zeros(n, jnp.int32).at[o].set(r))(rows, ranks)
    return inverse.reshape(order.shape)


def sort_by_codes(codes: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(O, N) codes -> (order (O, N) int32, inverse (O, N) int32); stable, so ties keep the input order."""
    order = jnp.argsort(codes, axis=-1, stable=True).astype(jnp.int32)
    return order, inverse_permutation(order)


def serialize_grid(grid: jax.Array, orders: Sequence[str] = ORDERS, depth: int = MAX_SERIALIZATION_DEPTH):
    """(N, 3) cell coordinates -> (codes (O, N) uint32, order (O, N) int32, inverse (O, N) int32).

    ``xyz[order[o]]`` is the cloud along curve o; ``inverse[o][i]`` is point i's position along it.
    """
    codes = jnp.stack([encode(grid, o, depth) for o in orders])
    order, inverse = sort_by_codes(codes)
    return codes, order, inverse


def serialize(
    xyz: jax.Array, grid_size: float, orders: Sequence[str] = ORDERS, depth: int = MAX_SERIALIZATION_DEPTH
) -> tuple[jax.Array, jax.Array]:
    """(N, 3) points (metres, any frame) -> (order (O, N) int32 permutations, inverse (O, N) int32)."""
    _, order, inverse = serialize_grid(grid_coordinates(xyz, grid_size, depth), orders, depth)
    return order, inverse
