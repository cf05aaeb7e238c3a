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
remain, the result is the identity with ``moved=False``.

Depth refinement (``FlowConfig.icp``, on by default): flow cannot see motion inside a textureless
part (the aperture problem: a uniform lid turning 20 degrees gives flow only at its outline, and the
zero flow of its inside wins the RANSAC vote), while depth sees the part's surface move.
:func:`refine_motion` runs a robust point-to-plane ICP (:func:`refine_icp`) of the region's frame-0
points (back-projected depth, normals from depth) against frame 1's depth image, with projective
data association (each moved point is projected into frame 1 and paired with the surface point that
pixel shows, if it is an object pixel near enough: O(points), no KD-tree), from several starts: the
flow estimate, the identity and the best few turns about the region's likely hinge lines
(:func:`hinge_hypotheses`); the start whose result explains frame 1's depth best wins. The region is
the mask when given, else the pixels whose flow supports the RANSAC estimate.

:func:`true_motion` returns the same type from the simulator's true part motion, to separate
estimator error from detection error. Per-action motions accumulate into a trajectory with
:func:`mjx_iad.scoring.accumulate`.

Frames and units: camera frame (OpenCV: x right, y down, z forward), metres; pixels (u right, v
down) with pixel centres at +0.5, as :mod:`mjx_iad.observe.camera`.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import cv2
import mujoco
import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from mjx_iad import geometry
from mjx_iad.observe.camera import CameraConfig
from mjx_iad.observe.depth import DepthCloudConfig, backproject, estimate_normals
from mjx_iad.observe.render import Frame
from mjx_iad.sim import tree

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
    # Depth refinement (refine_motion): point-to-plane ICP of the region against frame 1's depth from
    # several starts, the lowest robust cost wins (measured on the small benchmark: docs/evaluation.md).
    icp: bool = True
    icp_multistart: bool = True  # also start from the identity
    # Also start from the icp_hinge_starts best of the hinge hypotheses (hinge_hypotheses): turns by
    # +-these angles (degrees) about the region's likely hinge lines, ranked by their cost at
    # icp_hypothesis_gate before any ICP. () = none.
    icp_angles: tuple[float, ...] = (10.0, 20.0, 30.0)
    icp_hinge_starts: int = 4
    icp_hypothesis_gate: float = 4.0  # pixel footprints
    # Another start replaces the flow start only if its cost is lower by this much (squared footprints):
    # where depth cannot tell (a round knob turning, a lid lifted off a round pot) the image decides.
    icp_margin: float = 0.1
    # A hint's result (refine_motion's ``hints``: the anticipated motion in the AD loop) replaces the
    # flow start unless its cost is higher by more than hint_margin (squared footprints): the normal
    # hypothesis is kept unless the frames favour another start by that much. Measured on the paper
    # benchmark (docs/evaluation.md): oracle + flow 79.7 / 74.2 AUROC at -0.1, 82.8 / 76.0 at 0.3.
    hint_margin: float = 0.3
    # How far ICP may take a hint and keep it the hint: the hint's result is its lowest-cost iterate
    # that moves no region point farther from where the hint puts it than max(hint_trust metres,
    # hint_trust_fraction x the farthest the hint moves a region point). Beyond it the iterate is no
    # longer the hypothesis the margin favours: on a flat, textureless region ICP slid a hint along
    # the face (a phone key's 9 mm press refined into a 4 cm slide that then won by the margin, and the
    # part's track was lost). None: no trust region. With the slant floor below (eighteenth session,
    # docs/evaluation.md): oracle + flow 84.3 / 79.6 -> 87.4 / 80.7 on the paper benchmark.
    hint_trust: float | None = 0.01
    hint_trust_fraction: float = 0.25
    icp_points: int = 2000  # frame-0 region points the ICP moves (seeded subset of the region's pixels)
    icp_iterations: int = 20  # Gauss-Newton steps per start (fewer when a step moves < 1e-5 m)
    # Association gate in pixel footprints (z / focal at each point, as inlier_pixels): a pair farther
    # apart is dropped. It holds its first value for icp_hold steps (a start 15-20 degrees off still
    # finds its surface), then shrinks geometrically to the last value at step icp_anneal.
    icp_gate: tuple[float, float] = (16.0, 2.0)
    icp_hold: int = 4
    icp_anneal: int = 10
    icp_huber: float = 1.0  # pixel footprints: point-to-plane residuals beyond weigh 1 / |r|
    icp_normal_cos: float = 0.5  # pairs whose normals (the source's, moved) differ by > 60 degrees: dropped
    # Gauss-Newton directions whose curvature is below this share of the largest (a plane's in-plane
    # slide and spin) are not updated: the start's value holds there.
    icp_rank_tol: float = 1e-3
    # Fewer valid region points: no refinement. A drawer front seen head-on is ~50 pixels at 240x320,
    # and flow alone reads its pull as still; 20 (against 50 before the fifteenth session) measured
    # 79.6 against 78.8 under the oracle on test_unseen (Table 81 -> 89; docs/evaluation.md).
    icp_min_points: int = 20
    # Below this many valid region points the starts are scored as given (no ICP steps, no hinge
    # starts). At 50, on the 20 test_seen Microwaves, it halved the normal buttons scoring > 5 cm (ICP on
    # 20 pixels diverges from every start), but it lost AUROC under the oracle on both splits (84.3 /
    # 79.6 -> 83.7 / 79.0: Kettle, Microwave, WashingMachine), so it is off (= icp_min_points).
    icp_refine_points: int = 20
    # The association gate widens by 1 / |cos incidence| (floored at this) for surfaces seen at a grazing
    # angle: a lid seen nearly edge-on steps by footprint / cos per pixel. 1.0: no widening. Oracle + flow
    # on the paper benchmark (docs/evaluation.md): 84.3 / 79.6 at 1.0, 86.5 / 78.8 at 0.2 (sixteenth
    # session; it was off because a reversed-turn hint, refined through the widened gate, then beat a
    # correct flow start on the textureless door of tests/test_observed_motion.py), and with the hint's
    # trust region (which keeps that hint from sliding into a nearby minimum) 87.4 / 80.7 at 0.2
    # (eighteenth session; Laptop 56 -> 83, Phone 47 -> 63, Switch 70 -> 76).
    icp_slant_floor: float = 0.2
    # Colour consistency of ICP pairs: a pair whose chromaticities (rgb / (r + g + b), invariant to
    # the shading change of a turned surface) differ by more than this (L2) is no pair: depth alone
    # cannot tell a lid from the base it lay on. Pixels darker than chroma_min_brightness (mean of
    # r, g, b in [0, 1]) have no reliable chromaticity and pass. None: depth only.
    icp_chroma_tol: float | None = 0.08
    chroma_min_brightness: float = 0.08
    # The held point's reach: with an ``anchor`` (the camera-frame point the cup holds) a motion that
    # moves it farther than the cup can pull it (the action's distance, given as ``reach``) plus this
    # margin (metres: the weld's give) is not physical; refine_motion then keeps the best start that
    # respects it. Measured on normal objects under the oracle: correct estimates moved it <= 0.22 m
    # for 0.18 m pulls, the gross failures 0.25-0.33 m. A hint (the anticipated motion) that moves it
    # farther may move it that far (its own result only): 0.3% of the oracle's actions carried the held
    # point past 0.22 m (a bucket's handle swinging on after the cup lets go), and ruling the normal
    # motion out there lost the part's track for the rest of its actions.
    reach_margin: float = 0.04


