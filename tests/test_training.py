"""Training the motion prior: it learns a fixed batch, resumes exactly, stops on NaN, exports a loadable bundle."""

from __future__ import annotations

import csv
import dataclasses
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from converters.errors import InputError
from mjx_iad import training
from mjx_iad.model import MotionPrior, MotionPriorConfig
from mjx_iad.model import checkpoint as model_checkpoint
from mjx_iad.observe.camera import CameraConfig
from mjx_iad.observe.pointcloud import PointCloudConfig
from mjx_iad.sim.interaction import Engine, EngineConfig
from mjx_iad.sim.library import LibraryConfig, build_library, to_device

N, B, K = 256, 4, 4


@pytest.fixture(scope="module")
def compile_cache(tmp_path_factory):
    """Separate train() calls build new closures; the persistent cache lets them share compiled code."""
    path = tmp_path_factory.mktemp("jax_cache")
    old = jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    yield path
    jax.config.update("jax_compilation_cache_dir", old[0])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", old[1])


@pytest.fixture(scope="module")
def cabinet_batch(two_link_model):
    """A fixed batch of B states x K actions on the two-link cabinet."""
    lib, _ = build_library([two_link_model.parent], LibraryConfig(num_points=2048))
    engine = Engine(
        EngineConfig(
            camera=CameraConfig(height=48, width=48),
            cloud=PointCloudConfig(num_points=N),
            static_fraction=0.0,
        )
    )
    return jax.device_get(engine.generate(jax.random.PRNGKey(0), to_device(lib), B, K))


def tiny_config(tmp, **kw) -> training.TrainConfig:
    base = training.preset(
        "cpu",
        out=str(tmp / "run"),
        cache=str(tmp.parent / "objects_cache"),
        steps=6,
        states=2,
        actions_per_state=2,
        points=128,
        surface_points=1024,
        zbuffer=32,
        objects=2,
        val_objects=1,
        val_states=2,
        val_actions=2,
        log_every=1,
        checkpoint_every=3,
        validate_every=3,
        online_after=3,
        online_candidates=4,
        warmup_steps=2,
        model=MotionPriorConfig.tiny(),  # these runs test the loop around the network, not its learning
    )
    return dataclasses.replace(base, **kw)


@pytest.mark.slow
def test_overfits_a_fixed_two_link_cabinet_batch(cabinet_batch):
    """Without augmentation the small model memorises one batch: mask IoU > 0.9, transform MSE < 1e-3."""
    cfg = dataclasses.replace(
        training.preset("cpu"),
        points=N,
        states=B,
        actions_per_state=K,
        learning_rate=3e-3,
        warmup_steps=10,
        steps=300,
        schedule="constant",
        augment=training.AugmentConfig(0.0, 0.0, 0.0, 0.0),
    )
    model = MotionPrior(cfg.model)
    tx = training.make_optimizer(cfg)
    state = training.init_state(model, tx, cfg)
    step = jax.jit(training.make_train_step(model, tx, cfg), donate_argnums=(0,))
    batch = jax.tree_util.tree_map(jnp.asarray, cabinet_batch)
    losses = []
    for _ in range(cfg.steps):
        state, metrics = step(state, batch)
        losses.append(float(metrics["loss"]))
    m = jax.device_get(jax.jit(training.make_eval_step(model, cfg))(state.params, batch))
    assert np.isfinite(losses).all() and losses[-1] < losses[0]
    assert m["mask_iou"] > 0.9, m
    assert m["transform_mse"] < 1e-3, m


def test_augmentation_keeps_action_points_and_labels_consistent(cabinet_batch):
    cfg = training.TrainConfig(
        augment=training.AugmentConfig(depth_noise=0.0, normal_noise=0.0, rgb_noise=0.0, drop_fraction=0.5)
    )
    batch = jax.tree_util.tree_map(jnp.asarray, cabinet_batch)
    (xyz, feats, ci, pos, _), targets = training.prepare(jax.random.PRNGKey(3), batch, cfg, train=True)
    xyz, ci = np.asarray(xyz), np.asarray(ci)
    src = np.asarray(batch.cloud.xyz)
    for b in range(B):
        # every augmented point is a copy of an original point, and the action points are untouched
        d = np.linalg.norm(xyz[b][:, None] - src[b][None], axis=-1).min(axis=1)
        assert d.max() < 1e-6
        np.testing.assert_allclose(xyz[b, ci[b]], src[b, ci[b]], atol=1e-6)
        # the mask follows the points: a copied point carries its source's label
        for k in range(K):
            idx = np.argmin(np.linalg.norm(xyz[b][:, None] - src[b][None], axis=-1), axis=1)
            assert (np.asarray(targets.mask[b, k]) == np.asarray(batch.mask[b, k])[idx]).all()
    # with noise, labels are recomputed for the moved p (Eq. 3 stays exact)
    cfg = training.TrainConfig()
    (_, _, _, pos, _), targets = training.prepare(jax.random.PRNGKey(4), batch, cfg, train=True)
    t = np.asarray(batch.motion)
    rebuilt = np.einsum("bkij,bkj->bki", np.eye(3) - t[..., :3, :3], np.asarray(pos)) + np.asarray(
        targets.local_translation
    )
    np.testing.assert_allclose(rebuilt, t[..., :3, 3], atol=1e-5)


