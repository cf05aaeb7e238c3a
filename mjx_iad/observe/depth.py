"""Point clouds from rendered RGB-D frames, as a user's depth camera gives them (the AD loop's input).

The engine's clouds (:mod:`mjx_iad.observe.pointcloud`) come from pre-sampled surface points; at
evaluation the input cloud S_0 instead comes from the camera: every object pixel of a depth image
(:class:`mjx_iad.observe.render.Frame`) is back-projected to the camera frame, its normal estimated
from the depth alone (PCA over its k nearest back-projected neighbours in 3D, as the paper does),
and N points are drawn uniformly among the object pixels (each pixel is one depth sample; uniform
over pixels is the engine's draw proportional to projected area), with repeats when fewer pixels
are valid. The result is the engine's :class:`~mjx_iad.observe.pointcloud.PointCloud`, holding
numpy arrays: camera frame (OpenCV: x right, y down, z forward), metres; RGB in [0, 1] as rendered
(lit, unlike the engine's material colours); unit normals facing the camera; ``body`` the MuJoCo
body id - 1 (the engine's index within the object; labels only, from the segmentation); ``index``
the flat pixel index ``row * W + col``. The camera pose of the frame is ``frame.r_wc``, ``frame.eye``
(world frame; :func:`cloud_to_world`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from mjx_iad.observe.camera import CameraConfig
from mjx_iad.observe.pointcloud import PointCloud
from mjx_iad.observe.render import Frame


@dataclass(frozen=True)
class DepthCloudConfig:
    neighbours: int = 16  # k of the PCA neighbourhood (the point itself included)
    # Neighbours farther than this many pixel footprints (z / focal) are dropped, so a normal at a depth
    # edge is fitted to its own surface; fewer than 3 left: the normal is the viewing ray's reverse.
    radius_pixels: float = 4.0


def backproject(depth: np.ndarray, camera: CameraConfig) -> np.ndarray:
    """(H, W) z-depth (metres, +inf = no hit) -> (H, W, 3) camera-frame points at the pixel centres."""
    h, w = depth.shape
    if (h, w) != (camera.height, camera.width):
        raise ValueError(
            f"depth image {depth.shape} does not match the camera ({camera.height}, {camera.width})"
        )
    v, u = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    f = camera.focal
    return np.stack([(u - w / 2) * depth / f, (v - h / 2) * depth / f, depth], axis=-1)


def estimate_normals(
    points: np.ndarray,
    queries: np.ndarray,
    camera: CameraConfig,
    cfg: DepthCloudConfig = DepthCloudConfig(),
    tree: cKDTree | None = None,
) -> np.ndarray:
    """(Q, 3) unit normals at ``queries`` (Q, 3) from the surface samples ``points`` (M, 3), camera frame.

    PCA of each query's k nearest samples within ``radius_pixels`` footprints: the direction of least
    variance, oriented towards the camera (n . p < 0).
    """
    tree = cKDTree(points) if tree is None else tree
    k = min(cfg.neighbours, len(points))
    radius = cfg.radius_pixels * queries[:, 2] / camera.focal  # (Q,) metres
    dist, idx = tree.query(queries, k=k)
    dist, idx = dist.reshape(len(queries), k), idx.reshape(len(queries), k)
    near = dist <= radius[:, None]  # (Q, k)
    nbr = points[np.minimum(idx, len(points) - 1)]  # (Q, k, 3)
    wsum = near.sum(axis=1)  # (Q,)
    mean = (nbr * near[..., None]).sum(axis=1) / np.maximum(wsum, 1)[:, None]
    centred = (nbr - mean[:, None]) * near[..., None]
    cov = np.einsum("qki,qkj->qij", centred, centred)  # (Q, 3, 3)
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues
    normals = vecs[..., 0]
    view = -queries / np.linalg.norm(queries, axis=-1, keepdims=True)  # towards the camera
    normals = np.where((wsum >= 3)[:, None], normals, view)
    return normals * np.where(np.sum(normals * view, axis=-1) < 0, -1.0, 1.0)[:, None]


def cloud_from_rgbd(
    frame: Frame,
    camera: CameraConfig,
    num_points: int = 4096,
    seed: int = 0,
    cfg: DepthCloudConfig = DepthCloudConfig(),
) -> PointCloud:
    """N-point cloud of the object pixels of ``frame`` (camera ``camera``), drawn with ``seed``.

    Pixels are valid where the depth is finite and the segmentation shows a body. Raises ValueError
    if no pixel is valid (the object is out of view).
    """
    xyz_image = backproject(frame.depth, camera)  # (H, W, 3)
    valid = (np.isfinite(frame.depth) & (frame.body >= 0)).reshape(-1)
    pixels = np.flatnonzero(valid)
    if len(pixels) == 0:
        raise ValueError("the frame shows no object pixel: check the camera centre / distance")
    rng = np.random.default_rng(seed)
    if len(pixels) >= num_points:
        pick = rng.choice(pixels, num_points, replace=False)
    else:  # every pixel once, the rest repeated at random (fixed N, like the engine)
        pick = np.concatenate([pixels, rng.choice(pixels, num_points - len(pixels))])
    pick = np.sort(pick)
    points = xyz_image.reshape(-1, 3)
    xyz = points[pick]
    normal = estimate_normals(points[pixels], xyz, camera, cfg)
    rgb = frame.rgb.reshape(-1, 3)[pick].astype(np.float32) / 255.0
    body = frame.body.reshape(-1)[pick] - 1
    return PointCloud(
        xyz.astype(np.float32),
        rgb,
        normal.astype(np.float32),
        body.astype(np.int32),
        pick.astype(np.int32),
        np.asarray(len(pixels), np.int32),
    )


def cloud_to_world(xyz: np.ndarray, frame: Frame) -> np.ndarray:
    """(..., 3) camera-frame points of ``frame`` -> world frame (p_w = R_wc p_c + eye)."""
    return xyz @ frame.r_wc.T + frame.eye
