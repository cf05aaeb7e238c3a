"""Long-term anticipation (mjx_iad.anticipation): the filters against scikit-learn / scipy, the Eq. 8
sampler, the part memory, the jitted scoring and state update against the model's own calls, and (with
the shipped checkpoint) the drawer of the two-link cabinet opening within T_max."""

from __future__ import annotations

import copy
import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.distance import cosine
from scipy.spatial.transform import Rotation
from sklearn.cluster import DBSCAN
from sklearn.metrics import adjusted_rand_score

from converters.errors import InputError
from mjx_iad import anticipation
from mjx_iad.anticipation import AnticipationConfig

N = 256  # cloud points of the random-network fixture (a multiple of the small preset's 16)
SMALL = AnticipationConfig(first_points=32, later_points=16, directions=24, max_steps=4, max_parts=3)


# ---------------------------------------------------------------------------------------------
# Pure helpers
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad",
    [
        {"temperature": 0.0},
        {"temperature": -0.3},
        {"min_movability": -0.01},
        {"min_confidence": 1.0},
        {"min_confidence": -0.1},
        {"movability_frame": "world"},
        {"end_state_rule": "first"},
        {"probe_radius": -0.1},
        {"max_probes": -1},
        {"min_alignment": -1.5},
        {"min_alignment": 1.01},
        {"min_success": -0.1},
        {"min_success": 1.0},
    ],
)
def test_config_refuses_bad_values(bad):
    from converters.errors import InputError

    with pytest.raises(InputError, match="AnticipationConfig"):
        AnticipationConfig(**bad)


def test_fibonacci_directions_cover_the_sphere():
    d = anticipation.fibonacci_directions(128)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    assert np.linalg.norm(d.mean(axis=0)) < 0.02
    # Every direction of a dense random set has a lattice direction within ~a lattice spacing.
    probe = np.random.default_rng(0).normal(size=(2000, 3))
    probe /= np.linalg.norm(probe, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip(probe @ d.T, -1, 1)).min(axis=1)).max() < 15.0


def test_motion_features_and_movability_against_scipy():
    rng = np.random.default_rng(1)
    rotvec = rng.normal(size=(50, 3)) * 0.3
    rot = Rotation.from_rotvec(rotvec).as_matrix()
    trans = rng.normal(size=(50, 3)) * 0.1
    f = np.asarray(anticipation.motion_features(rot, trans, 0.05, 0.02, xp=np))
    angle = np.linalg.norm(rotvec, axis=1)
    np.testing.assert_allclose(
        f[:, :3], rotvec / angle[:, None] * np.minimum(1, angle / 0.05)[:, None], atol=1e-9
    )
    t = np.linalg.norm(trans, axis=1)
    np.testing.assert_allclose(f[:, 3:], trans / t[:, None] * np.minimum(1, t / 0.02)[:, None], atol=1e-9)
    # Opening and closing a hinge (inverse motions about the same point) give opposite features.
    back = np.asarray(anticipation.motion_features(np.swapaxes(rot, 1, 2), -trans, 0.05, 0.02, xp=np))
    np.testing.assert_allclose(back, -f, atol=1e-9)
    # Omega = ||I - T||_F of the local 4x4 form, and of the camera-frame transform.
    local = np.tile(np.eye(4), (50, 1, 1))
    local[:, :3, :3], local[:, :3, 3] = rot, trans
    want = np.linalg.norm(np.eye(4) - local, axis=(1, 2))
    np.testing.assert_allclose(anticipation.movability(rot, trans, None, "local", xp=np), want, atol=1e-9)
    np.testing.assert_allclose(anticipation.movability(None, None, local, "camera", xp=np), want, atol=1e-9)