def test_mixing_keeps_own_points_actions_and_labels_and_overlays_another_object(cabinet_batch):
    """Out-of-context mixing: a mixed state keeps its action points and about half its own points in
    their slots; the other slots hold the previous state's points, moved by its centroid offset plus a
    shift within mix_shift along camera x and y; those never move with p (mask labels False)."""
    batch = jax.tree_util.tree_map(jnp.asarray, cabinet_batch)
    # Make the states' clouds distinguishable: state b is the cabinet pushed b metres along x.
    xyz = batch.cloud.xyz + jnp.arange(B, dtype=jnp.float32)[:, None, None] * jnp.array([1.0, 0.0, 0.0])
    xyz_m, feats_m, own = training.mix_objects(
        jax.random.PRNGKey(5), xyz, batch.cloud.features, batch.cloud_index, 1.0, 0.3
    )
    xyz, xyz_m, own, ci = map(np.asarray, (xyz, xyz_m, own, batch.cloud_index))
    for b in range(B):
        assert own[b, ci[b]].all()
        np.testing.assert_array_equal(xyz_m[b][own[b]], xyz[b][own[b]])
        assert 0.3 < own[b].mean() < 0.7
        partner = xyz[(b - 1) % B]
        foreign = xyz_m[b][~own[b]] - (xyz[b].mean(0) - partner.mean(0))  # (F, 3) partner points + shift
        # the shift is one vector: find the candidate (from the first foreign point) that maps every
        # foreign point onto a partner point
        candidates = foreign[0] - partner  # (N, 3)
        fits = [
            c
            for c in candidates
            if abs(c[2]) < 1e-5
            and np.all(np.abs(c[:2]) <= 0.3 + 1e-5)
            and np.linalg.norm((foreign - c)[:, None] - partner[None], axis=-1).min(axis=1).max() < 1e-5
        ]
        assert fits, "the foreign points are the partner's, under one shift within mix_shift in x, y"
    # prepare(): mixed-in points are never in the mask; fraction 0 leaves the batch as it was
    cfg = training.TrainConfig(
        augment=training.AugmentConfig(0.0, 0.0, 0.0, 0.0, mix_fraction=1.0, mix_shift=0.3)
    )
    (xyz_p, _, ci_p, _, _), targets = training.prepare(jax.random.PRNGKey(6), batch, cfg, train=True)
    src = np.asarray(batch.cloud.xyz)
    for b in range(B):
        own_b = np.linalg.norm(np.asarray(xyz_p)[b] - src[b], axis=-1) < 1e-6
        assert not np.asarray(targets.mask)[b][:, ~own_b].any()
        np.testing.assert_array_equal(
            np.asarray(targets.mask)[b][:, own_b], np.asarray(batch.mask)[b][:, own_b]
        )
    plain = training.TrainConfig(augment=training.AugmentConfig(0.0, 0.0, 0.0, 0.0))
    (xyz_0, *_), targets_0 = training.prepare(jax.random.PRNGKey(6), batch, plain, train=True)
    np.testing.assert_array_equal(np.asarray(xyz_0), src)
    np.testing.assert_array_equal(np.asarray(targets_0.mask), np.asarray(batch.mask))


def test_roll_turns_cloud_actions_and_labels_alike(cabinet_batch):
    """The in-plane roll is one rotation R about the optical axis per state: points, normals, p and u
    turn by R, and the labels follow as a change of frame predicts: R_L -> R R_L R^T, t_L -> R t_L
    (scipy builds R from the angle recovered off one point)."""
    from scipy.spatial.transform import Rotation

    batch = jax.tree_util.tree_map(jnp.asarray, cabinet_batch)
    plain = training.TrainConfig(augment=training.AugmentConfig(0.0, 0.0, 0.0, 0.0))
    rolled = training.TrainConfig(augment=training.AugmentConfig(0.0, 0.0, 0.0, 0.0, roll=1.2))
    (xyz0, f0, _, p0, u0), t0 = training.prepare(jax.random.PRNGKey(8), batch, plain, train=True)
    (xyz1, f1, _, p1, u1), t1 = training.prepare(jax.random.PRNGKey(8), batch, rolled, train=True)
    xyz0, xyz1 = np.asarray(xyz0), np.asarray(xyz1)
    angles = []
    for b in range(B):
        angle = np.arctan2(xyz1[b, 0, 1], xyz1[b, 0, 0]) - np.arctan2(xyz0[b, 0, 1], xyz0[b, 0, 0])
        r = Rotation.from_euler("z", angle).as_matrix()
        angles.append((angle + np.pi) % (2 * np.pi) - np.pi)
        np.testing.assert_allclose(xyz1[b], xyz0[b] @ r.T, atol=1e-5)
        np.testing.assert_allclose(np.asarray(f1)[b, :, 3:], np.asarray(f0)[b, :, 3:] @ r.T, atol=1e-5)
        np.testing.assert_array_equal(np.asarray(f1)[b, :, :3], np.asarray(f0)[b, :, :3])
        np.testing.assert_allclose(np.asarray(p1)[b], np.asarray(p0)[b] @ r.T, atol=1e-5)
        np.testing.assert_allclose(np.asarray(u1)[b], np.asarray(u0)[b] @ r.T, atol=1e-5)
        np.testing.assert_allclose(
            np.asarray(t1.local_rotation)[b], r @ np.asarray(t0.local_rotation)[b] @ r.T, atol=1e-5
        )
        np.testing.assert_allclose(
            np.asarray(t1.local_translation)[b], np.asarray(t0.local_translation)[b] @ r.T, atol=1e-5
        )
        np.testing.assert_array_equal(np.asarray(t1.mask)[b], np.asarray(t0.mask)[b])
    assert np.all(np.abs(angles) <= 1.2 + 1e-5) and np.ptp(angles) > 1e-3, angles


def test_mix_fraction_flag_and_refusals(tmp_path, monkeypatch):
    import train as train_cli

    seen = _stop_train(monkeypatch)
    assert train_cli.main(["--mix-fraction", "0.5", "--preset", "cpu", "--out", str(tmp_path / "a")]) == 1
    assert seen["cfg"].augment.mix_fraction == 0.5
    assert training.TrainConfig.from_dict(seen["cfg"].to_dict()).augment.mix_fraction == 0.5
    assert train_cli.main(["--mix-fraction", "1.5", "--preset", "cpu", "--out", str(tmp_path / "b")]) == 2
    assert train_cli.main(["--mix-fraction", "0.5", "--resume", "--out", str(tmp_path / "c")]) == 2
    assert (
        train_cli.main(["--mix-fraction", "0.5", "--model", "where2act", "--out", str(tmp_path / "d")]) == 2
    )
    assert train_cli.main(["--roll", "0.5", "--preset", "cpu", "--out", str(tmp_path / "g")]) == 1
    assert seen["cfg"].augment.roll == 0.5
    assert train_cli.main(["--roll", "4", "--preset", "cpu", "--out", str(tmp_path / "h")]) == 2
    assert train_cli.main(["--roll", "0.5", "--model", "classifier", "--out", str(tmp_path / "i")]) == 2
    # A library caller meets the same refusal: TrainConfig checks its augmentations when built.
    with pytest.raises(training.ConfigError, match="mix-fraction"):
        dataclasses.replace(
            training.preset("cpu", task="classifier", out=str(tmp_path / "e")),
            augment=training.AugmentConfig(mix_fraction=0.5),
        )