@dataclass
class ObservedMotion:
    """One action's rigid motion in the camera frame: ``p_after = transform @ p_before`` (homogeneous)."""

    transform: np.ndarray  # (4, 4) float64, camera frame, metres
    # (H, W) bool: frame-0 pixels whose flow correspondence supports ``transform``; after the depth
    # refinement, the region pixels ICP paired (of its seeded subset of at most icp_points).
    inliers: np.ndarray
    num_candidates: int  # consistent 3D correspondences the fit saw (forward + backward)
    num_inliers: int  # of those, the inliers of ``transform``
    # False when the fit had too few correspondences and no depth refinement ran (transform = identity):
    # without a mask, nothing moved; with one, the frames could not measure the region (too few
    # consistent flow vectors and too few pixels for the refinement). True once depth refined it.
    moved: bool
    # Depth refinement: the start that won ("" off or not run, "flow", "identity", "hinge<j>"), its cost.
    refined_from: str = ""
    icp_cost: float = float("nan")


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
# Depth refinement: point-to-plane ICP with projective data association
# ---------------------------------------------------------------------------------------------


@dataclass
class IcpResult:
    """One ICP run: ``p_after = transform @ p_before`` (camera frame, metres) and how well it fits."""

    transform: np.ndarray  # (4, 4) float64
    cost: float  # mean robust cost per region point in squared pixel footprints (see _association_cost)
    support: np.ndarray  # (K,) bool: the region points paired at the final gate
    iterations: int  # Gauss-Newton steps taken to the kept iterate
    start: str = ""  # refine_motion: the start that won: "flow", "identity" or "hinge<j>"
    pixels: np.ndarray | None = None  # refine_motion: (K,) flat frame-0 pixel index of each region point


