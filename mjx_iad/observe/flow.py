"""Observed rigid motion of a part between two RGB-D frames of a fixed camera (paper, section 3.4).

Per action: dense optical flow on the RGB images only (OpenCV DIS), forward (frame 0 -> 1) and
backward (1 -> 0); a forward-backward consistency check; the consistent flow vectors back-projected
with each frame's depth into 3D correspondences; a weighted Kabsch fit inside RANSAC -> one rigid
``M_hat`` (4x4, camera frame) that maps the moving region's points before the action to after it.
Both flow directions feed the same fit: a forward vector at pixel x gives (P0(x), P1(x + f(x))), a
backward vector at pixel y gives (P0(y + b(y)), P1(y)).

The region is the pixels that move (flow above ``min_flow`` pixels) or, when given, a mask of frame
0 (e.g. the predicted part mask projected into the image); with a mask, static pixels count too,
so a part that did not move yields the identity rather than nothing. If too few correspondences
remain, the result is the identity with ``moved=False``. :func:`true_motion` returns the same type
from the simulator's true part motion, to separate estimator error from detection error.
Per-action motions accumulate into a trajectory with :func:`mjx_iad.scoring.accumulate`.

Frames and units: camera frame (OpenCV: x right, y down, z forward), metres; pixels (u right, v
down) with pixel centres at +0.5, as :mod:`mjx_iad.observe.camera`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import mujoco
import numpy as np

from mjx_iad.observe.camera import CameraConfig
from mjx_iad.observe.render import Frame

DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


@dataclass(frozen=True)
class FlowConfig:
    preset: str = "medium"  # DIS preset: ultrafast | fast | medium
    # DIS's finest pyramid level; 0 = full resolution: on 240x320 renders of the two-link cabinet, 3x smaller
    # motion errors than the medium preset's own level 1 (0.21 vs 0.69 deg worst) at 4x the flow time.
    # None keeps the preset's.
    finest_scale: int | None = 0
    min_flow: float = 0.5  # pixels: slower pixels are static (used when no mask is given)
    fb_tolerance: float = 1.0  # pixels: |f(x) + b(x + f(x))| allowed ...
    fb_relative: float = 0.05  # ... plus this fraction of |f(x)|
    max_depth_jump: float = 0.03  # metres: bilinear depth is refused across larger steps (edges)
    # Hypotheses of 3 correspondences each, evaluated at once: with half the correspondences outliers,
    # 128 draws miss an all-inlier triple with probability 0.875^128 = 4e-8.
    ransac_iterations: int = 128
    inlier_pixels: float = 2.0  # RANSAC inlier threshold in pixel footprints (z / focal) at each point
    refinements: int = 3  # weighted Kabsch refits on the inliers after the best hypothesis
    score_points: int = 512  # correspondences that rank the hypotheses
    min_correspondences: int = 20  # fewer: the region did not (measurably) move -> identity
    max_correspondences: int = 20000  # subsample larger sets (the fit does not need more)
    seed: int = 0


@dataclass
class ObservedMotion:
    """One action's rigid motion in the camera frame: ``p_after = transform @ p_before`` (homogeneous)."""

    transform: np.ndarray  # (4, 4) float64, camera frame, metres
    inliers: np.ndarray  # (H, W) bool: frame-0 pixels whose correspondence supports ``transform``
    num_candidates: int  # consistent 3D correspondences the fit saw (forward + backward)
    num_inliers: int  # of those, the inliers of ``transform``
    moved: bool  # False when the region showed too few moving correspondences (transform = identity)


# ---------------------------------------------------------------------------------------------
# Kabsch and RANSAC
# ---------------------------------------------------------------------------------------------


def kabsch(src, dst, weights=None, xp=np):
    """(..., 4, 4) rigid transform T minimising sum_i w_i |R src_i + t - dst_i|^2 (no scaling, no reflection).

    src, dst (..., K, 3) corresponding points (K >= 3, not collinear), weights (..., K) >= 0 or None
    (uniform). Leading axes batch independent problems (RANSAC hypotheses). ``xp`` is numpy or
    jax.numpy.
    """
    w = xp.ones(src.shape[:-1], dtype=src.dtype) if weights is None else xp.asarray(weights, dtype=src.dtype)
    w = w / xp.sum(w, axis=-1, keepdims=True)
    mu_s = xp.sum(w[..., None] * src, axis=-2)  # (..., 3)
    mu_d = xp.sum(w[..., None] * dst, axis=-2)
    cov = xp.einsum(
        "...k,...ki,...kj->...ij", w, dst - mu_d[..., None, :], src - mu_s[..., None, :]
    )  # (..., 3, 3)
    u, _, vt = xp.linalg.svd(cov)
    # Flip the last singular direction where U V^T would be a reflection.
    sign = xp.sign(xp.linalg.det(u @ vt))
    sign = xp.where(sign == 0, 1.0, sign)
    d = xp.stack([xp.ones_like(sign), xp.ones_like(sign), sign], axis=-1)  # (..., 3)
    rot = (u * d[..., None, :]) @ vt
    t = mu_d - xp.einsum("...ij,...j->...i", rot, mu_s)
    top = xp.concatenate([rot, t[..., :, None]], axis=-1)  # (..., 3, 4)
    bottom = xp.broadcast_to(xp.asarray([0.0, 0.0, 0.0, 1.0], dtype=top.dtype), top.shape[:-2] + (1, 4))
    return xp.concatenate([top, bottom], axis=-2)