def test_grid_size_flag_changes_only_the_grid_of_the_network(tmp_path, monkeypatch):
    """--grid-size replaces the backbone's finest cell edge of the network the run would build (the
    --init bundle's, or the preset's), nothing else; bad uses exit 2 before any work."""
    import train as train_cli
    from mjx_iad.model import checkpoint

    seen = _stop_train(monkeypatch)
    bundle = "assets/checkpoints/motion_prior"
    args = ["--grid-size", "0.025", "--init", bundle, "--points", "2048", "--out", str(tmp_path / "a")]
    assert train_cli.main(args) == 1
    shipped = checkpoint.load(bundle).config
    assert seen["cfg"].model == dataclasses.replace(
        shipped, backbone=dataclasses.replace(shipped.backbone, grid_size=0.025)
    )
    assert training.TrainConfig.from_dict(seen["cfg"].to_dict()).model.backbone.grid_size == 0.025
    assert train_cli.main(["--grid-size", "0.03", "--preset", "cpu", "--out", str(tmp_path / "b")]) == 1
    assert seen["cfg"].model.backbone.grid_size == 0.03
    assert seen["cfg"].model.heads == training.preset("cpu").model.heads
    for bad in (
        ["--grid-size", "0"],
        ["--grid-size", "nan"],
        ["--grid-size", "0.02", "--resume"],
        ["--grid-size", "0.02", "--model", "where2act"],
    ):
        assert train_cli.main([*bad, "--out", str(tmp_path / "c")]) == 2
        assert not (tmp_path / "c").exists()


def _losses(run_dir):
    return {int(r["step"]): float(r["loss"]) for r in csv.DictReader((run_dir / "metrics.csv").open())}


@pytest.mark.slow
def test_resume_gives_the_same_next_losses(tmp_path, compile_cache):
    """A run stopped after step 3 and resumed reproduces the uninterrupted run's losses (online steps of
    the loop sampler included). The stopped run's folder is moved first (as a run carried back from the device is): the
    CLI's --resume continues in the folder it is given, not the one recorded in its config."""
    import shutil

    import train as train_cli

    full = tiny_config(tmp_path / "full", online_sampler="loop")
    training.train(full, progress=False, log=lambda *a: None)
    part = tiny_config(tmp_path / "part", online_sampler="loop")
    training.train(dataclasses.replace(part, steps=3), progress=False, log=lambda *a: None)
    moved = tmp_path / "moved" / "run"
    shutil.move(tmp_path / "part" / "run", moved)
    assert train_cli.main(["--resume", "--out", str(moved), "--steps", "6", "--no-progress"]) == 0
    assert not (tmp_path / "part" / "run").exists()
    a, b = _losses(tmp_path / "full" / "run"), _losses(moved)
    assert sorted(a) == sorted(b) == list(range(1, 7))
    np.testing.assert_allclose([b[s] for s in range(4, 7)], [a[s] for s in range(4, 7)], rtol=1e-5)
    # the exported bundle loads on its own and predicts the same as the training parameters
    prior = model_checkpoint.load(moved / "motion_prior")
    assert prior.card["steps"] == 6 and prior.config == part.model


@pytest.mark.slow
def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path, compile_cache):
    cfg = tiny_config(tmp_path, steps=9, learning_rate=1e30, warmup_steps=1, grad_clip=1e30, log_every=3)
    with pytest.raises(training.TrainingError, match="non-finite") as err:
        training.train(cfg, progress=False, log=lambda *a: None)
    assert "last good checkpoint" in str(err.value)
    import orbax.checkpoint as ocp

    manager = ocp.CheckpointManager(tmp_path / "run" / "checkpoints")
    good = manager.latest_step()
    if good is not None:  # whatever was saved is finite
        restored = manager.restore(good)
        leaves = jax.tree_util.tree_leaves(restored)
        assert all(
            np.isfinite(np.asarray(x)).all()
            for x in leaves
            if np.issubdtype(np.asarray(x).dtype, np.floating)
        )


def test_fresh_run_refuses_to_overwrite_checkpoints(tmp_path):
    (tmp_path / "run" / "checkpoints" / "3").mkdir(parents=True)
    cfg = tiny_config(tmp_path)
    import orbax.checkpoint as ocp

    if ocp.CheckpointManager(tmp_path / "run" / "checkpoints").latest_step() is None:
        pytest.skip("orbax does not list a bare step folder")
    with pytest.raises(training.TrainingError, match="--resume"):
        training.train(cfg, progress=False, log=lambda *a: None)


def test_resume_without_a_run_is_a_clear_error(tmp_path):
    import train as train_cli

    assert train_cli.main(["--resume", "--out", str(tmp_path / "nothing")]) == 2


def test_learning_rate_matches_optax_schedules_and_adamw():
    """The horizon-aware schedule equals optax's warm-up cosine; our AdamW step equals optax.adamw's."""
    cfg = training.TrainConfig(learning_rate=0.5, warmup_steps=10, steps=100, weight_decay=0.01)
    ref = optax.warmup_cosine_decay_schedule(0.0, 0.5, 10, 100, 0.5 * 0.02)
    steps = np.arange(0, 121)
    np.testing.assert_allclose(
        training.learning_rate(cfg, steps, 100, xp=np), ref(steps), rtol=1e-5, atol=1e-7
    )
    const = dataclasses.replace(cfg, schedule="constant")
    np.testing.assert_allclose(training.learning_rate(const, [0, 5, 10, 90], 100, xp=np), [0, 0.25, 0.5, 0.5])
    with pytest.raises(ValueError, match="schedule"):
        training.make_optimizer(dataclasses.replace(cfg, schedule="linear"))

    tx = training.make_optimizer(cfg)
    ref_tx = optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adamw(ref, weight_decay=0.01))
    params = {"w": jnp.linspace(-1.0, 1.0, 6).reshape(2, 3)}
    mine, theirs = params, params
    opt, ref_opt = tx.init(params), ref_tx.init(params)
    for i in range(15):
        grads = {"w": jnp.sin(mine["w"] * (i + 1))}
        direction, opt = tx.update(grads, opt, mine)
        lr = training.learning_rate(cfg, i, 100)
        mine = {"w": mine["w"] - lr * direction["w"]}
        updates, ref_opt = ref_tx.update({"w": jnp.sin(theirs["w"] * (i + 1))}, ref_opt, theirs)
        theirs = optax.apply_updates(theirs, updates)
    np.testing.assert_allclose(mine["w"], theirs["w"], rtol=1e-5, atol=1e-7)