def chromaticity(rgb: np.ndarray, min_brightness: float = 0.08) -> np.ndarray:
    """(..., 3) uint8 or [0, 1] colours -> (..., 3) rgb / (r + g + b); NaN where the mean of r, g, b is
    below ``min_brightness`` (of 1): there the ratio is noise."""
    x = np.asarray(rgb, np.float64)
    if np.issubdtype(np.asarray(rgb).dtype, np.integer):
        x = x / 255.0
    total = x.sum(axis=-1, keepdims=True)
    out = x / np.maximum(total, 1e-9)
    return np.where(total / 3 >= min_brightness, out, np.nan)


class _Target:
    """Frame 1 as an ICP target: back-projected points, object mask and normals computed on demand.

    Normals come from :func:`mjx_iad.observe.depth.estimate_normals` (PCA over the pixel's neighbours
    in 3D, oriented to the camera), only at the pixels some association asks for (a few thousand of
    the object's tens of thousands), and are cached across iterations and starts.
    """

    def __init__(self, frame: Frame, camera: CameraConfig, min_brightness: float):
        self.camera = camera
        self.points = backproject(frame.depth, camera).reshape(-1, 3)  # (H*W, 3) camera frame, metres
        self.valid = (np.isfinite(frame.depth) & (frame.body >= 0)).reshape(-1)  # (H*W,) object pixels
        self.chroma = chromaticity(frame.rgb.reshape(-1, 3), min_brightness)  # (H*W, 3), NaN if dark
        self._tree = None
        self._normals = np.full(self.points.shape, np.nan)  # (H*W, 3)

    def normals(self, pixels: np.ndarray) -> np.ndarray:
        """(K, 3) unit normals at the flat pixel indices ``pixels`` (K,), all object pixels."""
        todo = np.unique(pixels[np.isnan(self._normals[pixels, 0])])
        if len(todo):
            if self._tree is None:
                self._tree = cKDTree(self.points[self.valid])
            self._normals[todo] = estimate_normals(
                self._tree.data, self.points[todo], self.camera, DepthCloudConfig(), self._tree
            )
        return self._normals[pixels]