def _residuals(transform: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(..., K) |T src - dst| for transforms (..., 4, 4) and points (K, 3)."""
    diff = (
        src @ np.swapaxes(transform[..., :3, :3], -1, -2) + transform[..., None, :3, 3] - dst
    )  # (..., K, 3)
    return np.sqrt(np.sum(diff * diff, axis=-1))


def ransac_kabsch(
    src: np.ndarray,
    dst: np.ndarray,
    threshold: np.ndarray,
    weights: np.ndarray | None = None,
    iterations: int = 128,
    refinements: int = 3,
    score_points: int = 512,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Robust rigid fit: (4, 4) T and the (K,) inlier mask, |T src_i - dst_i| <= threshold_i.

    All ``iterations`` minimal hypotheses (3 random correspondences) are fitted and scored at once
    (weighted inlier count over a random subset of ``score_points`` correspondences, which ranks
    hypotheses as well as all of them); the best is refitted by weighted Kabsch on its inliers among
    all correspondences ``refinements`` times. src, dst (K, 3), threshold (K,) or scalar (metres),
    weights (K,) or None.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    k = len(src)
    w = np.ones(k) if weights is None else np.asarray(weights, np.float64)
    threshold = np.broadcast_to(np.asarray(threshold, np.float64), (k,))
    picks = rng.integers(
        0, k, (iterations, 3)
    )  # (I, 3); the rare repeated index is a degenerate, losing guess
    hyp = kabsch(src[picks], dst[picks])  # (I, 4, 4)
    sub = rng.choice(k, score_points, replace=False) if k > score_points else np.arange(k)
    score = ((_residuals(hyp, src[sub], dst[sub]) <= threshold[sub]) * w[sub]).sum(axis=-1)  # (I,)
    best = hyp[np.argmax(score)]
    inliers = _residuals(best, src, dst) <= threshold
    for _ in range(refinements):
        if inliers.sum() < 3:
            break
        best = kabsch(src[inliers], dst[inliers], w[inliers])
        inliers = _residuals(best, src, dst) <= threshold
    return best, inliers


# ---------------------------------------------------------------------------------------------
# Flow and correspondences
# ---------------------------------------------------------------------------------------------


def optical_flow(
    rgb0: np.ndarray, rgb1: np.ndarray, preset: str = "medium", finest_scale: int | None = 0
) -> np.ndarray:
    """(H, W, 2) float32 dense flow (du, dv) in pixels such that rgb1[x + f(x)] ~ rgb0[x] (OpenCV DIS)."""
    if preset not in DIS_PRESETS:
        raise ValueError(f"unknown DIS preset '{preset}': use one of {sorted(DIS_PRESETS)}")
    dis = cv2.DISOpticalFlow_create(DIS_PRESETS[preset])
    if finest_scale is not None:
        dis.setFinestScale(finest_scale)
    gray0 = cv2.cvtColor(np.ascontiguousarray(rgb0), cv2.COLOR_RGB2GRAY)
    gray1 = cv2.cvtColor(np.ascontiguousarray(rgb1), cv2.COLOR_RGB2GRAY)
    return dis.calc(gray0, gray1, None)


@functools.lru_cache(maxsize=8)
def _pixel_grid(h: int, w: int) -> np.ndarray:
    """(H, W, 2) continuous coordinates (u, v) of the pixel centres (cached: do not modify)."""
    v, u = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    return np.stack([u, v], axis=-1)


def forward_backward_error(forward: np.ndarray, backward: np.ndarray) -> np.ndarray:
    """(H, W) |f(x) + b(x + f(x))| in pixels (bilinear b); +inf where x + f(x) leaves the image."""
    h, w = forward.shape[:2]
    target = _pixel_grid(h, w) + forward - 0.5  # OpenCV remap indexes pixel centres at integers
    back = cv2.remap(
        backward,
        target[..., 0].astype(np.float32),
        target[..., 1].astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=np.nan,
    )
    err = np.linalg.norm(forward + back, axis=-1)
    inside = (
        (target[..., 0] >= 0) & (target[..., 0] <= w - 1) & (target[..., 1] >= 0) & (target[..., 1] <= h - 1)
    )
    return np.where(inside & np.isfinite(err), err, np.inf)


def consistent(
    forward: np.ndarray, backward: np.ndarray, cfg: FlowConfig = FlowConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) bool forward vectors that the backward flow undoes, and the (H, W) error in pixels."""
    err = forward_backward_error(forward, backward)
    return err <= cfg.fb_tolerance + cfg.fb_relative * np.linalg.norm(forward, axis=-1), err


def _sample_depth(depth: np.ndarray, uv: np.ndarray, max_jump: float) -> np.ndarray:
    """(K,) bilinear depth at continuous pixels uv (K, 2); NaN off the object or across depth steps."""
    h, w = depth.shape
    x, y = uv[:, 0] - 0.5, uv[:, 1] - 0.5
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    ok = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < w) & (y0 + 1 < h)
    x0, y0 = np.clip(x0, 0, w - 2), np.clip(y0, 0, h - 2)
    corners = np.stack(
        [depth[y0, x0], depth[y0, x0 + 1], depth[y0 + 1, x0], depth[y0 + 1, x0 + 1]], -1
    )  # (K, 4)
    ok &= np.isfinite(corners).all(-1)
    corners = np.where(np.isfinite(corners), corners, 0.0)
    ok &= corners.max(-1) - corners.min(-1) <= max_jump
    ax, ay = x - x0, y - y0
    z = (
        (1 - ax) * (1 - ay) * corners[:, 0]
        + ax * (1 - ay) * corners[:, 1]
        + (1 - ax) * ay * corners[:, 2]
        + ax * ay * corners[:, 3]
    )
    return np.where(ok, z, np.nan)