def test_end_state_rules():
    token, hazard = AnticipationConfig(), AnticipationConfig(end_state_rule="hazard")

    def first_end(cfg, es):
        for i in range(len(es)):
            if anticipation.end_state_reached(es[: i + 1], cfg):
                return i
        return None

    unsure = [0.3, 0.3, 0.3, 0.3]
    assert first_end(token, unsure) is None  # no single action crosses 0.5
    assert first_end(hazard, unsure) == 1  # 1 - 0.7^2 = 0.51
    sharp = [0.01, 0.02, 0.97]  # a prior sure of where the limit lies: both rules agree
    assert first_end(token, sharp) == first_end(hazard, sharp) == 2
    # The hazard is 1 - prod(1 - e): 1 - 0.5 * 0.8 = 0.6.
    at = dataclasses.replace(hazard, end_state_threshold=0.599)
    assert anticipation.end_state_reached([0.5, 0.2], at)
    assert not anticipation.end_state_reached([0.5, 0.2], dataclasses.replace(at, end_state_threshold=0.601))
    # "observed": the token, or the executed action left its point still.
    observed = AnticipationConfig(end_state_rule="observed")
    assert not anticipation.end_state_reached(unsure, observed, still=False)
    assert anticipation.end_state_reached(unsure, observed, still=True)
    assert anticipation.end_state_reached(sharp, observed, still=False)  # the token still counts
    assert not anticipation.end_state_reached(unsure, token, still=True)  # only "observed" reads it


def _blobs(rng, centres, per, spread, noise):
    pts = [c + rng.normal(size=(per, len(c))) * spread for c in centres]
    pts.append(rng.uniform(-2, 2, size=(noise, len(centres[0]))))
    return np.concatenate(pts)


def test_dbscan_labels_are_sklearn_dbscan():
    rng = np.random.default_rng(2)
    x = _blobs(rng, [np.r_[1.0, 0, 0, 0, 1, 0], np.r_[-1.0, 0, 0, 0, -1, 0]], 300, 0.05, 60)
    cfg = AnticipationConfig(dbscan_eps=0.3, dbscan_min_samples=10, dbscan_min_fraction=0.0)
    labels = anticipation.dbscan_labels(x, cfg, rng)
    ref = DBSCAN(eps=0.3, min_samples=10).fit(x).labels_
    np.testing.assert_array_equal(labels, ref)
    assert len(set(ref) - {-1}) == 2 and (ref[-60:] == -1).mean() > 0.9


def test_dbscan_subset_agrees_with_full_dbscan():
    """Above dbscan_max_points the subset + nearest-core rule gives full DBSCAN's clusters and noise."""
    rng = np.random.default_rng(3)
    x = _blobs(
        rng,
        [np.r_[1.0, 0, 0, 0, 1, 0], np.r_[-1.0, 0, 0, 0, -1, 0], np.r_[0, 0, 0, 1.0, 0, 0]],
        2000,
        0.05,
        300,
    )
    cfg = AnticipationConfig(
        dbscan_eps=0.3, dbscan_min_samples=10, dbscan_min_fraction=0.0, dbscan_max_points=1500
    )
    labels = anticipation.dbscan_labels(x, cfg, rng)
    ref = DBSCAN(eps=0.3, min_samples=10).fit(x).labels_
    assert adjusted_rand_score(ref[ref >= 0], labels[ref >= 0]) == 1.0
    assert ((labels == -1) == (ref == -1)).mean() > 0.99


def _grid(rng, p=40, u=50):
    """A synthetic (P, U) candidate grid: an 'open' cluster, a 'close' cluster, scattered outliers."""
    feats = np.zeros((p, u, 6))
    kind = rng.integers(0, 3, size=(p, u))  # 0 open, 1 close, 2 outlier
    feats[kind == 0] = np.r_[0, 0, 1.0, 1, 0, 0] + rng.normal(size=((kind == 0).sum(), 6)) * 0.03
    feats[kind == 1] = np.r_[0, 0, -1.0, -1, 0, 0] + rng.normal(size=((kind == 1).sum(), 6)) * 0.03
    feats[kind == 2] = rng.uniform(-3, 3, size=((kind == 2).sum(), 6))
    omega = rng.uniform(0.05, 0.4, size=(p, u))
    omega[kind == 2] = 5.0  # outliers would win every softmax draw if they were not filtered out
    conf = rng.uniform(0.2, 1.0, size=(p, u))
    return conf, omega, feats, kind