def _associate(
    transform: np.ndarray,
    src: np.ndarray,
    src_normals: np.ndarray,
    target: _Target,
    gate: float,
    cfg: FlowConfig,
    normals: bool = True,
    src_chroma: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Projective data association of the moved source points with frame 1's surface.

    ``T src_i`` (camera frame) is projected into frame 1 and paired with the point its pixel shows;
    the pair is kept where that pixel is an object pixel, the two points lie within ``gate`` pixel
    footprints (z / focal) and the normals agree within ``cfg.icp_normal_cos``. Returns moved (K, 3),
    the target point q (K, 3) and normal n (K, 3), the signed point-to-plane residual r = n . (T p - q)
    (K,) in metres, the footprint (K,) and gap |q - T p| (K,) in metres and ok (K,) bool. With
    ``normals=False`` (ranking many hypotheses cheaply) no normal is estimated: n is the moved source
    normal and the normal check is skipped. With ``src_chroma`` (K, 3) (:func:`chromaticity` of the
    source pixels) and ``cfg.icp_chroma_tol``, pairs whose colours disagree are dropped too.
    """
    cam = target.camera
    h, w = cam.height, cam.width
    rot = transform[:3, :3]
    moved = src @ rot.T + transform[:3, 3]  # (K, 3)
    z = moved[:, 2]
    front = z > 1e-6
    safe = np.where(front, z, 1.0)
    col = np.floor(cam.focal * moved[:, 0] / safe + w / 2).astype(np.int64)
    row = np.floor(cam.focal * moved[:, 1] / safe + h / 2).astype(np.int64)
    ok = front & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    pixel = np.where(ok, row * w + col, 0)
    ok &= target.valid[pixel]
    q = np.where(ok[:, None], target.points[pixel], moved)  # (K, 3); unpaired: the point itself
    footprint = np.abs(z) / cam.focal  # (K,) metres per pixel at each moved point
    gap = np.linalg.norm(q - moved, axis=-1)  # (K,)
    moved_normals = src_normals @ rot.T  # (K, 3)
    # A surface seen at a grazing angle steps in depth by footprint / cos(incidence) per pixel: the
    # gap may grow as much (floored at cfg.icp_slant_floor; 1.0: no allowance).
    ray = moved / np.maximum(np.linalg.norm(moved, axis=-1, keepdims=True), 1e-9)
    slant = np.maximum(np.abs(np.sum(moved_normals * ray, axis=-1)), cfg.icp_slant_floor)  # (K,)
    footprint_gate = footprint / slant
    ok &= gap <= gate * footprint_gate
    if src_chroma is not None and cfg.icp_chroma_tol is not None:
        differ = np.linalg.norm(src_chroma - target.chroma[pixel], axis=-1) > cfg.icp_chroma_tol
        ok &= ~differ  # NaN (a dark pixel on either side) compares False: passes
    normal = np.zeros_like(moved)
    if normals:
        normal[ok] = target.normals(pixel[ok])
        ok &= np.sum(normal * moved_normals, axis=-1) >= cfg.icp_normal_cos
    else:  # scoring only: the moved source normal stands in for the target's (no PCA per pixel)
        normal[ok] = moved_normals[ok]
    residual = np.where(ok, np.sum(normal * (moved - q), axis=-1), 0.0)
    return {
        "moved": moved,
        "q": q,
        "normal": normal,
        "residual": residual,
        "footprint": footprint,
        "gap": gap,
        "gap_scale": footprint_gate,
        "ok": ok,
    }


def _association_cost(pairs: dict[str, np.ndarray], gate: float) -> float:
    """Mean truncated squared point-to-plane residual in pixel footprints over ALL source points.

    A point without a partner (off the object, out of view, occluded, or its surface is not where
    the transform puts it) costs the gate squared, as a residual at the gate would: a transform that
    slides the part off its own surface in frame 1 pays for it, which point-to-plane residuals alone
    (blind to sliding along a plane) would not.
    """
    r = np.abs(pairs["residual"]) / pairs["footprint"]
    per_point = np.where(pairs["ok"], np.minimum(r, gate) ** 2, gate**2)
    return float(np.mean(per_point))


def _gauss_newton_step(pairs: dict[str, np.ndarray], cfg: FlowConfig) -> np.ndarray | None:
    """(4, 4) increment dT (applied as dT @ T) of one robust point-to-plane Gauss-Newton step.

    The rotation is parameterised about the paired points' centroid c and scaled by their RMS radius,
    so the 6 unknowns are all metres and well conditioned (camera-frame points lie metres from the
    origin, where a rotation about the origin is nearly a translation). Huber weights (scale
    ``cfg.icp_huber`` footprints); directions the surface does not constrain (a plane's in-plane
    motion: curvatures below ``cfg.icp_rank_tol`` of the largest) are left unchanged, so the start's value holds
    there. None: fewer than 6 pairs.
    """
    ok = pairs["ok"]
    if ok.sum() < 6:
        return None
    p, n, r = pairs["moved"][ok], pairs["normal"][ok], pairs["residual"][ok]  # (K, 3), (K, 3), (K,)
    c = p.mean(axis=0)
    arm = p - c
    scale = max(float(np.sqrt(np.mean(np.sum(arm * arm, axis=-1)))), 1e-6)
    jac = np.concatenate([np.cross(arm, n) / scale, n], axis=-1)  # (K, 6): d r / d (omega * scale, t)
    s = np.abs(r) / (cfg.icp_huber * pairs["footprint"][ok])
    weight = np.where(s <= 1.0, 1.0, 1.0 / np.maximum(s, 1e-12))  # Huber
    hess = jac.T @ (weight[:, None] * jac)  # (6, 6)
    grad = jac.T @ (weight * r)  # (6,)
    vals, vecs = np.linalg.eigh(hess)
    keep = vals > cfg.icp_rank_tol * vals[-1]
    x = -vecs[:, keep] @ ((vecs[:, keep].T @ grad) / vals[keep])  # (6,)
    rot = Rotation.from_rotvec(x[:3] / scale).as_matrix()
    step = np.eye(4)
    step[:3, :3], step[:3, 3] = rot, c - rot @ c + x[3:]
    return step


def _gate(iteration: int, cfg: FlowConfig) -> float:
    """Association gate (pixel footprints) of ICP step ``iteration``: ``cfg.icp_gate[0]`` for the
    first ``cfg.icp_hold`` steps, then geometric down to ``cfg.icp_gate[1]`` at ``cfg.icp_anneal``."""
    first, last = cfg.icp_gate
    if iteration < cfg.icp_hold:
        return first
    if iteration >= cfg.icp_anneal:
        return last
    return first * (last / first) ** ((iteration - cfg.icp_hold) / max(cfg.icp_anneal - cfg.icp_hold, 1))


def refine_icp(
    src: np.ndarray,
    src_normals: np.ndarray,
    target: _Target,
    initial: np.ndarray,
    cfg: FlowConfig = FlowConfig(),
    src_chroma: np.ndarray | None = None,
    trust: float | None = None,
) -> IcpResult:
    """Robust point-to-plane ICP of frame-0 points ``src`` (K, 3) against frame 1, from ``initial``.

    src_normals (K, 3) their unit normals, ``initial`` (4, 4) the start (camera frame, metres). Per
    step: pair by projective association (:func:`_associate`) at the gate of :func:`_gate`, then one
    Huber-weighted Gauss-Newton step (:func:`_gauss_newton_step`); at most ``cfg.icp_iterations``
    steps, fewer once a step at the final gate moves every point by < 1e-5 m. Gauss-Newton on a
    robust, re-associated objective need not lower the cost every step (weakly constrained directions,
    normals at edges), so the iterate of lowest :func:`_association_cost` at the final gate is
    returned, the start included. With ``trust`` (metres) only iterates that move no point of ``src``
    farther than that from where ``initial`` puts it are kept (the start always is): a local
    refinement of a hypothesis (``FlowConfig.hint_trust``).
    """
    last = cfg.icp_gate[1]
    transform = np.array(initial, np.float64)
    start_points = geometry.apply_transform(transform, src) if trust is not None else None  # (K, 3)
    best = None
    for it in range(cfg.icp_iterations + 1):
        gate = _gate(it, cfg)
        pairs = _associate(transform, src, src_normals, target, gate, cfg, src_chroma=src_chroma)
        # This iterate's cost at the final gate, from the same projection.
        tight = dict(pairs, ok=pairs["ok"] & (pairs["gap"] <= last * pairs["gap_scale"]))
        cost = _association_cost(tight, last)
        trusted = trust is None or best is None or _farthest(pairs["moved"], start_points) <= trust
        if best is None or (trusted and cost < best.cost):
            best = IcpResult(transform, cost, tight["ok"], it)
        step = None if it == cfg.icp_iterations else _gauss_newton_step(pairs, cfg)
        if step is None:
            break
        transform = step @ transform
        shift = pairs["moved"] @ (step[:3, :3] - np.eye(3)).T + step[:3, 3]  # (K, 3) this step's motion
        if it >= cfg.icp_anneal and np.abs(shift).max() < 1e-5:
            break
    return best


def _hint_trust(hint: np.ndarray, src: np.ndarray, cfg: FlowConfig) -> float | None:
    """Metres: the trust region of a hint (4, 4) over the region points ``src`` (K, 3); None: none."""
    if cfg.hint_trust is None:
        return None
    return max(cfg.hint_trust, cfg.hint_trust_fraction * _farthest(geometry.apply_transform(hint, src), src))


def _farthest(points: np.ndarray, reference: np.ndarray) -> float:
    """Largest distance (metres) between corresponding rows of two (K, 3) point sets."""
    return float(np.sqrt(np.max(np.sum((points - reference) ** 2, axis=-1))))


def refine_motion(
    frame0: Frame,
    frame1: Frame,
    camera: CameraConfig,
    region: np.ndarray,
    initial: np.ndarray,
    cfg: FlowConfig = FlowConfig(),
    anchor: np.ndarray | None = None,
    reach: float = np.inf,
    hints: tuple[tuple[str, np.ndarray], ...] = (),
) -> IcpResult | None:
    """Depth refinement of a motion estimate ``initial`` (4, 4, camera frame) of the part ``region``.

    ICP (:func:`refine_icp`) from several starts: ``initial`` (the flow estimate: "flow"), the
    identity (``cfg.icp_multistart``: "identity"; a textureless part's flow estimate is often near it
    anyway, a wrong one may lead ICP astray where the identity would not) and the
    ``cfg.icp_hinge_starts`` best hinge hypotheses (:func:`hinge_hypotheses`: "hinge<j>"; a lid that
    lay on its base and opened 20 degrees pulls an ICP started at the identity onto the base it lay
    on), and the caller's ``hints`` ((name, (4, 4)) pairs, e.g. the motion anticipated for a normal
    part: ICP then tests that hypothesis against the frames, refining it only within its trust region,
    ``FlowConfig.hint_trust``). The flow start is the incumbent: another
    start replaces it only when lower by ``cfg.icp_margin``, a hint unless higher by more than
    ``cfg.hint_margin``. With ``anchor`` (3,) (the camera-frame point the cup holds) the results that
    move it farther than ``reach + cfg.reach_margin`` metres are out of the running unless all are;
    then the one that moves it least wins. A hint's own result is bounded by the farther of ``reach``
    and the hint's displacement of the anchor (plus the margin), so the bound does not rule out the
    motion a hint anticipates; the other starts keep ``reach``. Returns the winner with ``start`` and
    the region points' ``pixels``.

    ``region`` (H, W) bool: frame-0 pixels of the part (its object pixels with finite depth are used,
    a seeded subset of ``cfg.icp_points``). None when fewer than ``cfg.icp_min_points`` are valid.
    """
    valid0 = np.isfinite(frame0.depth) & (frame0.body >= 0)
    pixels = np.flatnonzero(region & valid0)
    if len(pixels) < cfg.icp_min_points:
        return None
    if len(pixels) > cfg.icp_points:
        pixels = np.sort(np.random.default_rng(cfg.seed).choice(pixels, cfg.icp_points, replace=False))
    if len(pixels) < cfg.icp_refine_points:
        cfg = dataclasses.replace(cfg, icp_iterations=0, icp_hinge_starts=0)
    points0 = backproject(frame0.depth, camera).reshape(-1, 3)  # (H*W, 3)
    src = points0[pixels]  # (K, 3)
    # Normals of the region points from all of frame 0's object pixels (a point at the part's edge
    # is fitted to its own surface by estimate_normals' radius).
    src_normals = estimate_normals(points0[valid0.reshape(-1)], src, camera)
    src_chroma = chromaticity(frame0.rgb.reshape(-1, 3)[pixels], cfg.chroma_min_brightness)  # (K, 3)
    target = _Target(frame1, camera, cfg.chroma_min_brightness)
    starts = [("flow", np.asarray(initial, np.float64))]
    if cfg.icp_multistart and not np.allclose(initial, np.eye(4), atol=1e-9):
        starts.append(("identity", np.eye(4)))
    if cfg.icp_angles and cfg.icp_hinge_starts > 0:
        hyps = hinge_hypotheses(src, cfg.icp_angles)  # (M, 4, 4)
        gate = cfg.icp_hypothesis_gate
        scores = [
            _association_cost(
                _associate(t, src, src_normals, target, gate, cfg, normals=False, src_chroma=src_chroma), gate
            )
            for t in hyps
        ]
        starts += [(f"hinge{j}", hyps[j]) for j in np.argsort(scores)[: cfg.icp_hinge_starts]]
    generic = len(starts)
    starts += [(name, np.asarray(t, np.float64)) for name, t in hints]
    results = [
        dataclasses.replace(
            refine_icp(
                src,
                src_normals,
                target,
                t,
                cfg,
                src_chroma,
                _hint_trust(t, src, cfg) if i >= generic else None,
            ),
            start=name,
            pixels=pixels,
        )
        for i, (name, t) in enumerate(starts)
    ]
    flow_result = results[0]
    hint_results = results[generic:]  # the hints' results come last
    hinted = {id(r) for r in hint_results}
    if anchor is not None:
        # A hint is a motion the caller holds possible (a normal part's): its own result may move the
        # held point as far as the hint does (a handle that swings on under gravity after the cup lets
        # go), or the motion it anticipates would be ruled out. Every other start keeps the pull's bound,
        # so a wild hint does not let gross estimates of the other starts in.
        bound = {
            id(r): max(reach, anchor_displacement(np.asarray(t, np.float64), anchor))
            for r, (_, t) in zip(hint_results, hints, strict=True)
        }
        moved = [anchor_displacement(r.transform, anchor) for r in results]
        within = [
            r for r, m in zip(results, moved, strict=True) if m <= bound.get(id(r), reach) + cfg.reach_margin
        ]
        if not within:
            return results[int(np.argmin(moved))]
        results = within
    # The flow start is the incumbent: another start must beat it by icp_margin, while a hint (the normal
    # hypothesis) wins unless worse by more than hint_margin; when the flow start broke the reach, the
    # other starts compete on their costs alone.
    margin = cfg.icp_margin if results[0] is flow_result else 0.0

    def biased(r: IcpResult) -> float:
        if r is flow_result:
            return r.cost
        return r.cost - cfg.hint_margin if id(r) in hinted else r.cost + margin

    return min(results, key=biased)


def anchor_displacement(transform: np.ndarray, anchor: np.ndarray) -> float:
    """Metres the rigid motion ``transform`` (4, 4) moves the point ``anchor`` (3,) (same frame)."""
    return float(np.linalg.norm(geometry.apply_transform(transform, anchor) - anchor))


def hinge_hypotheses(points: np.ndarray, angles_deg: tuple[float, ...]) -> np.ndarray:
    """(M, 4, 4) rigid motions that turn the region ``points`` (K, 3) about its likely hinge lines.

    Doors, lids and flaps turn about a line along one of their long axes at one of their edges: the
    region's two principal axes of largest spread, each through the region's extreme along the other
    axis (4 lines), plus its third (normal) axis through the centroid (knobs, in-plane turns); each
    by +-every angle of ``angles_deg`` (degrees). Camera frame, metres.
    """
    c = points.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((points - c).T))
    e3, e2, e1 = vecs[:, 0], vecs[:, 1], vecs[:, 2]  # ascending variance: e3 the normal of a flat part
    lines = []
    for axis, across in ((e1, e2), (e2, e1)):
        proj = (points - c) @ across
        lines += [(axis, c + proj.min() * across), (axis, c + proj.max() * across)]
    lines.append((e3, c))
    out = []
    for axis, origin in lines:
        for a in angles_deg:
            for sign in (1.0, -1.0):
                rot = Rotation.from_rotvec(np.radians(sign * a) * axis).as_matrix()
                t = np.eye(4)
                t[:3, :3], t[:3, 3] = rot, origin - rot @ origin
                out.append(t)
    return np.stack(out)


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
    anchor: np.ndarray | None = None,
    reach: float = np.inf,
    hints: tuple[tuple[str, np.ndarray], ...] = (),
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
        still = ObservedMotion(np.eye(4), np.zeros((h, w), bool), n, 0, False)
        # With a mask, a region that flow could not follow (too few consistent vectors) may still be
        # measured by depth; without one there is no region to refine.
        if mask is None or not cfg.icp:
            return still
        return _refined(frame0, frame1, camera, mask, still, cfg, anchor, reach, hints)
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
    motion = ObservedMotion(transform, image.reshape(h, w), n, int(inl.sum()), True)
    if not cfg.icp:
        return motion
    # The region ICP moves: the mask, else the pixels whose flow supports the estimate (the moving part).
    region = motion.inliers if mask is None else mask
    return _refined(frame0, frame1, camera, region, motion, cfg, anchor, reach, hints)


def _refined(
    frame0: Frame,
    frame1: Frame,
    camera: CameraConfig,
    region: np.ndarray,
    motion: ObservedMotion,
    cfg: FlowConfig,
    anchor: np.ndarray | None = None,
    reach: float = np.inf,
    hints: tuple[tuple[str, np.ndarray], ...] = (),
) -> ObservedMotion:
    """``motion`` refined by :func:`refine_motion` over ``region`` (H, W); unchanged where it cannot run.

    The refined motion's ``inliers`` are the region pixels ICP paired at its final gate (the flow's
    correspondence counts are kept); ``moved`` becomes True (depth measured the region).
    """
    result = refine_motion(frame0, frame1, camera, region, motion.transform, cfg, anchor, reach, hints)
    if result is None:
        # Too small a region for depth to test the flow fit: a fit that moves the held point farther
        # than the cup pulls (plus the margin) is no measurement either (RANSAC on 22 correspondences of
        # a drawer front seen head-on gave a 1.2 m motion for a 0.19 m pull), as the reach gate rules
        # for ICP's starts other than a hint.
        if (
            anchor is not None
            and motion.moved
            and anchor_displacement(motion.transform, anchor) > reach + cfg.reach_margin
        ):
            return ObservedMotion(np.eye(4), np.zeros_like(region), motion.num_candidates, 0, False)
        return motion
    image = np.zeros(region.size, bool)
    image[result.pixels[result.support]] = True
    return ObservedMotion(
        result.transform,
        image.reshape(region.shape),
        motion.num_candidates,
        int(result.support.sum()),
        True,
        result.start,
        result.cost,
    )


def observed_motion(
    frame0: Frame,
    frame1: Frame,
    camera: CameraConfig,
    mask: np.ndarray | None = None,
    cfg: FlowConfig = FlowConfig(),
    anchor: np.ndarray | None = None,
    reach: float = np.inf,
    hints: tuple[tuple[str, np.ndarray], ...] = (),
) -> ObservedMotion:
    """Rigid motion of the moving region between two frames of the same camera (paper, section 3.4).

    ``frame0`` before, ``frame1`` after the action (:class:`mjx_iad.observe.render.Frame`, same
    camera, ``camera`` its intrinsics). ``mask`` (H, W) bool of frame 0 restricts the fit to a region
    (e.g. the predicted part); without it, pixels moving more than ``cfg.min_flow`` are used.
    ``anchor`` (3,): the frame-0 camera-frame point the suction cup holds, which the action can move
    by at most ``reach`` metres (its pull distance; :func:`refine_motion` adds ``cfg.reach_margin``).
    ``hints``: further (name, (4, 4)) starts of the depth refinement (:func:`refine_motion`).
    """
    forward = optical_flow(frame0.rgb, frame1.rgb, cfg.preset, cfg.finest_scale)
    backward = optical_flow(frame1.rgb, frame0.rgb, cfg.preset, cfg.finest_scale)
    return observed_motion_from_flow(
        frame0, frame1, forward, backward, camera, mask, cfg, anchor, reach, hints
    )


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
    carried = np.zeros(model.nbody + 1, bool)  # slot -1 (background) stays False
    carried[tree.subtree(model, body)] = True
    inliers = carried[frame0.body]
    moved = bool(np.abs(motion_w - np.eye(4)).max() > 1e-9)
    return ObservedMotion(transform, inliers, int(inliers.sum()), int(inliers.sum()), moved)
