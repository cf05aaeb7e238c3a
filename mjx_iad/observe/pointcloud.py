"""Partial point clouds on device: z-buffer visibility of pre-sampled surface points.

A depth camera sees the front-most surface in each pixel. We project an object's surface pool
(:mod:`mjx_iad.observe.surface`) into a ``height x width`` z-buffer (scatter-min of depth), widen
each pixel's minimum over its 3x3 neighbourhood (so sparse front samples still occlude what lies
behind them), and keep points within ``depth_tolerance`` of that depth. N points are then drawn
among the visible ones with probability proportional to their projected area (``|cos| / z^2``), as
a depth camera's pixels sample a surface (systematic resampling: points come out in pool order). Pure JAX, static shapes: vmap it over environments.

Output frame: camera (OpenCV: x right, y down, z forward), metres; normals face the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from flax import struct

from mjx_iad.observe.camera import CameraConfig, project, world_to_camera


@dataclass(frozen=True)
class PointCloudConfig:
    num_points: int = 4096  # N points per cloud
    depth_tolerance: float = 0.01  # metres behind the front-most surface that still counts (plus slope)
    dilate: int = 1  # z-buffer min-filter radius in pixels (1: 3x3)


@struct.dataclass
class PointCloud:
    xyz: jax.Array  # (N, 3) camera frame, metres
    rgb: jax.Array  # (N, 3) in [0, 1]
    normal: jax.Array  # (N, 3) camera frame, unit, facing the camera
    body: jax.Array  # (N,) int32 body index within the object (label only, not a network input)
    index: jax.Array  # (N,) int32 index into the surface pool
    num_visible: jax.Array  # () int32 visible pool points (N may repeat points when fewer are visible)

    @property
    def features(self) -> jax.Array:
        """(N, 6) RGB + normal: the network's per-point input features (paper, section 3.2)."""
        return jnp.concatenate([self.rgb, self.normal], axis=-1)


def visibility(
    points_c: jax.Array, normals_c: jax.Array, cam: CameraConfig, cfg: PointCloudConfig
) -> jax.Array:
    """(P,) bool: which camera-frame points lie on the front-most surface along their pixel's rays.

    Each pixel keeps the tangent plane of its nearest sample. Because samples are sparse, a pixel may
    hold only samples of a hidden surface; so each pixel takes the nearest of the planes of its
    (2 dilate + 1)^2 neighbours, evaluated on its own ray. A point is visible if it is no more than
    ``depth_tolerance`` behind that plane along its exact ray. Comparing against planes rather than
    depths keeps steep surfaces (large depth change per pixel) visible without letting the backs of
    thin panels through. Normals must face the camera.
    """
    h, w = cam.height, cam.width
    uv, z = project(points_c, cam)
    col = jnp.floor(uv[:, 0]).astype(jnp.int32)
    row = jnp.floor(uv[:, 1]).astype(jnp.int32)
    inside = (z > 1e-3) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    pix = jnp.where(inside, row * w + col, h * w)  # out-of-view points go to a dump slot
    # One integer scatter-min finds each pixel's nearest sample: key = quantised depth (high bits) |
    # point index (low bits). Integer atomics are native on GPUs (float min is a compare-and-swap loop)
    # and the winner's index comes with its depth, so no second scatter is needed.
    n = points_c.shape[0]
    idx_bits = max(1, (n - 1).bit_length())
    depth_levels = (1 << (31 - idx_bits)) - 1
    z_far = 2.0 * cam.distance  # depths quantise over [0, z_far]: 2 * 5 m / 2^17 = 0.08 mm at P = 16384
    zq = jnp.clip(z / z_far * depth_levels, 0, depth_levels - 1).astype(jnp.int32)
    key = jnp.where(inside, (zq << idx_bits) | jnp.arange(n, dtype=jnp.int32), jnp.iinfo(jnp.int32).max)
    best = jnp.full(h * w + 1, jnp.iinfo(jnp.int32).max, jnp.int32).at[pix].min(key)[:-1]
    winner = jnp.where(best < jnp.iinfo(jnp.int32).max, best & ((1 << idx_bits) - 1), -1)
    plane_n = jnp.where((winner >= 0)[:, None], normals_c[winner], 0.0).reshape(h, w, 3)
    plane_d = jnp.where(winner >= 0, jnp.sum(normals_c[winner] * points_c[winner], -1), 0.0).reshape(h, w)
    # Ray through every pixel centre (camera frame, z = 1).
    vv, uu = jnp.meshgrid(jnp.arange(h) + 0.5, jnp.arange(w) + 0.5, indexing="ij")
    rays = jnp.stack([(uu - w / 2) / cam.focal, (vv - h / 2) / cam.focal, jnp.ones_like(uu)], -1)  # (H, W, 3)

    def depth_on(n, d, r):  # depth of plane (n . x = d) along ray r (z component 1); inf if edge-on / empty
        nr = jnp.sum(n * r, -1)
        return jnp.where(nr < -1e-4, d / jnp.minimum(nr, -1e-4), jnp.inf)

    k = cfg.dilate
    pad_n = jnp.pad(plane_n, ((k, k), (k, k), (0, 0)))
    pad_d = jnp.pad(plane_d, ((k, k), (k, k)))
    best_z = jnp.full((h, w), jnp.inf)
    best_n, best_d = jnp.zeros((h, w, 3)), jnp.zeros((h, w))
    for dy in range(2 * k + 1):  # static unrolled loop over the neighbourhood
        for dx in range(2 * k + 1):
            n = pad_n[dy : dy + h, dx : dx + w]
            d = pad_d[dy : dy + h, dx : dx + w]
            zc = depth_on(n, d, rays)
            better = zc < best_z
            best_z = jnp.where(better, zc, best_z)
            best_n = jnp.where(better[..., None], n, best_n)
            best_d = jnp.where(better, d, best_d)
    flat_n = jnp.concatenate([best_n.reshape(-1, 3), jnp.zeros((1, 3))])[pix]
    flat_d = jnp.concatenate([best_d.reshape(-1), jnp.zeros(1)])[pix]
    z_front = depth_on(flat_n, flat_d, points_c / jnp.maximum(z, 1e-3)[:, None])
    return inside & (z <= z_front + cfg.depth_tolerance)


