"""Observed motion (paper, section 3.4): Kabsch vs scipy, and flow + RANSAC on rendered RGB-D of the
two-link cabinet against the true part motion from C MuJoCo and the cabinet's analytic kinematics."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from converters.urdf2mjcf import visual_bounds
from mjx_iad.objects.storage import TWO_LINK
from mjx_iad.observe import flow
from mjx_iad.observe.camera import CameraConfig
from mjx_iad.observe.depth import backproject
from mjx_iad.observe.render import Frame, RgbdRenderer

CAMERA = CameraConfig(height=240, width=320)
VIEW = (200.0, 30.0)  # azimuth, altitude (degrees)
OUTLIERS = 0.3
# (part link, joint value before, after): a 5 cm drawer pull, a 0.15 rad door swing, a door opened from shut.
MOVES = [("link_0", 0.10, 0.15), ("link_1", 0.30, 0.45), ("link_1", 0.0, 0.12)]


def _random_transform(rng) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    t[:3, 3] = rng.normal(size=3)
    return t


def _apply(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ t[:3, :3].T + t[:3, 3]


def test_kabsch_recovers_a_known_transform_exactly():
    rng = np.random.default_rng(0)
    for _ in range(5):
        t = _random_transform(rng)
        src = rng.normal(size=(50, 3))
        np.testing.assert_allclose(flow.kabsch(src, _apply(t, src)), t, atol=1e-10)
    # Batched problems, and the jax.numpy path, agree with one at a time.
    ts = np.stack([_random_transform(rng) for _ in range(4)])
    src = rng.normal(size=(4, 30, 3))
    dst = np.einsum("bij,bkj->bki", ts[:, :3, :3], src) + ts[:, None, :3, 3]
    np.testing.assert_allclose(flow.kabsch(src, dst), ts, atol=1e-10)
    out = flow.kabsch(jnp.asarray(src, jnp.float32), jnp.asarray(dst, jnp.float32), xp=jnp)
    np.testing.assert_allclose(np.asarray(out), ts, atol=1e-4)


def test_weighted_kabsch_matches_scipy_align_vectors():
    """With noise and weights, the rotation is scipy's weighted optimum about the weighted centroids."""
    rng = np.random.default_rng(1)
    for _ in range(5):
        t = _random_transform(rng)
        src = rng.normal(size=(40, 3))
        dst = _apply(t, src) + 0.05 * rng.normal(size=src.shape)
        w = rng.uniform(0.1, 2.0, size=40)
        ours = flow.kabsch(src, dst, w)
        mu_s, mu_d = np.average(src, axis=0, weights=w), np.average(dst, axis=0, weights=w)
        ref, _ = Rotation.align_vectors(dst - mu_d, src - mu_s, weights=w)
        np.testing.assert_allclose(ours[:3, :3], ref.as_matrix(), atol=1e-8)
        np.testing.assert_allclose(ours[:3, 3], mu_d - ref.as_matrix() @ mu_s, atol=1e-8)
    # A mirrored target: the best orthogonal map is a reflection, Kabsch still returns a rotation.
    src = rng.normal(size=(30, 3))
    rot = flow.kabsch(src, src * np.array([-1.0, 1.0, 1.0]))[:3, :3]
    assert np.linalg.det(rot) == pytest.approx(1.0)


def test_ransac_ignores_gross_outliers():
    rng = np.random.default_rng(2)
    t = _random_transform(rng)
    src = rng.uniform(-0.5, 0.5, size=(1000, 3))
    dst = _apply(t, src) + 0.001 * rng.normal(size=src.shape)
    bad = rng.random(1000) < 0.45
    dst[bad] += rng.uniform(-0.5, 0.5, size=(bad.sum(), 3))
    est, inliers = flow.ransac_kabsch(src, dst, 0.005, rng=rng)
    assert (inliers == ~bad).mean() > 0.99
    np.testing.assert_allclose(est, t, atol=2e-3)
    assert np.abs(flow.kabsch(src, dst) - t).max() > 0.05  # plain Kabsch is thrown off


def _render_move(m, d, renderer, center, body: int, q0: float, q1: float):
    """The keyframe with ``body``'s joint at q0 and at q1: (qpos0, qpos1, [frame at q0, frame at q1])."""
    adr = m.jnt_qposadr[m.body_jntadr[body]]
    qpos0, qpos1 = m.key_qpos[0].copy(), m.key_qpos[0].copy()
    qpos0[adr], qpos1[adr] = q0, q1
    frames = []
    for q in (qpos0, qpos1):
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        frames.append(renderer.render(d, center, *VIEW))
    return qpos0, qpos1, frames