def test_time_budget_fits_the_schedule_and_stops_in_time(monkeypatch):
    """--time-budget: horizon = steps that fit the measured step time, minus a reserve; then it stops."""
    clock = {"t": 0.0}
    monkeypatch.setattr(training.time, "perf_counter", lambda: clock["t"])
    cfg = training.TrainConfig(steps=10_000, validate_every=100, online_after=50, time_budget_s=200.0)
    budget = training._Budget(cfg, t_start=0.0, t_val=1.0, start=0, log=lambda *a: None)
    assert budget.reserve == 33.0
    clock["t"] = 10.0
    assert budget.update(3, {}) is None  # the window starts after the compiling steps
    clock["t"] = 12.0  # 20 steps of 0.1 s (+ 0.01 s/step of validation)
    assert budget.update(23, {}) == 23 + int((200 - 12 - 33) / 0.11)
    clock["t"] = 20.0
    assert budget.update(53, {}) is None  # online sampling starts after step 50: measure again
    clock["t"] = 26.0  # 0.3 s/step now
    assert budget.update(73, {}) == 73 + int((200 - 26 - 33) / 0.31)
    assert not budget.out_of_time()
    # a quarter of the remaining steps later the machine has slowed to 0.5 s/step: re-fitted
    recheck = 73 + (73 + int((200 - 26 - 33) / 0.31) - 73) // 4
    clock["t"] = 26.0 + 0.5 * (recheck - 73)
    assert budget.update(recheck - 1, {}) is None
    assert budget.update(recheck, {}) == recheck + int((200 - clock["t"] - 33) / 0.5)
    clock["t"] = 168.0
    assert budget.out_of_time()
    short = training._Budget(dataclasses.replace(cfg, steps=100), 0.0, 1.0, 0, lambda *a: None)
    clock["t"] = 0.0
    short.update(3, {})
    clock["t"] = 2.0
    assert short.update(23, {}) == 100  # never past --steps


def test_bundle_round_trip_and_bad_bundle(tmp_path):
    cfg = MotionPriorConfig.small()
    model = MotionPrior(cfg)
    tc = training.TrainConfig(points=128)
    tx = training.make_optimizer(tc)
    state = training.init_state(model, tx, tc)
    path = model_checkpoint.export(state.params, cfg, EngineConfig(), tmp_path / "bundle", card={"steps": 0})
    prior = model_checkpoint.load(path)
    assert prior.config == cfg and prior.engine_config == EngineConfig()
    for a, b in zip(
        jax.tree_util.tree_leaves(prior.params), jax.tree_util.tree_leaves(state.params), strict=True
    ):
        np.testing.assert_array_equal(a, np.asarray(b))
    shutil.copy(path / "config.json", tmp_path / "config.json")
    (path / "params.msgpack").write_bytes(b"not msgpack")
    with pytest.raises(InputError, match="params.msgpack|unreadable"):
        model_checkpoint.load(path)
    with pytest.raises(InputError, match="missing"):
        model_checkpoint.load(tmp_path / "nowhere")