def test_select_action_filters_confidence_outliers_and_direction():
    rng = np.random.default_rng(4)
    conf, omega, feats, kind = _grid(rng)
    low = rng.random(conf.shape) < 0.3
    conf[low] = 0.05  # below the 0.1 threshold
    still = rng.random(conf.shape) < 0.1
    omega[still & (kind != 2)] = 0.001  # predicted not to move
    cfg = AnticipationConfig()
    seen = {0: 0, 1: 0}
    for _ in range(60):
        sel = anticipation.select_action(conf, omega, feats, None, cfg, rng)
        i, j = sel.point_slot, sel.direction
        assert conf[i, j] >= 0.1 and omega[i, j] >= cfg.min_movability and kind[i, j] != 2
        seen[int(kind[i, j])] += 1
        assert sel.clusters == 2
    assert min(seen.values()) > 10  # no reference: both directions are possible
    open_ref = np.r_[0, 0, 1.0, 1, 0, 0]
    for ref, want in ((open_ref, 0), (-open_ref, 1)):
        for _ in range(20):
            sel = anticipation.select_action(conf, omega, feats, ref, cfg, rng)
            assert kind[sel.point_slot, sel.direction] == want
    # Nothing consistent with a perpendicular motion: None (the phase ends).
    assert anticipation.select_action(conf, omega, feats, np.r_[1.0, 0, 0, 0, 0, 1], cfg, rng) is None
    assert anticipation.select_action(np.zeros_like(conf), omega, feats, None, cfg, rng) is None