@pytest.fixture(scope="module")
def scenes(two_link_model):
    """Frames before/after each move of MOVES and the true motion, rendered from one fixed camera."""
    m = mujoco.MjModel.from_xml_path(str(two_link_model))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    lo, hi = visual_bounds(m, d)
    center = (lo + hi) / 2
    out = []
    with RgbdRenderer(m, CAMERA) as renderer:
        for link, q0, q1 in MOVES:
            body = m.body(link).id
            qpos0, qpos1, frames = _render_move(m, d, renderer, center, body, q0, q1)
            true = flow.true_motion(m, qpos0, qpos1, body, frames[0])
            out.append({"link": link, "dq": q1 - q0, "frames": frames, "true": true, "model": m})
    return out


def _errors(est: np.ndarray, true: flow.ObservedMotion, frame0) -> tuple[float, float]:
    """Rotation error (degrees) and the largest error (metres) over the part's visible points."""
    rot = np.degrees(Rotation.from_matrix(est[:3, :3].T @ true.transform[:3, :3]).magnitude())
    points = backproject(frame0.depth, CAMERA)[true.inliers]  # (K, 3) the part's pixels before the action
    return float(rot), float(
        np.linalg.norm(_apply(est, points) - _apply(true.transform, points), axis=-1).max()
    )