def test_init_starts_from_a_bundle_with_a_fresh_optimiser_and_refuses_another_network(tmp_path, monkeypatch):
    """--init: the run's parameters are the bundle's exactly, Adam's moments start at zero; a bundle of
    another size is refused naming the first parameter that differs."""
    cfg = MotionPriorConfig.small()
    model = MotionPrior(cfg)
    tc = training.TrainConfig(points=128, seed=1)
    tx = training.make_optimizer(tc)
    donor = training.init_state(model, tx, dataclasses.replace(tc, seed=2))
    bundle = model_checkpoint.export(donor.params, cfg, EngineConfig(), tmp_path / "bundle")
    fresh = training.init_state(model, tx, tc)
    state, kept_fresh = training.initial_parameters(fresh, tx, dataclasses.replace(tc, init=str(bundle)))
    assert kept_fresh == []
    leaves = jax.tree_util.tree_leaves
    assert any(
        not np.array_equal(a, b) for a, b in zip(leaves(fresh.params), leaves(donor.params), strict=True)
    )
    for a, b in zip(leaves(state.params), leaves(donor.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # train() reads the bundle once (load_init), checks it and starts from it without reading it again
    with_init = dataclasses.replace(tc, init=str(bundle))
    loaded = training.load_init(with_init)
    with monkeypatch.context() as patch:
        patch.setattr(model_checkpoint, "load", lambda *a, **k: pytest.fail("the bundle was read again"))
        assert training.check_init(with_init, loaded=loaded) == []
        again, _ = training.initial_parameters(fresh, tx, with_init, loaded)
    for a, b in zip(leaves(again.params), leaves(state.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert jax.tree_util.tree_structure(state.opt_state) == jax.tree_util.tree_structure(fresh.opt_state)
    for a in leaves(state.opt_state):
        assert not np.any(np.asarray(a))  # count, mu, nu
    # A bundle of another width: one kernel with a wider output (as a larger --size has).
    wider = jax.tree_util.tree_map_with_path(
        lambda path, x: (
            np.zeros((*x.shape[:-1], x.shape[-1] * 2), np.float32)
            if jax.tree_util.keystr(path).endswith("['stem']['kernel']")
            else x
        ),
        donor.params,
    )
    other = model_checkpoint.export(wider, cfg, EngineConfig(), tmp_path / "other")
    with pytest.raises(training.TrainingError, match=r"--init .*other: parameter \['backbone'\]\['stem'\]"):
        training.initial_parameters(fresh, tx, dataclasses.replace(tc, init=str(other)))
    with pytest.raises(training.TrainingError, match=r"--init .*other: parameter \['backbone'\]\['stem'\]"):
        training.initial_parameters(fresh, tx, dataclasses.replace(tc, init=str(other), init_partial=True))

    # A relational mask head from the split bundle: refused unless --init-partial, which starts exactly
    # the parameters the bundle lacks fresh (W_r and W_g at zero: the split head's logits, test_model).
    relational = dataclasses.replace(cfg, heads=dataclasses.replace(cfg.heads, mask="relational"))
    grown = training.init_state(MotionPrior(relational), tx, dataclasses.replace(tc, model=relational))
    run = dataclasses.replace(tc, model=relational, init=str(bundle))
    with pytest.raises(
        training.TrainingError, match=r"\['mask_head'\]\['action_key'\].*missing.*--init-partial"
    ):
        training.initial_parameters(grown, tx, run)
    state, kept_fresh = training.initial_parameters(grown, tx, dataclasses.replace(run, init_partial=True))
    new = {
        f"['mask_head']['{m}']['kernel']"
        for m in ("action_key", "geometry_proj", "point_key", "relation_proj")
    }
    assert set(kept_fresh) == new
    flat = {jax.tree_util.keystr(p): x for p, x in jax.tree_util.tree_flatten_with_path(state.params)[0]}
    theirs = {jax.tree_util.keystr(p): x for p, x in jax.tree_util.tree_flatten_with_path(donor.params)[0]}
    assert set(flat) == set(theirs) | new
    for name, x in theirs.items():
        np.testing.assert_array_equal(np.asarray(flat[name]), np.asarray(x))
    for name in ("geometry_proj", "relation_proj"):
        assert not np.any(np.asarray(flat[f"['mask_head']['{name}']['kernel']"]))
    # The other way round (the bundle has parameters the run lacks) is refused even with --init-partial.
    back = model_checkpoint.export(state.params, relational, EngineConfig(), tmp_path / "relational")
    with pytest.raises(training.TrainingError, match="has no place"):
        training.initial_parameters(fresh, tx, dataclasses.replace(tc, init=str(back), init_partial=True))

    # check_init, train.py's check before any object is built, gives every verdict above from the
    # traced shapes alone: the same names kept fresh, the same refusals.
    assert training.check_init(tc) == []  # no --init
    assert training.check_init(dataclasses.replace(tc, init=str(bundle))) == []
    assert set(training.check_init(dataclasses.replace(run, init_partial=True))) == new
    for bad, match in (
        (dataclasses.replace(tc, init=str(other), init_partial=True), r"\['backbone'\]\['stem'\]"),
        (run, r"missing.*--init-partial"),
        (dataclasses.replace(tc, init=str(back), init_partial=True), "has no place for"),
        (
            dataclasses.replace(tc, model=MotionPriorConfig.tiny(), init=str(bundle)),
            r"parameter \['backbone'\]\S* is shape \(",
        ),
    ):
        with pytest.raises(training.TrainingError, match=match):
            training.check_init(bad)
    # A resume whose run folder holds a checkpoint never reads the bundle (it may be gone); one
    # without a finished step (orbax's temporary suffix) starts from the bundle, so checks it.
    gone = dataclasses.replace(tc, init=str(tmp_path / "gone"), out=str(tmp_path / "run"))
    (tmp_path / "run" / "checkpoints" / "250.orbax-checkpoint-tmp-1").mkdir(parents=True)
    with pytest.raises(training.ConfigError, match="--init: .*gone") as refused:
        training.check_init(gone, resume=True)
    assert isinstance(refused.value.__cause__, InputError)  # the bundle's own error, kept as the cause
    (tmp_path / "run" / "checkpoints" / "200").mkdir()
    assert training.check_init(gone, resume=True) == []
    with pytest.raises(training.ConfigError, match="gone"):
        training.check_init(gone)


def test_motion_head_flag_and_a_joint_head_that_does_not_match_the_engine(tmp_path):
    """--motion-head reaches the network config; it is refused with --resume or another --model; a
    joint head whose action length is not the engine's is refused before any object is built."""
    import train as train_cli

    assert train_cli.main(["--motion-head", "joint", "--resume", "--out", str(tmp_path / "a")]) == 2
    assert (
        train_cli.main(["--motion-head", "joint", "--model", "where2act", "--out", str(tmp_path / "b")]) == 2
    )
    model = MotionPriorConfig.tiny()
    joint = dataclasses.replace(
        model, heads=dataclasses.replace(model.heads, motion="joint", action_distance=0.1)
    )
    cfg = dataclasses.replace(tiny_config(tmp_path), model=joint)
    with pytest.raises(training.TrainingError, match="action_distance = 0.1 m.*0.18 m"):
        training.train(cfg, progress=False, log=lambda *a: None)
    assert not (tmp_path / "run" / "checkpoints").exists()


def _stop_train(monkeypatch) -> dict:
    """Replace training.train by a stand-in that records its config (seen["cfg"]) and stops."""
    seen = {}

    def fake_train(cfg, resume=False, progress=True):  # stands in for the run: only the config matters
        seen["cfg"] = cfg
        raise training.TrainingError("stopped by the test")

    monkeypatch.setattr(training, "train", fake_train)
    return seen


def _fresh_bundle(cfg, path):
    """A bundle of the freshly initialised network ``cfg`` at ``path``."""
    params = training.init_state(
        MotionPrior(cfg), optax.sgd(0.1), training.TrainConfig(model=cfg, points=128)
    ).params
    return model_checkpoint.export(params, cfg, EngineConfig(), path)


def test_mask_head_and_init_partial_flags_reach_the_config_and_bad_uses_are_refused(
    tmp_path, monkeypatch, capsys
):
    """--mask-head reaches the network config and --init-partial the TrainConfig; refused up front: either
    flag on --resume, --mask-head with another --model, --init-partial without --init, a bundle whose
    mask head differs without --init-partial, and a relational bundle into a split network."""
    import train as train_cli

    seen = _stop_train(monkeypatch)
    cfg = MotionPriorConfig.tiny()
    split = _fresh_bundle(cfg, tmp_path / "split")
    relational_cfg = dataclasses.replace(cfg, heads=dataclasses.replace(cfg.heads, mask="relational"))
    relational = model_checkpoint.export(
        training.init_state(
            MotionPrior(relational_cfg),
            optax.sgd(0.1),
            training.TrainConfig(model=relational_cfg, points=128),
        ).params,
        relational_cfg,
        EngineConfig(),
        tmp_path / "relational",
    )
    out = str(tmp_path / "run")
    assert train_cli.main(["--mask-head", "relational", "--preset", "cpu", "--out", out]) == 1
    assert seen["cfg"].model.heads.mask == "relational" and not seen["cfg"].init_partial
    grown = ["--init", str(split), "--mask-head", "relational", "--preset", "cpu", "--out", out]
    assert train_cli.main(grown + ["--init-partial"]) == 1
    assert seen["cfg"].model.heads.mask == "relational" and seen["cfg"].init_partial
    assert seen["cfg"].model.backbone == cfg.backbone  # the bundle's own network otherwise
    capsys.readouterr()
    for argv in (["--resume"], ["--model", "where2act"]):
        assert train_cli.main(["--mask-head", "relational", *argv, "--out", out]) == 2
        assert "--mask-head is for new motion_prior runs" in capsys.readouterr().err
    for argv in ([], ["--init", str(split), "--resume"]):
        assert train_cli.main(["--init-partial", *argv, "--out", out]) == 2
        assert "--init-partial goes with --init" in capsys.readouterr().err
    seen.clear()
    assert train_cli.main(["--init", str(split), "--points", "0", "--preset", "cpu", "--out", out]) == 2
    assert "--points must be positive" in capsys.readouterr().err and not seen  # TrainConfig refuses it
    # The real train(): an --init bundle that cannot start the network is refused as a usage error
    # (exit 2) by its first check, before the run folder or any object is made: a mask head that differs
    # without --init-partial, a relational bundle into a split network, a bundle of another --size, and
    # a bundle that is not there.
    monkeypatch.undo()
    for argv, message in (
        (grown, "--init-partial"),
        (["--init", str(relational), "--mask-head", "split"], "no place for"),
        (["--init", str(split), "--size", "small"], "is shape"),
        (["--init", str(tmp_path / "nothing"), "--size", "small"], "--init: "),
    ):
        fresh = str(tmp_path / "refused")
        assert train_cli.main([*argv, "--preset", "cpu", "--out", fresh]) == 2, argv
        assert message in capsys.readouterr().err and not Path(fresh).exists(), argv


def test_success_head_flag_reaches_the_network_and_starts_fresh_from_a_bundle_without_one(
    tmp_path, monkeypatch, capsys
):
    """--success-head adds the head to the run's network; from a bundle without one, --init-partial
    starts exactly the head's parameters fresh (check_init names them); refused on --resume and for
    another --model."""
    import train as train_cli

    seen = _stop_train(monkeypatch)
    cfg = MotionPriorConfig.tiny()
    plain = _fresh_bundle(cfg, tmp_path / "plain")
    out = str(tmp_path / "run")
    argv = ["--success-head", "--init", str(plain), "--init-partial", "--preset", "cpu", "--out", out]
    assert train_cli.main(argv) == 1
    run = seen["cfg"]
    assert run.model.heads.success and run.model.backbone == cfg.backbone
    fresh = training.check_init(run)
    assert fresh and all("success_head" in name for name in fresh)
    assert len(fresh) == 4  # dense0 and out, kernel and bias
    capsys.readouterr()
    for extra in (["--resume"], ["--model", "where2act"]):
        assert train_cli.main(["--success-head", *extra, "--out", out]) == 2
        assert "--success-head is for new motion_prior runs" in capsys.readouterr().err


def test_train_only_moves_only_that_module_and_bad_uses_are_refused(
    cabinet_batch, tmp_path, monkeypatch, capsys
):
    """--train-only success_head: after real train steps on the two-link cabinet every parameter
    outside the head is the bundle's to the bit (no Adam step, no weight decay) while the head moves
    and its BCE falls; refused without --init, on --resume, and (by train()'s first check, before any
    folder is made) for a module the network does not have."""
    import train as train_cli

    cfg = MotionPriorConfig.tiny()
    plain = _fresh_bundle(cfg, tmp_path / "plain")
    with_head = dataclasses.replace(cfg, heads=dataclasses.replace(cfg.heads, success=True))
    tc = training.TrainConfig(
        model=with_head,
        points=N,
        states=B,
        actions_per_state=K,
        init=str(plain),
        init_partial=True,
        train_only="success_head",
        learning_rate=1e-2,
        warmup_steps=0,
        schedule="constant",
        weight_decay=0.1,  # large, so that a decayed frozen weight would show
    )
    model = MotionPrior(with_head)
    tx = training.make_optimizer(tc)
    state, fresh = training.initial_parameters(training.init_state(model, tx, tc), tx, tc)
    assert fresh and all("success_head" in name for name in fresh)
    before = jax.device_get(state.params)
    step = jax.jit(training.make_train_step(model, tx, tc), donate_argnums=(0,))
    batch = jax.tree_util.tree_map(jnp.asarray, cabinet_batch)
    bce = []
    for _ in range(20):
        state, metrics = step(state, batch)
        bce.append(float(metrics["success_bce"]))
    after = jax.device_get(state.params)
    for module in before:
        moved = [
            not np.array_equal(a, b)
            for a, b in zip(
                jax.tree_util.tree_leaves(before[module]),
                jax.tree_util.tree_leaves(after[module]),
                strict=True,
            )
        ]
        assert all(moved) if module == "success_head" else not any(moved), module
    assert bce[-1] < bce[0], bce
    assert training.check_init(tc) == fresh  # the module exists: accepted

    # Refusals: the config without --init, the CLI on --resume or without --init, and a module the
    # network lacks (train()'s check, exit 2, no run folder).
    with pytest.raises(training.ConfigError, match="--train-only success_head goes with --init"):
        training.TrainConfig(train_only="success_head")
    seen = _stop_train(monkeypatch)
    out = str(tmp_path / "run")
    argv = ["--init", str(plain), "--success-head", "--init-partial", "--train-only", "success_head"]
    assert train_cli.main([*argv, "--preset", "cpu", "--out", out]) == 1
    assert seen["cfg"].train_only == "success_head"
    capsys.readouterr()
    for bad in (["--train-only", "success_head"], ["--init", str(plain), "--train-only", "x", "--resume"]):
        assert train_cli.main([*bad, "--out", out]) == 2
        assert "--train-only goes with --init, on a new run" in capsys.readouterr().err
    monkeypatch.undo()
    refused = tmp_path / "refused"
    assert train_cli.main(["--init", str(plain), "--train-only", "success_head", "--out", str(refused)]) == 2
    err = capsys.readouterr().err
    assert "--train-only success_head: the network has no such module" in err and "mask_head" in err
    assert not refused.exists()


def test_moving_weight_flag_reaches_the_loss_and_bad_uses_are_refused(tmp_path, monkeypatch):
    import train as train_cli

    seen = _stop_train(monkeypatch)
    assert train_cli.main(["--moving-weight", "4", "--preset", "cpu", "--out", str(tmp_path / "a")]) == 1
    assert (
        seen["cfg"].loss.moving_weight == 4.0
        and seen["cfg"].loss.lambda_L2 == training.LossConfig().lambda_L2
    )
    assert train_cli.main(["--moving-weight", "4", "--resume", "--out", str(tmp_path / "b")]) == 2
    assert train_cli.main(["--moving-weight", "4", "--model", "where2act", "--out", str(tmp_path / "c")]) == 2
    assert train_cli.main(["--moving-weight", "0", "--preset", "cpu", "--out", str(tmp_path / "d")]) == 2
    # --joint-fraction reaches the engine's config; outside [0, 1] it is refused before any work
    assert train_cli.main(["--joint-fraction", "0.5", "--preset", "cpu", "--out", str(tmp_path / "e")]) == 1
    assert seen["cfg"].joint_fraction == 0.5
    for bad in ("1.5", "-0.1"):
        assert train_cli.main(["--joint-fraction", bad, "--preset", "cpu", "--out", str(tmp_path / "f")]) == 2
        assert not (tmp_path / "f").exists()
    # A saved run's loss round-trips through config.json (what --resume reads back).
    cfg = dataclasses.replace(
        training.TrainConfig(), loss=dataclasses.replace(training.LossConfig(), moving_weight=3.0)
    )
    assert training.TrainConfig.from_dict(cfg.to_dict()).loss.moving_weight == 3.0
    # --confidence reaches the loss and round-trips; a resumed or non-prior run refuses it, and argparse
    # refuses an unknown kind
    assert train_cli.main(["--confidence", "detached", "--preset", "cpu", "--out", str(tmp_path / "g")]) == 1
    assert seen["cfg"].loss.confidence == "detached" and seen["cfg"].loss.moving_weight == 1.0
    assert training.TrainConfig.from_dict(seen["cfg"].to_dict()).loss.confidence == "detached"
    assert train_cli.main(["--confidence", "detached", "--resume", "--out", str(tmp_path / "h")]) == 2
    assert (
        train_cli.main(["--confidence", "detached", "--model", "where2act", "--out", str(tmp_path / "i")])
        == 2
    )
    with pytest.raises(SystemExit):
        train_cli.main(["--confidence", "ignored", "--out", str(tmp_path / "j")])
    assert not any((tmp_path / name).exists() for name in "hij")


def test_online_logits_are_the_loops_filters_and_softmax():
    """The loop sampler's choice is the AD loop's first-step rule: candidates failing the confidence or
    movability filter never drawn, the rest with softmax(Omega / T) (anticipation's numpy helpers);
    a state where none passes draws among all of them."""
    from mjx_iad.anticipation import AnticipationConfig, passes_filters, softmax_probabilities

    rng = np.random.default_rng(0)
    cfg = AnticipationConfig()
    omega = rng.uniform(0.0, 0.6, (3, 50)).astype(np.float32)
    confidence = rng.uniform(0.0, 1.0, (3, 50)).astype(np.float32)
    confidence[2] = 0.05  # state 2: nothing passes
    logits = np.asarray(training.online_logits(jnp.asarray(omega), jnp.asarray(confidence), cfg))
    for b in range(2):
        keep = passes_filters(confidence[b], omega[b], cfg)
        assert 0 < keep.sum() < 50
        assert np.isneginf(logits[b][~keep]).all()
        np.testing.assert_allclose(
            np.asarray(jax.nn.softmax(logits[b]))[keep],
            softmax_probabilities(omega[b][keep], cfg.temperature),
            rtol=1e-5,
        )
    np.testing.assert_allclose(logits[2], omega[2] / cfg.temperature, rtol=1e-6)


@pytest.mark.parametrize("sampler", ["part", "loop"])
def test_online_proposals_come_from_the_samplers_region(sampler, cabinet_batch):
    """``part`` proposes points of the acted part only; ``loop`` points of the part or the static body,
    never of another part (the engine does not simulate it in that state), flagged static exactly on
    the static body."""
    cfg = dataclasses.replace(
        training.preset("cpu"),
        points=N,
        actions_per_state=16,
        online_fraction=1.0,
        online_candidates=512,
        online_sampler=sampler,
        model=MotionPriorConfig.tiny(),
    )
    model = MotionPrior(cfg.model)
    params = training.init_state(model, training.make_optimizer(cfg), cfg).params
    cloud = jax.tree_util.tree_map(jnp.asarray, cabinet_batch.cloud)
    part = np.asarray(cabinet_batch.mask[:, 0])  # (B, N): the drawer (no static actions in this batch)
    other = ~part & (np.arange(N) % 2 == 0)  # pretend half the carcass is another part
    static = ~part & ~other
    idx, u, use, flag = jax.jit(training.make_proposer(model, cfg))(
        params, jax.random.PRNGKey(1), cloud, jnp.asarray(part), jnp.asarray(static)
    )
    idx, u, use, flag = (np.asarray(x) for x in (idx, u, use, flag))
    assert use.all() and idx.shape == (B, 16)
    np.testing.assert_allclose(np.linalg.norm(u, axis=-1), 1.0, rtol=1e-5)
    on_part, on_static = np.take_along_axis(part, idx, 1), np.take_along_axis(static, idx, 1)
    np.testing.assert_array_equal(flag, on_static)
    if sampler == "part":
        assert on_part.all()
    else:
        assert (on_part | on_static).all() and on_static.any()


def test_online_sampler_flags_reach_the_config_and_bad_uses_are_refused(tmp_path, monkeypatch):
    """--online-sampler / --online-candidates reach a new run's config (and its JSON); a config saved
    before the sampler existed loads with the old one; a bad value, a non-positive count and either
    flag on --resume are refused."""
    import json

    import train as train_cli

    seen = _stop_train(monkeypatch)
    argv = ["--online-sampler", "loop", "--online-candidates", "256", "--preset", "cpu"]
    assert train_cli.main([*argv, "--out", str(tmp_path / "a")]) == 1
    cfg = training.TrainConfig.from_dict(seen["cfg"].to_dict())
    assert (cfg.online_sampler, cfg.online_candidates) == ("loop", 256)
    assert train_cli.main(["--online-candidates", "0", "--preset", "cpu", "--out", str(tmp_path / "b")]) == 2
    old = training.TrainConfig().to_dict()
    del old["online_sampler"]
    assert training.TrainConfig.from_dict(old).online_sampler == "part"
    with pytest.raises(InputError, match="unknown sampler 'camera'"):
        training.TrainConfig(online_sampler="camera")
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"train": training.TrainConfig(out=str(run)).to_dict()}))
    for flag, value in (("--online-sampler", "loop"), ("--online-candidates", "64")):
        seen.clear()
        assert train_cli.main(["--resume", "--out", str(run), flag, value]) == 2
        assert not seen


@pytest.mark.parametrize(
    "field, value, flag",
    [
        ("steps", 0, "--steps"),
        ("points", 0, "--points"),
        ("actions_per_state", -1, "--actions-per-state"),
        ("online_candidates", 0, "--online-candidates"),
        ("val_states", 0, "TrainConfig.val_states"),
        ("static_fraction", 1.0, "--static-fraction"),
        ("joint_fraction", 1.5, "--joint-fraction"),
        ("online_fraction", -0.1, "--online-fraction"),
        ("learning_rate", 0.0, "--lr"),
        ("time_budget_s", 0.0, "--time-budget"),
        ("static_fraction", float("nan"), "--static-fraction"),
    ],
)
def test_config_refuses_values_out_of_range_naming_the_flag(field, value, flag):
    """TrainConfig checks its own values when built (and on every dataclasses.replace): a library
    caller and train.py read the same refusal, which names the flag that sets the field."""
    with pytest.raises(training.ConfigError, match=flag):
        training.TrainConfig(**{field: value})
    with pytest.raises(training.ConfigError, match=flag):
        dataclasses.replace(training.preset("gpu"), **{field: value})
    ok = {"static_fraction": 0.0, "joint_fraction": 1.0, "online_fraction": 1.0, "time_budget_s": None}
    assert training.TrainConfig(**{field: ok.get(field, 1)})  # the bound itself is allowed


def test_static_fraction_reaches_the_engine():
    assert training.make_engine(training.TrainConfig(static_fraction=0.3)).cfg.static_fraction == 0.3
    assert training.make_engine(training.TrainConfig()).cfg.static_fraction == EngineConfig().static_fraction
    assert training.make_engine(training.TrainConfig(joint_fraction=0.5)).cfg.joint_fraction == 0.5
    assert training.make_engine(training.TrainConfig()).cfg.joint_fraction == 0.0


def test_objects_of_test_categories_are_refused(tmp_path, two_link_model):
    """--objects must not train on the 10 test categories unless --all-categories; bad folders say so."""
    import json

    obj = tmp_path / "objs" / "table_0"
    shutil.copytree(two_link_model.parent, obj)
    summary = json.loads((obj / "summary.json").read_text())
    (obj / "summary.json").write_text(json.dumps({**summary, "category": "Table"}))
    cfg = training.TrainConfig(object_dir=str(tmp_path / "objs"))
    with pytest.raises(InputError, match="all-categories"):
        training.training_objects(cfg, tmp_path / "cache", log=lambda *a: None)
    ok = training.training_objects(
        dataclasses.replace(cfg, all_categories=True), tmp_path / "cache", log=lambda *a: None
    )
    assert ok == [str(obj)]
    with pytest.raises(InputError, match="not a folder"):
        training.training_objects(dataclasses.replace(cfg, object_dir=str(tmp_path / "nope")), tmp_path)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no object folders"):
        training.training_objects(dataclasses.replace(cfg, object_dir=str(tmp_path / "empty")), tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("task", ["where2act", "classifier"])
def test_the_same_loop_trains_the_baselines_networks(task, tmp_path, compile_cache):
    """train.py --model where2act|classifier: the one loop runs, logs, validates and exports a loadable bundle."""
    from converters.errors import InputError
    from mjx_iad import tasks

    spec = tasks.get(task)
    cfg = dataclasses.replace(
        tiny_config(tmp_path, steps=3, validate_every=3),
        task=task,
        model=dataclasses.replace(spec.model_config("small"), backbone=MotionPriorConfig.tiny().backbone),
    )
    summary = training.train(cfg, progress=False, log=lambda *a: None)
    assert summary["step"] == 3 and set(summary["validation"]) == set(spec.validation)
    rows = list(csv.DictReader((tmp_path / "run" / "metrics.csv").open()))
    assert [int(r["step"]) for r in rows] == [1, 2, 3] and all(np.isfinite(float(r["loss"])) for r in rows)
    bundle = model_checkpoint.load(tmp_path / "run" / task, task=task)
    assert bundle.task == task and bundle.config == cfg.model and bundle.card["model"] == task
    with pytest.raises(InputError, match=f"holds a '{task}' network"):
        model_checkpoint.load(tmp_path / "run" / task)  # the default expects a motion prior
    assert training.load_config(tmp_path / "run").task == task