def _rays(uv: np.ndarray, camera: CameraConfig) -> np.ndarray:
    """(K, 3) camera-frame rays with z = 1 through continuous pixels uv (K, 2)."""
    f = camera.focal
    return np.stack(
        [(uv[:, 0] - camera.width / 2) / f, (uv[:, 1] - camera.height / 2) / f, np.ones(len(uv))], -1
    )


def correspondences(
    frame0: Frame,
    frame1: Frame,
    forward: np.ndarray,
    backward: np.ndarray,
    camera: CameraConfig,
    mask: np.ndarray | None = None,
    cfg: FlowConfig = FlowConfig(),
) -> dict[str, np.ndarray]:
    """3D correspondences (camera frame, metres) from consistent flow of both directions.

    Returns src (K, 3) points before the action, dst (K, 3) after, weight (K,) = 1 / (1 + (e / tol)^2)
    of the forward-backward error e, pixel0 (K,) flat frame-0 pixel index (-1 for backward vectors
    whose frame-0 end is not a pixel centre) and z (K,) the depth used for inlier thresholds.
    """
    h, w = forward.shape[:2]
    grid = _pixel_grid(h, w).reshape(-1, 2)
    out = {k: [] for k in ("src", "dst", "weight", "pixel0", "z")}
    for direction in ("forward", "backward"):
        flow, other = (forward, backward) if direction == "forward" else (backward, forward)
        here, there = (frame0, frame1) if direction == "forward" else (frame1, frame0)
        ok, err = consistent(flow, other, cfg)
        flat = flow.reshape(-1, 2)
        start_depth = here.depth.reshape(-1)
        end_uv = grid + flat
        # The region: the mask of frame 0, looked up at each vector's frame-0 end; else moving pixels.
        uv0 = grid if direction == "forward" else end_uv
        col = np.clip(np.floor(uv0[:, 0]).astype(np.int64), 0, w - 1)
        row = np.clip(np.floor(uv0[:, 1]).astype(np.int64), 0, h - 1)
        region = (
            mask.reshape(-1)[row * w + col]
            if mask is not None
            else np.linalg.norm(flat, axis=-1) > cfg.min_flow
        )
        sel = ok.reshape(-1) & region & np.isfinite(start_depth)
        idx = np.flatnonzero(sel)
        end_depth = _sample_depth(there.depth, end_uv[idx], cfg.max_depth_jump)
        good = np.isfinite(end_depth)
        idx, end_depth = idx[good], end_depth[good]
        start = _rays(grid[idx], camera) * start_depth[idx, None]
        end = _rays(end_uv[idx], camera) * end_depth[:, None]
        e = err.reshape(-1)[idx]
        out["weight"].append(1.0 / (1.0 + (e / cfg.fb_tolerance) ** 2))
        if direction == "forward":
            (
                out["src"].append(start),
                out["dst"].append(end),
                out["pixel0"].append(idx),
                out["z"].append(start[:, 2]),
            )
        else:
            out["src"].append(end), out["dst"].append(start), out["pixel0"].append(np.full(len(idx), -1))
            out["z"].append(end[:, 2])
    return {k: np.concatenate(v) for k, v in out.items()}