def test_alignment_is_the_cosine_between_pull_and_anticipated_displacement():
    rng = np.random.default_rng(7)
    u = rng.normal(size=(30, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    t = rng.normal(size=(30, 3)) * rng.uniform(0.001, 0.2, size=(30, 1))
    want = [1.0 - cosine(a, b) for a, b in zip(u, t, strict=True)]  # scipy's cosine distance
    np.testing.assert_allclose(anticipation.alignment(u, t), want, atol=1e-9)
    # a vanishing displacement: p does not follow the pull at all
    assert anticipation.alignment(u[:1], np.zeros((1, 3)))[0] == 0.0
    # jax.numpy gives the same (the formula takes xp=)
    np.testing.assert_allclose(
        anticipation.alignment(jnp.asarray(u), jnp.asarray(t), xp=jnp), want, atol=1e-5
    )


def test_select_action_drops_candidates_anticipated_off_the_pull():
    rng = np.random.default_rng(8)
    conf, omega, feats, kind = _grid(rng)
    cosine_grid = rng.uniform(-1.0, 1.0, size=conf.shape)
    cfg = AnticipationConfig(min_alignment=0.5)
    for _ in range(40):
        sel = anticipation.select_action(conf, omega, feats, None, cfg, rng, cosine_grid)
        assert cosine_grid[sel.point_slot, sel.direction] >= 0.5
    # off by default (the paper's loop): the same grid keeps candidates at any angle
    kept = anticipation.passes_filters(conf, omega, AnticipationConfig(), cosine_grid)
    assert (kept == anticipation.passes_filters(conf, omega, AnticipationConfig())).all()
    assert (cosine_grid[kept] < 0.5).any()
    # nothing within the cone: no action
    assert anticipation.select_action(conf, omega, feats, None, cfg, rng, np.full(conf.shape, 0.4)) is None


def test_select_action_drops_candidates_the_success_head_holds_unlikely():
    rng = np.random.default_rng(9)
    conf, omega, feats, kind = _grid(rng)
    success = rng.uniform(0.0, 1.0, size=conf.shape)
    cfg = AnticipationConfig(min_success=0.6)
    for _ in range(40):
        sel = anticipation.select_action(conf, omega, feats, None, cfg, rng, None, success)
        assert success[sel.point_slot, sel.direction] >= 0.6
    off = anticipation.passes_filters(conf, omega, AnticipationConfig(), None, success)
    assert (off == anticipation.passes_filters(conf, omega, AnticipationConfig())).all()
    assert anticipation.select_action(conf, omega, feats, None, cfg, rng, None, success * 0.5) is None


def test_softmax_sampling_follows_eq8():
    rng = np.random.default_rng(5)
    omega = rng.uniform(0.0, 1.0, size=30) + 0.05
    want = np.exp(omega / 0.3)
    want /= want.sum()
    np.testing.assert_allclose(anticipation.softmax_probabilities(omega, 0.3), want, rtol=1e-12)
    draws = 50000
    counts = np.bincount(anticipation.sample_softmax(omega, 0.3, rng, size=draws), minlength=30)
    sd = np.sqrt(want * (1 - want) / draws)  # multinomial: each frequency within 5 standard deviations
    assert (np.abs(counts / draws - want) < 5 * sd).all()
    # select_action draws its action with exactly this sampler over the kept candidates.
    p, u = 6, 5
    feats = np.tile(np.r_[0, 0, 1.0, 1, 0, 0], (p, u, 1)) + rng.normal(size=(p, u, 6)) * 0.01
    cfg = AnticipationConfig(dbscan_min_samples=3)
    for seed in range(20):
        sel = anticipation.select_action(
            np.ones((p, u)), omega.reshape(p, u), feats, None, cfg, np.random.default_rng(seed)
        )
        k = anticipation.sample_softmax(omega, 0.3, np.random.default_rng(seed))
        assert (sel.point_slot, sel.direction) == np.unravel_index(k, (p, u))


def test_success_weight_draws_from_omega_times_the_success_probability():
    """--success-weight: probabilities exp(Omega / T) * P(success) normalised, computed directly;
    select_action then draws with them (the same seed gives the same index), and off it ignores them."""
    rng = np.random.default_rng(6)
    omega = rng.uniform(0.0, 1.0, size=30) + 0.05
    success = rng.uniform(0.0, 1.0, size=30)
    success[3] = 0.0  # read as SUCCESS_FLOOR: a probability, never exactly 0
    want = np.exp(omega / 0.3) * np.maximum(success, anticipation.SUCCESS_FLOOR)
    want /= want.sum()
    np.testing.assert_allclose(anticipation.softmax_probabilities(omega, 0.3, success), want, rtol=1e-10)
    p, u = 6, 5
    feats = np.tile(np.r_[0, 0, 1.0, 1, 0, 0], (p, u, 1)) + rng.normal(size=(p, u, 6)) * 0.01
    weighted = AnticipationConfig(dbscan_min_samples=3, success_weight=True)
    plain = AnticipationConfig(dbscan_min_samples=3)
    for seed in range(20):
        args = (np.ones((p, u)), omega.reshape(p, u), feats, None)
        sel = anticipation.select_action(
            *args, weighted, np.random.default_rng(seed), None, success.reshape(p, u)
        )
        k = anticipation.sample_softmax(omega, 0.3, np.random.default_rng(seed), weight=success)
        assert (sel.point_slot, sel.direction) == np.unravel_index(k, (p, u))
        off = anticipation.select_action(
            *args, plain, np.random.default_rng(seed), None, success.reshape(p, u)
        )
        k = anticipation.sample_softmax(omega, 0.3, np.random.default_rng(seed))
        assert (off.point_slot, off.direction) == np.unravel_index(k, (p, u))


def test_part_memory_update():
    mem = anticipation.PartMemory(10)
    mem.start_part()
    assert mem.current.all() and not mem.examined.any()
    mem.update(np.r_[[True] * 3, [False] * 7])
    mem.update(np.r_[[False] * 2, [True] * 3, [False] * 5])  # B+ follows the latest mask
    np.testing.assert_array_equal(mem.current, np.r_[[False] * 2, [True] * 3, [False] * 5])
    mem.finish_part()  # B <- B or (union of the part's masks)
    np.testing.assert_array_equal(mem.examined, np.r_[[True] * 5, [False] * 5])
    mem.start_part()  # B+ <- 1 - B
    np.testing.assert_array_equal(mem.current, ~mem.examined)
    mem.update(np.ones(10, bool))  # a mask never re-enters examined parts
    np.testing.assert_array_equal(mem.current, ~mem.examined)
    assert mem.unexamined_fraction == 0.5


@pytest.mark.parametrize(
    "rule, examined",
    [
        ("union", [0, 1, 2, 3, 4, 5, 6]),  # every step's mask
        ("first", [0, 1, 2]),  # the first step's only
        ("consensus", [1, 2, 3]),  # in at least 2 of the 3 masks
    ],
)
def test_part_memory_rules(rule, examined):
    masks = [[0, 1, 2], [1, 2, 3, 4], [3, 5, 6, 1, 2]]  # a mask that wanders off over three steps
    mem = anticipation.PartMemory(10, rule)
    mem.start_part()
    for m in masks:
        mem.update(np.isin(np.arange(10), m))
    # B+ is the latest mask whatever the rule
    np.testing.assert_array_equal(mem.current, np.isin(np.arange(10), masks[-1]))
    mem.finish_part()
    np.testing.assert_array_equal(np.flatnonzero(mem.examined), examined)
    mem.start_part()
    np.testing.assert_array_equal(mem.current, ~mem.examined)


def test_part_memory_consensus_falls_back_to_the_first_mask():
    mem = anticipation.PartMemory(6, "consensus")
    mem.start_part()
    for m in ([0, 1], [2, 3], [4, 5]):  # three disjoint masks: no point in two of them
        mem.update(np.isin(np.arange(6), m))
    mem.finish_part()
    np.testing.assert_array_equal(np.flatnonzero(mem.examined), [0, 1])


def test_part_memory_rule_is_validated():
    import evaluate

    with pytest.raises(InputError, match="part_memory"):
        AnticipationConfig(part_memory="intersection")
    with pytest.raises(ValueError, match="intersection"):
        anticipation.PartMemory(4, "intersection")
    (flag,) = [a for a in evaluate._parser()._actions if "--part-memory" in a.option_strings]
    assert tuple(flag.choices) == anticipation.PART_MEMORY_RULES
    with pytest.raises(InputError, match="mask_rule"):
        AnticipationConfig(mask_rule="reverse")
    (flag,) = [a for a in evaluate._parser()._actions if "--mask-rule" in a.option_strings]
    assert tuple(flag.choices) == anticipation.MASK_RULES


# ---------------------------------------------------------------------------------------------
# The jitted calls (a randomly initialised small network: shapes, wiring and formulas, not skill)
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def random_prior():
    from mjx_iad.model.config import MotionPriorConfig
    from mjx_iad.model.motion_prior import MotionPrior

    model = MotionPrior(MotionPriorConfig.small())
    rng = np.random.default_rng(0)
    xyz = (rng.normal(size=(1, N, 3)) * 0.3 + [0, 0, 5]).astype(np.float32)
    params = jax.jit(model.init)(
        jax.random.PRNGKey(0),
        xyz,
        np.zeros((1, N, 6), np.float32),
        np.zeros((1, 2), np.int32),
        xyz[:, :2],
        xyz[:, :2],
    )["params"]
    # Spread the motion head's output so that predictions are not all the identity.
    out = dict(params["motion_head"]["out"])
    out["kernel"] = jax.random.normal(jax.random.PRNGKey(1), out["kernel"].shape) * 0.3
    params = {**params, "motion_head": {**params["motion_head"], "out": out}}
    return anticipation.Prior(model, params, N, SMALL)


def _cloud(seed):
    rng = np.random.default_rng(seed)
    xyz = (rng.normal(size=(N, 3)) * 0.3 + [0, 0, 5]).astype(np.float32)
    n = rng.normal(size=(N, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n *= np.where(np.sum(n * xyz, 1) > 0, -1.0, 1.0)[:, None]
    return {"xyz": xyz, "rgb": rng.uniform(size=(N, 3)).astype(np.float32), "normal": n.astype(np.float32)}


def _score(prior, clouds, weights, tracked, num_points, seeds):
    dirs = np.stack([anticipation.fibonacci_directions(SMALL.directions)] * len(clouds)).astype(np.float32)
    xyz = jnp.asarray(np.stack([c["xyz"] for c in clouds]))
    feats = jnp.asarray(np.stack([np.concatenate([c["rgb"], c["normal"]], -1) for c in clouds]))
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    return (
        prior.score(
            prior.params,
            xyz,
            feats,
            jnp.asarray(weights, jnp.float32),
            jnp.asarray(tracked, jnp.int32),
            num_points,
            keys,
            jnp.asarray(dirs),
        ),
        xyz,
        feats,
        dirs,
    )


def test_score_draws_candidates_in_the_region_and_matches_the_model(random_prior):
    from mjx_iad.model.motion_prior import MotionPrior

    prior = random_prior
    clouds = [_cloud(0), _cloud(1)]
    region = np.zeros((2, N), bool)
    region[0, :100], region[1, 50:60] = True, True  # fewer region points than candidates: repeats
    s, xyz, feats, dirs = _score(prior, clouds, region, [-1, 7], SMALL.later_points, [0, 1])
    cand = np.asarray(s.cloud_index)
    assert region[0][cand[0]].all()
    assert cand[1, 0] == 7 and region[1][cand[1, 1:]].all()  # slot 0 holds the tracked point
    # The grid equals the model's own motion() on the same (point, direction) pairs.
    f = jax.jit(lambda p, x, y: prior.model.apply({"params": p}, x, y, method=MotionPrior.encode))(
        prior.params, xyz, feats
    )
    idx = jnp.repeat(jnp.asarray(cand), SMALL.directions, axis=1)
    pos = jnp.take_along_axis(xyz, idx[..., None], axis=1)
    m = jax.jit(partial(prior.model.apply, method=MotionPrior.motion))(
        {"params": prior.params},
        f,
        idx,
        pos,
        jnp.tile(jnp.asarray(dirs), (1, cand.shape[1], 1)),
    )
    shape = (2, cand.shape[1], SMALL.directions)
    np.testing.assert_allclose(
        s.transform, np.asarray(m.transform).reshape(*shape, 4, 4), rtol=1e-4, atol=1e-4
    )
    np.testing.assert_allclose(s.confidence, np.asarray(m.confidence).reshape(shape), atol=1e-6)
    assert (np.asarray(s.success) == 1.0).all()  # a prior without a success head: every candidate passes
    rot, t = np.asarray(s.rotation), np.asarray(s.local_translation)
    np.testing.assert_allclose(
        s.movability, np.sqrt(((np.eye(3) - rot) ** 2).sum((-1, -2)) + (t**2).sum(-1)), rtol=1e-4, atol=1e-6
    )
    # Batching objects does not change an object's scores.
    one, *_ = _score(prior, [clouds[0], clouds[0]], region[[0, 0]], [-1, -1], SMALL.later_points, [0, 0])
    np.testing.assert_array_equal(np.asarray(one.cloud_index)[0], cand[0])
    np.testing.assert_allclose(np.asarray(one.transform)[0], np.asarray(s.transform)[0], rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("change", [{"min_success": 0.5}, {"success_weight": True}])
def test_a_success_floor_or_weight_is_refused_for_a_prior_without_the_head(random_prior, change):
    with pytest.raises(InputError, match="success head"):
        anticipation.Prior(random_prior.model, random_prior.params, N, dataclasses.replace(SMALL, **change))


def test_advance_moves_the_predicted_mask(random_prior):
    from mjx_iad.model.motion_prior import MotionPrior

    prior = random_prior
    c = _cloud(2)
    s, xyz, feats, _ = _score(prior, [c, c], np.ones((2, N)), [-1, -1], SMALL.later_points, [0, 0])
    rot = Rotation.from_rotvec([0.0, 0.4, 0.1]).as_matrix()
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = rot, [0.05, -0.02, 0.1]
    allowed = np.ones((2, N), bool)
    allowed[1, N // 2 :] = False
    point = np.array([3, 4], np.int32)
    mask, new_xyz, new_n = (
        np.asarray(a)
        for a in prior.advance(
            prior.params,
            s.features,
            xyz,
            feats[..., 3:],
            jnp.asarray(point),
            jnp.tile(transform, (2, 1, 1)),
            jnp.asarray(allowed),
        )
    )
    logits = np.asarray(
        jax.jit(partial(prior.model.apply, method=MotionPrior.mask))(
            {"params": prior.params}, s.features, jnp.asarray(point)[:, None], xyz
        )
    )[:, 0]
    want = ((logits > 0) & allowed) | (np.arange(N)[None] == point[:, None])
    np.testing.assert_array_equal(mask, want)
    for b in range(2):
        moved = c["xyz"] @ rot.T + transform[:3, 3]
        np.testing.assert_allclose(new_xyz[b][mask[b]], moved[mask[b]], atol=1e-5)
        np.testing.assert_array_equal(new_xyz[b][~mask[b]], c["xyz"][~mask[b]])
        turned = c["normal"] @ rot.T
        turned *= np.where(np.sum(turned * moved, 1) > 0, -1.0, 1.0)[:, None]  # facing the camera
        np.testing.assert_allclose(new_n[b][mask[b]], turned[mask[b]], atol=1e-5)


def test_mutual_mask_keeps_the_points_whose_own_mask_holds_p(random_prior):
    """reverse_mask[k, i] is mask(i)[p_k] (the N x N masks of every point, transposed), and the mutual
    rule's step mask is the forward mask where the reverse one agrees (a copy of the prior with the
    other rule shares its compiled calls)."""
    from mjx_iad.model.motion_prior import MotionPrior

    prior = random_prior
    c = _cloud(5)
    s, xyz, feats, _ = _score(prior, [c], np.ones((1, N)), [-1], SMALL.later_points, [0])
    every = prior.masks(s.features, xyz)  # (N as p, N)
    point = np.array([7], np.int32)
    reverse = np.asarray(
        jax.jit(partial(prior.model.apply, method=MotionPrior.reverse_mask))(
            {"params": prior.params}, s.features, jnp.asarray(point)[:, None], xyz
        )
    )[0, 0]
    np.testing.assert_allclose(reverse, every[:, point[0]], rtol=1e-5, atol=1e-5)
    allowed = np.ones((1, N), bool)
    args = (prior.params, s.features, xyz, feats[..., 3:], jnp.asarray(point), jnp.eye(4)[None], allowed)
    forward = np.asarray(prior.advance(*args)[0])[0]
    mutual_prior = copy.copy(prior)
    mutual_prior.cfg = dataclasses.replace(SMALL, mask_rule="mutual")
    mutual = np.asarray(mutual_prior.advance(*args)[0])[0]
    want = ((every[point[0]] > 0) & (every[:, point[0]] > 0)) | (np.arange(N) == point[0])
    np.testing.assert_array_equal(mutual, want)
    np.testing.assert_array_equal(forward, (every[point[0]] > 0) | (np.arange(N) == point[0]))
    assert mutual.sum() < forward.sum()  # a random network's masks are far from symmetric


def test_planner_invariants(random_prior):
    """Memory, budgets and phases of whole plans (any network): parts never reuse examined points."""
    cfg = dataclasses.replace(SMALL, min_movability=0.0)
    prior = copy.copy(random_prior)  # shares the compiled calls (they read only the motion-feature settings)
    prior.cfg = cfg
    plans = anticipation.anticipate(prior, [_cloud(3), _cloud(4)], [3, 4])
    for plan in plans:
        assert plan.parts and plan.stop_reason in ("unexamined", "no_movable_region", "max_parts")
        examined = np.zeros(N, bool)
        for part in plan.parts:
            assert 1 <= len(part.steps) <= cfg.max_steps
            order = [anticipation.PHASES.index(s.phase) for s in part.steps]
            assert order == sorted(order)  # forward, then overshoot, then reverse
            for s in part.steps:
                assert not (s.mask & examined).any() and s.mask[s.cloud_index]
                np.testing.assert_allclose(np.linalg.norm(s.direction), 1.0, atol=1e-5)
            assert not (part.mask & examined).any()
            examined |= part.mask
        assert len(plan.parts) <= cfg.max_parts


def test_probes_end_still_first_actions(random_prior):
    """probe_radius > 0: a part whose first executed action left its point still is a one-step probe that
    adds only its mask's points near p to B and does not count towards max_parts; moving parts go on."""
    cfg = dataclasses.replace(SMALL, min_movability=0.0, probe_radius=0.4, max_probes=3, max_parts=2)
    prior = copy.copy(random_prior)
    prior.cfg = cfg
    cloud = _cloud(5)

    def plan_with(still_actions):
        executed = []

        def feedback(i, advance):  # the actions numbered in still_actions leave their point still
            still = len(executed) in still_actions
            executed.append(still)
            if still:
                return advance.xyz, advance.normal, True, advance.mask
            moved = advance.xyz.copy()
            moved[advance.mask] += [0.0, 0.0, -0.05]
            return moved, advance.normal, False, advance.mask

        (plan,) = anticipation.anticipate(prior, [cloud], [5], feedback=feedback)
        assert len(executed) == sum(len(p.steps) for p in plan.parts)
        return plan

    plan = plan_with({0, 1})
    assert [p.probe for p in plan.parts[:2]] == [True, True] and plan.probes == 2
    assert [len(p.steps) for p in plan.parts[:2]] == [1, 1]
    assert len(plan.parts) - plan.probes <= cfg.max_parts and not any(p.probe for p in plan.parts[2:])
    examined = np.zeros(N, bool)
    for part in plan.parts:
        for s in part.steps:
            assert not (s.mask & examined).any()
        if part.probe:
            near = np.linalg.norm(part.start_xyz - part.steps[0].position, axis=-1) <= cfg.probe_radius
            assert 0 < (part.mask & near).sum() <= part.mask.sum()
            examined |= part.mask & near  # only the patch: the rest of the mask stays open to later parts
        else:
            examined |= part.mask
    # Every action still: probes up to max_probes, then the parts run as in the paper's loop.
    plan = plan_with(set(range(1000)))
    assert plan.probes == cfg.max_probes and all(p.probe for p in plan.parts[: cfg.max_probes])
    assert not any(p.probe for p in plan.parts[cfg.max_probes :])
    with pytest.raises(ValueError, match="feedback"):
        anticipation.anticipate(prior, [cloud], [5])


def test_world_frame_actions():
    r_wc = Rotation.from_rotvec([0.3, -1.0, 0.5]).as_matrix()
    eye = np.array([1.0, 2.0, 3.0])
    p, u = anticipation.to_world(np.array([0.1, 0.2, 5.0]), np.array([0.0, 0.0, 1.0]), r_wc, eye)
    np.testing.assert_allclose(p, r_wc @ [0.1, 0.2, 5.0] + eye)
    np.testing.assert_allclose(u, r_wc[:, 2])
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = Rotation.from_rotvec([0, 0.2, 0]).as_matrix(), [0.1, 0, 0]
    tw = anticipation.camera_motion_to_world(t, r_wc, eye)
    x_c = np.array([0.3, -0.2, 4.0])
    np.testing.assert_allclose(
        tw[:3, :3] @ (r_wc @ x_c + eye) + tw[:3, 3], r_wc @ (t[:3, :3] @ x_c + t[:3, 3]) + eye, atol=1e-12
    )


# ---------------------------------------------------------------------------------------------
# With the shipped checkpoint
# ---------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_shipped_prior_opens_the_drawer_within_tmax(two_link_model):
    from mjx_iad.evaluation import DEFAULT_CHECKPOINT
    from mjx_iad.execution import Scene

    if not (DEFAULT_CHECKPOINT / "params.msgpack").is_file():
        pytest.skip(f"no shipped motion prior at {DEFAULT_CHECKPOINT} (train.py exports it)")
    prior = anticipation.Prior.load(DEFAULT_CHECKPOINT)
    with Scene(two_link_model, (200.0, 30.0), prior.engine_config.camera) as scene:
        cloud = scene.cloud(prior.num_points, 0)
        plan = anticipation.anticipate(
            prior, [{"xyz": cloud.xyz, "rgb": cloud.rgb, "normal": cloud.normal}], [0]
        )[0]
        drawer = scene.model.body("link_0").id
        for part in plan.parts:
            for step in part.steps:
                scene.act(step.position, step.direction, keep_frames=False)
        q = [scene.joint_value(drawer, qpos) for qpos in scene.qpos_history]
    (lo, hi), _ = scene.joint_range(drawer)
    assert max(q) >= lo + 0.9 * (hi - lo), (
        f"drawer opened to {max(q):.3f} of [{lo}, {hi}] in {len(q) - 1} actions"
    )
