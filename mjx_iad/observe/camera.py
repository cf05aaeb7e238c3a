"""The observation camera: placement on the upper hemisphere, pinhole intrinsics, projections.

Conventions (used by every module that touches pixels or camera-frame points):
- World frame: Z up, metres; objects face -x (PartNet-Mobility canonical frame after its root joint).
- Camera frame: OpenCV, x right, y down, z forward (optical axis), metres.
- A camera is ``(R_wc, eye)``: R_wc (3, 3) has the camera axes as world columns; p_w = R_wc p_c + eye.
- Placement as in the paper: ``eye = center + distance * (cos(alt) cos(az), cos(alt) sin(az), sin(alt))``
  with azimuth in [120, 270] deg and altitude in [25, 40] deg, looking at the object centre.
  MuJoCo's free camera with ``azimuth = az + 180`` and ``elevation = -alt`` is the same view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp


@dataclass(frozen=True)
class CameraConfig:
    distance: float = 5.0  # units (metres here) from the object centre, as in the paper
    fovy: float = 35.0  # degrees, vertical field of view (Where2Act's camera)
    height: int = 128  # pixels of the z-buffer / rendered image
    width: int = 128
    azimuth: tuple[float, float] = (120.0, 270.0)  # degrees
    altitude: tuple[float, float] = (25.0, 40.0)  # degrees

    @property
    def focal(self) -> float:
        """Focal length in pixels (square pixels, principal point at the image centre)."""
        return 0.5 * self.height / math.tan(math.radians(self.fovy) / 2)


def eye_position(center: jax.Array, distance, azimuth_deg, altitude_deg) -> jax.Array:
    """(3,) camera position on a sphere around ``center`` (angles in degrees)."""
    az, alt = jnp.deg2rad(azimuth_deg), jnp.deg2rad(altitude_deg)
    return center + distance * jnp.stack(
        [jnp.cos(alt) * jnp.cos(az), jnp.cos(alt) * jnp.sin(az), jnp.sin(alt)]
    )


def look_at(eye: jax.Array, target: jax.Array) -> jax.Array:
    """(3, 3) R_wc of an OpenCV camera at ``eye`` looking at ``target`` with world +z up in the image."""
    z = target - eye
    z = z / jnp.linalg.norm(z)
    x = jnp.cross(z, jnp.array([0.0, 0.0, 1.0]))
    x = x / jnp.linalg.norm(x)
    y = jnp.cross(z, x)
    return jnp.stack([x, y, z], axis=1)


def sample_camera(key: jax.Array, center: jax.Array, cfg: CameraConfig) -> tuple[jax.Array, jax.Array]:
    """Random camera (R_wc (3, 3), eye (3,)) on the paper's hemisphere band around ``center``."""
    ka, kb = jax.random.split(key)
    az = jax.random.uniform(ka, (), minval=cfg.azimuth[0], maxval=cfg.azimuth[1])
    alt = jax.random.uniform(kb, (), minval=cfg.altitude[0], maxval=cfg.altitude[1])
    eye = eye_position(center, cfg.distance, az, alt)
    return look_at(eye, center), eye


def world_to_camera(points_w: jax.Array, r_wc: jax.Array, eye: jax.Array) -> jax.Array:
    """(..., 3) world points -> camera frame."""
    return (points_w - eye) @ r_wc


def camera_to_world(points_c: jax.Array, r_wc: jax.Array, eye: jax.Array) -> jax.Array:
    return points_c @ r_wc.T + eye


def project(points_c: jax.Array, cfg: CameraConfig) -> tuple[jax.Array, jax.Array]:
    """Camera-frame points (..., 3) -> continuous pixel coordinates (u right, v down) and depth z."""
    z = points_c[..., 2]
    safe = jnp.where(z > 1e-6, z, 1.0)
    f = cfg.focal
    u = f * points_c[..., 0] / safe + cfg.width / 2
    v = f * points_c[..., 1] / safe + cfg.height / 2
    return jnp.stack([u, v], axis=-1), z


def backproject(depth: jax.Array, cfg: CameraConfig) -> jax.Array:
    """(H, W) z-depth image (metres) -> (H, W, 3) camera-frame points at pixel centres."""
    v, u = jnp.meshgrid(jnp.arange(cfg.height) + 0.5, jnp.arange(cfg.width) + 0.5, indexing="ij")
    f = cfg.focal
    return jnp.stack([(u - cfg.width / 2) * depth / f, (v - cfg.height / 2) * depth / f, depth], axis=-1)