def _corrupt(flow_field: np.ndarray, frame, moving: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """Replace the flow of random object pixels by random vectors (2-20 px), as many as make OUTLIERS of
    the moving pixels plus them; returns the corrupted field and the corrupted mask."""
    obj = np.flatnonzero((frame.body >= 0).reshape(-1))
    n = int(round(OUTLIERS / (1 - OUTLIERS) * (moving & (frame.body >= 0)).sum()))
    pick = rng.choice(obj, n, replace=False)
    out = flow_field.reshape(-1, 2).copy()
    angle, length = rng.uniform(0, 2 * np.pi, n), rng.uniform(2, 20, n)
    out[pick] = np.stack([np.cos(angle), np.sin(angle)], -1) * length[:, None]
    mask = np.zeros(len(out), bool)
    mask[pick] = True
    return out.reshape(flow_field.shape), mask.reshape(frame.body.shape)


def test_true_motion_is_the_analytic_cabinet_motion(scenes):
    """Drawer: a translation of dq along world -x; door: a rotation of dq about the vertical hinge line."""
    hinge = np.array([-TWO_LINK["depth"] / 2 - TWO_LINK["wall"], -TWO_LINK["width"] / 2, 0.0])
    for s in scenes:
        frame0 = s["frames"][0]
        cam = np.eye(4)
        cam[:3, :3], cam[:3, 3] = frame0.r_wc, frame0.eye
        world = cam @ s["true"].transform @ np.linalg.inv(cam)
        expected = np.eye(4)
        if s["link"] == "link_0":
            expected[:3, 3] = [-s["dq"], 0, 0]
        else:
            expected[:3, :3] = Rotation.from_rotvec([0, 0, s["dq"]]).as_matrix()
            expected[:3, 3] = hinge - expected[:3, :3] @ hinge
        np.testing.assert_allclose(world, expected, atol=1e-9)
        assert s["true"].moved and s["true"].inliers.sum() > 300


@pytest.mark.parametrize("case", range(len(MOVES)))
def test_flow_ransac_recovers_the_motion_with_outlier_flow(scenes, case):
    """30% of the flow replaced by random vectors: within 2 degrees / 1 cm, with and without the
    forward-backward check (RANSAC alone must then reject them), and from the part mask."""
    s = scenes[case]
    f0, f1 = s["frames"]
    rng = np.random.default_rng(case)
    fwd = flow.optical_flow(f0.rgb, f1.rgb)
    bwd = flow.optical_flow(f1.rgb, f0.rgb)
    clean = flow.observed_motion(f0, f1, CAMERA)
    rot, err = _errors(clean.transform, s["true"], f0)
    assert clean.moved and rot < 2 and err < 0.01, (s["link"], rot, err)
    moving = np.linalg.norm(fwd, axis=-1) > flow.FlowConfig().min_flow
    bad_fwd, _ = _corrupt(fwd, f0, moving, rng)
    bad_bwd, _ = _corrupt(bwd, f1, np.linalg.norm(bwd, axis=-1) > flow.FlowConfig().min_flow, rng)
    no_check = flow.FlowConfig(fb_tolerance=np.inf)
    c = flow.correspondences(f0, f1, bad_fwd, bad_bwd, CAMERA, None, no_check)
    true_dst = _apply(s["true"].transform, c["src"])
    outlier_share = np.mean(np.linalg.norm(c["dst"] - true_dst, axis=-1) > 0.05)
    assert outlier_share > 0.25, outlier_share  # the injected vectors do reach the fit
    for cfg, mask in ((no_check, None), (flow.FlowConfig(), None), (flow.FlowConfig(), s["true"].inliers)):
        est = flow.observed_motion_from_flow(f0, f1, bad_fwd, bad_bwd, CAMERA, mask, cfg)
        rot, err = _errors(est.transform, s["true"], f0)
        assert est.moved and rot < 2 and err < 0.01, (s["link"], cfg.fb_tolerance, mask is not None, rot, err)
        # The inliers lie on the moving part.
        assert (est.inliers & s["true"].inliers).sum() > 0.9 * est.inliers.sum()


def test_forward_backward_check_rejects_corrupted_flow(scenes):
    s = scenes[0]
    f0, f1 = s["frames"]
    rng = np.random.default_rng(5)
    fwd = flow.optical_flow(f0.rgb, f1.rgb)
    bwd = flow.optical_flow(f1.rgb, f0.rgb)
    part = s["true"].inliers
    bad_fwd, corrupted = _corrupt(fwd, f0, part, rng)
    ok, _ = flow.consistent(bad_fwd, bwd)
    assert ok[corrupted].mean() < 0.05, ok[corrupted].mean()
    assert ok[part & ~corrupted].mean() > 0.8, ok[part & ~corrupted].mean()


def test_a_part_that_does_not_move_gives_the_identity(scenes):
    f0 = scenes[0]["frames"][0]
    still = flow.observed_motion(f0, f0, CAMERA)
    assert not still.moved and still.num_candidates == 0 and not still.inliers.any()
    np.testing.assert_array_equal(still.transform, np.eye(4))
    # With a mask the region is fitted even when static: the door does not move while the drawer does.
    s = scenes[0]
    door = s["model"].body("link_1").id
    est = flow.observed_motion(*s["frames"], CAMERA, mask=s["frames"][0].body == door)
    rot, err = _errors(
        est.transform,
        flow.true_motion(s["model"], s["model"].key_qpos[0], s["model"].key_qpos[0], door, s["frames"][0]),
        s["frames"][0],
    )
    assert est.moved and rot < 0.5 and err < 0.005, (rot, err)


# ---------------------------------------------------------------------------------------------
# Depth refinement (point-to-plane ICP after flow + RANSAC)
# ---------------------------------------------------------------------------------------------

# Door turns of 17-20 degrees (joint values in rad, before -> after): one action of the AD loop.
DOOR_TURNS = [(0.5, 0.85), (1.0, 1.3), (0.3, 0.6)]


@pytest.fixture(scope="module")
def textureless_door(two_link_model):
    """Frames before/after each door turn of DOOR_TURNS with the door drawn in one flat colour (no
    texture: flow sees only its outline), and the true motion."""
    m = mujoco.MjModel.from_xml_path(str(two_link_model))
    door = m.body("link_1").id
    on_door = m.geom_bodyid == door
    m.geom_matid[on_door] = -1
    m.geom_rgba[on_door] = [0.6, 0.6, 0.6, 1.0]
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    lo, hi = visual_bounds(m, d)
    out = []
    with RgbdRenderer(m, CAMERA) as renderer:
        for q0, q1 in DOOR_TURNS:
            qpos0, qpos1, frames = _render_move(m, d, renderer, (lo + hi) / 2, door, q0, q1)
            out.append(
                {"dq": q1 - q0, "frames": frames, "true": flow.true_motion(m, qpos0, qpos1, door, frames[0])}
            )
    return out


def test_icp_recovers_a_textureless_door_turn_that_flow_misses(textureless_door):
    """From the door's mask (as the AD loop tracks it): refined within 2 degrees / 1 cm of the true turn
    on every case, and never worse than flow alone, while flow alone misses by more than 1 cm."""
    flow_errors = []
    for s in textureless_door:
        f0, f1 = s["frames"]
        mask = s["true"].inliers
        assert np.degrees(s["dq"]) > 15
        flow_only = flow.observed_motion(f0, f1, CAMERA, mask, flow.FlowConfig(icp=False))
        refined = flow.observed_motion(f0, f1, CAMERA, mask)
        rot_f, err_f = _errors(flow_only.transform, s["true"], f0)
        rot, err = _errors(refined.transform, s["true"], f0)
        flow_errors.append(err_f)
        assert refined.moved and refined.refined_from and rot < 2 and err < 0.01, (s["dq"], rot, err)
        assert err <= err_f + 1e-3, (s["dq"], err, err_f)
        # The inliers are the region points ICP paired: on the door.
        assert refined.inliers.sum() > 0.5 * mask.sum() and not (refined.inliers & ~mask).any()
    assert max(flow_errors) > 0.01, flow_errors  # the case is one flow alone does get wrong


def test_icp_from_the_identity_finds_the_turn(textureless_door):
    """With no flow estimate at all (start = identity, as when flow sees nothing move), the identity
    and hinge starts recover the 17-20 degree turn; a start already at the truth stays near it."""
    for s in textureless_door:
        f0, f1 = s["frames"]
        mask = s["true"].inliers
        result = flow.refine_motion(f0, f1, CAMERA, mask, np.eye(4))
        rot, err = _errors(result.transform, s["true"], f0)
        assert rot < 2 and err < 0.01, (s["dq"], result.start, rot, err)
        assert result.pixels is not None and result.support.shape == result.pixels.shape
        at_truth = flow.refine_motion(
            f0, f1, CAMERA, mask, s["true"].transform, flow.FlowConfig(icp_angles=())
        )
        rot, err = _errors(at_truth.transform, s["true"], f0)
        # Within a pixel footprint (1.3 cm at 5 m): edges sampled at pixel centres bias the cost that much.
        assert at_truth.start == "flow" and rot < 0.5 and err < 0.01, (rot, err)


def test_reach_gate_replaces_a_gross_estimate(textureless_door):
    """A start that moves the held point farther than the cup pulls it (here 0.5 m sideways; the door's
    held point really moves < 0.2 m) cannot win: with the anchor the refinement recovers the true turn
    and respects the reach, and the displacement is the analytic one."""
    t = np.eye(4)
    t[:3, 3] = [0.5, 0.0, 0.0]
    assert flow.anchor_displacement(t, np.array([1.0, 2.0, 3.0])) == pytest.approx(0.5)
    for s in textureless_door:
        f0, f1 = s["frames"]
        mask = s["true"].inliers
        # The held point: the door pixel farthest from the hinge (the biggest displacement).
        points0 = backproject(f0.depth, CAMERA)[mask]  # (K, 3)
        moved = points0 @ s["true"].transform[:3, :3].T + s["true"].transform[:3, 3]
        held = points0[np.argmax(np.linalg.norm(moved - points0, axis=1))]
        reach = 1.1 * flow.anchor_displacement(s["true"].transform, held)
        cfg = flow.FlowConfig(reach_margin=0.0, icp_margin=1e9)  # without the gate the flow start always wins
        wrong = t @ s["true"].transform
        free = flow.refine_motion(f0, f1, CAMERA, mask, wrong, cfg)
        assert free.start == "flow"
        gated = flow.refine_motion(f0, f1, CAMERA, mask, wrong, cfg, anchor=held, reach=reach)
        rot, err = _errors(gated.transform, s["true"], f0)
        assert gated.start != "flow" and rot < 2 and err < 0.01, (gated.start, rot, err)
        assert flow.anchor_displacement(gated.transform, held) <= reach


def test_a_hint_that_moves_the_held_point_past_the_reach_is_not_ruled_out(textureless_door):
    """A part may carry its held point farther than the cup pulls it (a bucket's handle swings on under
    gravity after the cup lets go). The flow start is the identity (flow saw too little), the hint the
    true turn, and the reach half the true displacement. The gate must not rule the hint out: the hint's
    own result is bounded by its displacement, and the hint wins on the frames; a wild hint does not let
    the other starts past the reach. (With the ICP steps off the starts are scored as given, as when ICP
    from the identity cannot find a thin handle; with the bound at the reach alone the identity won.)"""
    cfg = flow.FlowConfig(reach_margin=0.01, icp_iterations=0, icp_multistart=False, icp_angles=())
    for s in textureless_door:
        f0, f1 = s["frames"]
        mask, truth = s["true"].inliers, s["true"].transform
        points0 = backproject(f0.depth, CAMERA)[mask]  # (K, 3)
        moved = points0 @ truth[:3, :3].T + truth[:3, 3]
        held = points0[np.argmax(np.linalg.norm(moved - points0, axis=1))]
        reach = 0.5 * flow.anchor_displacement(truth, held)
        hinted = flow.refine_motion(
            f0, f1, CAMERA, mask, np.eye(4), cfg, anchor=held, reach=reach, hints=(("anticipated", truth),)
        )
        assert (
            hinted.start == "anticipated" and flow.anchor_displacement(hinted.transform, held) > 1.9 * reach
        )
        np.testing.assert_allclose(hinted.transform, truth, atol=1e-12)
        # A wild hint (the held point sent 6 reaches sideways) widens only its own bound: the flow start,
        # here the true turn and past the reach, stays ruled out although it fits the frames best.
        wild = np.eye(4)
        wild[:3, 3] = [6.0 * reach, 0.0, 0.0]
        gated = flow.refine_motion(
            f0, f1, CAMERA, mask, truth, cfg, anchor=held, reach=reach, hints=(("anticipated", wild @ truth),)
        )
        assert gated.start == "anticipated", gated.start


def test_a_flow_fit_past_the_reach_without_depth_refinement_is_no_measurement(textureless_door):
    """A region too small for ICP keeps the flow fit, unless that fit moves the held point farther
    than the cup pulls (plus the margin): then the action is unmeasured (identity, moved False)."""
    cfg = flow.FlowConfig(icp_min_points=10**9)  # no region is large enough: flow alone decides
    for s in textureless_door[:1]:
        f0, f1 = s["frames"]
        mask, truth = s["true"].inliers, s["true"].transform
        points0 = backproject(f0.depth, CAMERA)[mask]  # (K, 3)
        held = points0[np.argmax(np.linalg.norm(points0 @ truth[:3, :3].T + truth[:3, 3] - points0, axis=1))]
        free = flow.observed_motion(f0, f1, CAMERA, mask, cfg)
        assert free.moved and free.refined_from == ""
        shift = flow.anchor_displacement(free.transform, held)
        assert shift > 0.05
        within = flow.observed_motion(f0, f1, CAMERA, mask, cfg, anchor=held, reach=shift)
        np.testing.assert_allclose(within.transform, free.transform)
        assert within.moved
        past = flow.observed_motion(
            f0, f1, CAMERA, mask, cfg, anchor=held, reach=shift - cfg.reach_margin - 0.01
        )
        assert not past.moved and np.array_equal(past.transform, np.eye(4))


def test_a_small_region_scores_its_starts_as_given(textureless_door):
    """Below FlowConfig.icp_refine_points the starts are not moved by ICP (it diverges on a region of
    a few dozen pixels): the hint wins as it was given, and no hinge start is tried."""
    s = textureless_door[0]
    f0, f1 = s["frames"]
    truth = s["true"].transform
    pixels = np.flatnonzero(s["true"].inliers)
    small = np.zeros(s["true"].inliers.size, bool)
    small[pixels[:: max(1, len(pixels) // 30)][:30]] = True
    small = small.reshape(s["true"].inliers.shape)
    off = truth.copy()
    off[:3, 3] += [0.0, 0.0, 0.02]  # 2 cm off in depth: ICP moves it, scored as given it stays
    cfg = flow.FlowConfig(icp_min_points=10, icp_refine_points=50)
    result = flow.refine_motion(f0, f1, CAMERA, small, np.eye(4), cfg, hints=(("anticipated", off),))
    assert result.start == "anticipated" and np.array_equal(result.transform, off)
    refined = flow.refine_motion(
        f0,
        f1,
        CAMERA,
        small,
        np.eye(4),
        dataclasses.replace(cfg, icp_refine_points=10),
        hints=(("anticipated", off),),
    )
    assert not np.array_equal(refined.transform, off)  # with ICP the start moves


def test_an_anticipated_hint_is_tested_against_the_frames_not_trusted(textureless_door):
    """The AD loop passes the anticipated motion as one more ICP start. A hint 3 degrees off the true
    turn wins over a flow estimate that ICP cannot repair (0.5 m off) and ends within 2 degrees / 1 cm
    of the truth; a wrong hint does not displace a correct estimate."""
    cfg = flow.FlowConfig(icp_angles=(), icp_multistart=False)
    shift = np.eye(4)
    shift[:3, 3] = [0.5, 0.0, 0.0]
    for s in textureless_door:
        f0, f1 = s["frames"]
        mask = s["true"].inliers
        truth = s["true"].transform
        gross = shift @ truth
        alone = flow.refine_motion(f0, f1, CAMERA, mask, gross, cfg)
        assert alone.start == "flow" and _errors(alone.transform, s["true"], f0)[1] > 0.01
        centre = backproject(f0.depth, CAMERA)[mask].mean(axis=0) @ truth[:3, :3].T + truth[:3, 3]
        off = np.eye(4)  # 3 degrees about a vertical line through the turned door's centre
        off[:3, :3] = Rotation.from_rotvec(np.radians(3.0) * np.array([0.0, 1.0, 0.0])).as_matrix()
        off[:3, 3] = centre - off[:3, :3] @ centre
        hinted = flow.refine_motion(f0, f1, CAMERA, mask, gross, cfg, hints=(("anticipated", off @ truth),))
        rot, err = _errors(hinted.transform, s["true"], f0)
        assert hinted.start == "anticipated" and rot < 2 and err < 0.01, (hinted.start, rot, err)
        # A hint the frames contradict (the gross one, which ICP cannot repair) loses to a correct
        # estimate even as the incumbent; one ICP brings back to the truth (the turn reversed) may win.
        for hint in (gross, np.linalg.inv(truth)):
            kept = flow.refine_motion(f0, f1, CAMERA, mask, truth, cfg, hints=(("anticipated", hint),))
            rot, err = _errors(kept.transform, s["true"], f0)
            assert rot < 2 and err < 0.01, (kept.start, rot, err)
            assert kept.start == "flow" or hint is not gross


def test_a_hint_keeps_its_margin_only_within_its_trust_region(textureless_door):
    """FlowConfig.hint_trust: the hint's result is its best iterate that moves no region point farther
    than the trust radius from where the hint put it. Without it ICP takes a hint 3 degrees off the
    door's turn to the truth (centimetres away); with a 5 mm radius the result stays within 5 mm of the
    hint, and a wide radius (the fraction of the hint's own displacement) lets it reach the truth."""
    cfg = flow.FlowConfig(icp_angles=(), icp_multistart=False)
    s = textureless_door[0]
    f0, f1 = s["frames"]
    mask, truth = s["true"].inliers, s["true"].transform
    points = backproject(f0.depth, CAMERA)[mask]  # (K, 3) frame-0 region points
    centre = points.mean(axis=0) @ truth[:3, :3].T + truth[:3, 3]
    off = np.eye(4)
    off[:3, :3] = Rotation.from_rotvec(np.radians(3.0) * np.array([0.0, 1.0, 0.0])).as_matrix()
    off[:3, 3] = centre - off[:3, :3] @ centre
    hint = off @ truth
    gross = np.eye(4)
    gross[:3, 3] = [0.5, 0.0, 0.0]
    gross = gross @ truth

    def farthest(t):
        return np.max(
            np.linalg.norm(
                (points @ t[:3, :3].T + t[:3, 3]) - (points @ hint[:3, :3].T + hint[:3, 3]), axis=1
            )
        )

    untrusted = dataclasses.replace(cfg, hint_trust=None)  # the defaults now hold a trust region
    free = flow.refine_motion(f0, f1, CAMERA, mask, gross, untrusted, hints=(("anticipated", hint),))
    assert free.start == "anticipated" and farthest(free.transform) > 0.01
    assert _errors(free.transform, s["true"], f0)[1] < 0.01
    tight = dataclasses.replace(cfg, hint_trust=0.005, hint_trust_fraction=0.0)
    kept = flow.refine_motion(f0, f1, CAMERA, mask, gross, tight, hints=(("anticipated", hint),))
    assert kept.start == "anticipated" and farthest(kept.transform) <= 0.005 + 1e-9
    wide = dataclasses.replace(cfg, hint_trust=0.005, hint_trust_fraction=0.5)
    reached = flow.refine_motion(f0, f1, CAMERA, mask, gross, wide, hints=(("anticipated", hint),))
    assert _errors(reached.transform, s["true"], f0)[1] < 0.01


def test_chromaticity_ignores_shading_and_drops_pairs_of_another_colour():
    """rgb / (r + g + b): equal for a colour and its shaded copy, NaN for dark pixels; in the ICP
    association a surface point of another colour at the right depth is no partner (a lid that lay on
    its base is not the base)."""
    tan = np.array([[108, 95, 59]], np.uint8)
    np.testing.assert_allclose(
        flow.chromaticity(tan), flow.chromaticity((tan * 0.6).astype(np.uint8)), atol=5e-3
    )
    assert np.isnan(flow.chromaticity(np.array([[10, 12, 9]], np.uint8))).all()
    gray = np.array([[117, 117, 117]], np.uint8)
    assert np.linalg.norm(flow.chromaticity(tan) - flow.chromaticity(gray)) > flow.FlowConfig().icp_chroma_tol

    h, w = CAMERA.height, CAMERA.width
    depth = np.full((h, w), 5.0, np.float32)
    frame = Frame(
        rgb=np.broadcast_to(gray.reshape(1, 1, 3), (h, w, 3)).copy(),
        depth=depth,
        body=np.zeros((h, w), np.int32),
        r_wc=np.eye(3),
        eye=np.zeros(3),
    )
    target = flow._Target(frame, CAMERA, flow.FlowConfig().chroma_min_brightness)
    src = backproject(depth, CAMERA).reshape(-1, 3)[::97][:200]  # (K, 3) on the plane z = 5
    normals = np.tile([0.0, 0.0, -1.0], (len(src), 1))
    cfg = flow.FlowConfig()
    same = flow._associate(
        np.eye(4), src, normals, target, 2.0, cfg, src_chroma=flow.chromaticity(np.repeat(gray, len(src), 0))
    )
    other = flow._associate(
        np.eye(4), src, normals, target, 2.0, cfg, src_chroma=flow.chromaticity(np.repeat(tan, len(src), 0))
    )
    assert same["ok"].all() and not other["ok"].any()


def test_hinge_hypotheses_turn_about_the_region_edges():
    """For a flat rectangle, the first four line groups each keep a different edge of the rectangle
    fixed and turn the rest by exactly the listed angles; the last turns about the normal through the
    centroid."""
    # A regular grid: its principal axes are exactly the rectangle's sides.
    u, v = (g.ravel() for g in np.meshgrid(np.linspace(0, 0.6, 31), np.linspace(0, 0.3, 16)))
    frame = Rotation.random(random_state=4).as_matrix()
    points = np.stack([u, v, np.zeros_like(u)], -1) @ frame.T + [0.1, -0.2, 4.0]  # (K, 3) camera frame
    angles = (10.0, 20.0)
    per_line = 2 * len(angles)  # +- each angle
    hyps = flow.hinge_hypotheses(points, angles)
    assert hyps.shape == (5 * per_line, 4, 4)
    np.testing.assert_allclose(np.linalg.det(hyps[:, :3, :3]), 1.0, atol=1e-12)
    turned = np.degrees(Rotation.from_matrix(hyps[:, :3, :3]).magnitude())
    np.testing.assert_allclose(turned, np.tile(np.repeat(angles, 2), 5), atol=1e-9)
    edges = [v == 0, v == 0.3, u == 0, u == 0.6]  # the points on each side of the rectangle
    fixed = []
    for group in range(4):
        block = hyps[group * per_line : (group + 1) * per_line]
        moved = np.einsum("hij,kj->hki", block[:, :3, :3], points) + block[:, None, :3, 3]  # (M, K, 3)
        shift = np.linalg.norm(moved - points, axis=-1)  # (M, K)
        held = [e for e, edge in enumerate(edges) if shift[:, edge].max() < 1e-9]
        assert len(held) == 1, (group, held)
        # Everything else moves: by 2 r sin(angle / 2) at distance r from the hinge line.
        assert shift[:, ~edges[held[0]]].min() > 2 * 0.02 * np.sin(np.radians(min(angles)) / 2) - 1e-9
        fixed += held
    assert sorted(fixed) == [0, 1, 2, 3]  # every edge is a hinge of one group
    c = points.mean(axis=0)
    spin = hyps[4 * per_line :]
    np.testing.assert_allclose(
        spin[:, :3, :3] @ c + spin[:, :3, 3], np.broadcast_to(c, (per_line, 3)), atol=1e-12
    )