def systematic_sample(key: jax.Array, weights: jax.Array, n: int) -> jax.Array:
    """(n,) indices drawn with probability proportional to ``weights`` (P,) >= 0, by systematic resampling.

    One uniform draw and a binary search per sample, O(P + n log P) (a Gumbel top-k needs P random
    draws and a sort). An index with weight share s gets floor or ceil of n s copies, so there are no
    repeats while every share is below 1/n, and repeats when fewer than n points carry weight.
    Indices come out in increasing order. All-zero weights give index 0.
    """
    c = jnp.cumsum(weights)
    pos = (jax.random.uniform(key) + jnp.arange(n)) * (c[-1] / n)
    return jnp.minimum(jnp.searchsorted(c, pos, side="right"), weights.shape[0] - 1).astype(jnp.int32)


def observe(
    key: jax.Array,
    points_w: jax.Array,
    normals_w: jax.Array,
    rgb: jax.Array,
    body: jax.Array,
    r_wc: jax.Array,
    eye: jax.Array,
    cam: CameraConfig,
    cfg: PointCloudConfig,
) -> tuple[PointCloud, jax.Array]:
    """Render one partial cloud from a surface pool posed in the world.

    Args: pool arrays (P, 3)/(P,) in the world frame, camera (R_wc (3, 3), eye (3,)).
    Returns: the cloud and the (P,) visibility mask of the pool.
    """
    pc = world_to_camera(points_w, r_wc, eye)  # (P, 3)
    nc = normals_w @ r_wc  # (P, 3)
    nc = jnp.where((jnp.sum(nc * pc, axis=-1) > 0)[:, None], -nc, nc)  # face the camera
    visible = visibility(pc, nc, cam, cfg)
    z = jnp.maximum(pc[:, 2], 1e-3)
    cos = jnp.abs(jnp.sum(nc * pc, axis=-1)) / jnp.linalg.norm(pc, axis=-1)
    weight = jnp.where(visible, jnp.maximum(cos, 0.05) / z**2, 0.0)
    idx = systematic_sample(key, weight, cfg.num_points)
    cloud = PointCloud(
        pc[idx], rgb[idx], nc[idx], body[idx], idx.astype(jnp.int32), jnp.sum(visible).astype(jnp.int32)
    )
    return cloud, visible