# ---------------------------------------------------------------------------------------------
# Per-action motion
# ---------------------------------------------------------------------------------------------


def observed_motion_from_flow(
    frame0: Frame,
    frame1: Frame,
    forward: np.ndarray,
    backward: np.ndarray,
    camera: CameraConfig,
    mask: np.ndarray | None = None,
    cfg: FlowConfig = FlowConfig(),
) -> ObservedMotion:
    """:func:`observed_motion` with given forward (H, W, 2) and backward (H, W, 2) flows in pixels."""
    h, w = forward.shape[:2]
    if (
        frame0.depth.shape != (h, w)
        or frame1.depth.shape != (h, w)
        or (camera.height, camera.width) != (h, w)
    ):
        raise ValueError(
            f"frames {frame0.depth.shape} / {frame1.depth.shape}, flow {(h, w)} and camera "
            f"{(camera.height, camera.width)} must have the same size"
        )
    if mask is not None and mask.shape != (h, w):
        raise ValueError(f"mask {mask.shape} must be (H, W) = {(h, w)} of frame 0")
    c = correspondences(frame0, frame1, forward, backward, camera, mask, cfg)
    rng = np.random.default_rng(cfg.seed)
    n = len(c["src"])
    if n < cfg.min_correspondences:
        return ObservedMotion(np.eye(4), np.zeros((h, w), bool), n, 0, False)
    if n > cfg.max_correspondences:
        keep = np.sort(rng.choice(n, cfg.max_correspondences, replace=False))
        c = {k: v[keep] for k, v in c.items()}
    threshold = cfg.inlier_pixels * c["z"] / camera.focal  # metres: pixel footprints at each point
    transform, inl = ransac_kabsch(
        c["src"],
        c["dst"],
        threshold,
        c["weight"],
        cfg.ransac_iterations,
        cfg.refinements,
        cfg.score_points,
        rng,
    )
    image = np.zeros(h * w, bool)
    fwd = c["pixel0"] >= 0
    image[c["pixel0"][fwd & inl]] = True
    return ObservedMotion(transform, image.reshape(h, w), n, int(inl.sum()), True)


def observed_motion(
    frame0: Frame,
    frame1: Frame,
    camera: CameraConfig,
    mask: np.ndarray | None = None,
    cfg: FlowConfig = FlowConfig(),
) -> ObservedMotion:
    """Rigid motion of the moving region between two frames of the same camera (paper, section 3.4).

    ``frame0`` before, ``frame1`` after the action (:class:`mjx_iad.observe.render.Frame`, same
    camera, ``camera`` its intrinsics). ``mask`` (H, W) bool of frame 0 restricts the fit to a region
    (e.g. the predicted part); without it, pixels moving more than ``cfg.min_flow`` are used.
    """
    forward = optical_flow(frame0.rgb, frame1.rgb, cfg.preset, cfg.finest_scale)
    backward = optical_flow(frame1.rgb, frame0.rgb, cfg.preset, cfg.finest_scale)
    return observed_motion_from_flow(frame0, frame1, forward, backward, camera, mask, cfg)


def true_motion(
    model: mujoco.MjModel, qpos0: np.ndarray, qpos1: np.ndarray, body: int, frame0: Frame
) -> ObservedMotion:
    """The simulator's motion of ``body`` from joint values qpos0 to qpos1, in frame0's camera frame.

    The check path of the AD loop: the same output as :func:`observed_motion` with no estimation
    error. ``inliers`` are the frame-0 pixels of ``body`` and the bodies it carries; ``moved`` is
    whether its pose changed.
    """
    d = mujoco.MjData(model)
    poses = []
    for q in (qpos0, qpos1):
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = d.xmat[body].reshape(3, 3), d.xpos[body]
        poses.append(pose)
    motion_w = poses[1] @ np.linalg.inv(poses[0])
    cam = np.eye(4)
    cam[:3, :3], cam[:3, 3] = frame0.r_wc, frame0.eye
    transform = np.linalg.inv(cam) @ motion_w @ cam
    subtree = np.zeros(model.nbody + 1, bool)  # slot -1 (background) stays False
    for b in range(model.nbody):
        a = b
        while a > 0 and a != body:
            a = model.body_parentid[a]
        subtree[b] = a == body
    inliers = subtree[frame0.body]
    moved = bool(np.abs(motion_w - np.eye(4)).max() > 1e-9)
    return ObservedMotion(transform, inliers, int(inliers.sum()), int(inliers.sum()), moved)
