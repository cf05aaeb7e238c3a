"""Training the motion prior on the fly from the MJX engine (paper, sections 3.2 and 4.2).

No dataset on disk: every step the engine generates a fresh batch of B observed states x K actions
(:meth:`mjx_iad.sim.interaction.Engine.generate`) on the device from the step's key, and the pure
:func:`make_train_step` consumes it. A pair is therefore never stale (it is made with the step that
uses it), and the data stream is a function of (seed, step) alone, so ``--resume`` continues it
exactly. After ``online_after`` steps a fraction of each state's actions is chosen where the current
model predicts the part moves (online sampling, paper ref. [28]).

Data parallel over every visible device (:mod:`jax.sharding`): the states axis of the batch is
sharded on a one-axis ``data`` mesh, parameters and optimiser state are replicated, and XLA inserts
the gradient all-reduce. One code path serves 1 and many devices (and, after
``jax.distributed.initialize``, many hosts).

Checkpoints: an orbax ``CheckpointManager`` under ``OUT/checkpoints`` (atomic: orbax writes to a
temporary folder and renames it), every ``checkpoint_every`` steps and at exit, SIGINT/SIGTERM
included. ``OUT/config.json`` holds the training, model and engine configuration, so a run and its
checkpoints rebuild from the folder alone; :func:`mjx_iad.model.checkpoint.export` writes the small
inference bundle (parameters + config + card) that evaluation loads.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from mjx_iad.model import LossConfig, MotionPrior, MotionPriorConfig
from mjx_iad.objects.registry import TEST_CATEGORIES, TRAIN_CATEGORIES


class TrainingError(RuntimeError):
    """A training run cannot go on (non-finite loss, incompatible resume); the message says why and what to do."""


class ConfigError(TrainingError):
    """A run that cannot start: a value out of range (:class:`TrainConfig` refuses it when built) or an
    ``--init`` bundle that does not fit the network (:func:`check_init`). Raised before any work;
    train.py exits 2 (a usage error) on it, 1 on the other :class:`TrainingError` s."""


ONLINE_SAMPLERS = ("part", "loop")  # TrainConfig.online_sampler
# TrainConfig's counts that must be >= 1, with the train.py flag that sets each (None: no flag does).
COUNT_FLAGS = (
    ("steps", "--steps"),
    ("states", "--states"),
    ("actions_per_state", "--actions-per-state"),
    ("points", "--points"),
    ("surface_points", None),
    ("zbuffer", None),
    ("objects", "--num-objects"),
    ("val_objects", None),
    ("val_states", None),
    ("val_actions", None),
    ("log_every", "--log-every"),
    ("checkpoint_every", "--checkpoint-every"),
    ("validate_every", "--validate-every"),
    ("keep_checkpoints", None),
    ("online_candidates", "--online-candidates"),
)


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AugmentConfig:
    """Make the prior robust to the clouds of a real depth camera (rendered RGB-D at evaluation)."""

    depth_noise: float = 0.003  # metres, std of a shift along each point's viewing ray
    normal_noise: float = 0.15  # std of a Gaussian added to unit normals before renormalising
    rgb_noise: float = 0.03  # std added to colours in [0, 1]
    drop_fraction: float = (
        0.15  # points replaced by copies of other points (static shapes; never action points)
    )
    # Out-of-context mixing (the motion prior only; :func:`mix_objects`): the share of states whose
    # cloud keeps half its points and takes the other half from another state's object, shifted in
    # the image plane by up to ``mix_shift`` metres. 0 (the default): every cloud shows one object.
    mix_fraction: float = 0.0
    mix_shift: float = 0.5  # metres, camera x and y
    # In-plane rotation (the motion prior only; :func:`roll_about_optical_axis`): each state's cloud,
    # actions and motions turned about the camera's optical axis by an angle uniform in [-roll, roll]
    # radians. 0 (the default): the camera's up stays the world's.
    roll: float = 0.0


@dataclass(frozen=True)
class TrainConfig:
    out: str = "runs/train"
    cache: str | None = None  # where generated/converted objects are cached (default: OUT)
    preset: str = "cpu"
    task: str = "motion_prior"  # which network (mjx_iad.tasks): motion_prior | where2act | classifier
    steps: int = 300
    states: int = 8  # B observed states per step
    actions_per_state: int = 8  # K actions per state (one backbone pass serves all K)
    points: int = 512  # N points per cloud
    surface_points: int = 4096  # P surface samples per object (the observation pool)
    zbuffer: int = 64  # z-buffer resolution of the engine's camera (pixels per side)
    objects: int = 11  # procedural training objects, cycled over the 11 training categories
    object_dir: str | None = None  # a folder of PartNet-Mobility-style objects instead
    all_categories: bool = False  # allow --objects of test categories
    val_objects: int = 10  # procedural objects of the 10 TEST categories (never trained on)
    val_states: int = 32
    val_actions: int = 4
    learning_rate: float = 2e-3
    warmup_steps: int = 30
    schedule: str = "cosine"  # cosine | constant (after the warm-up)
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    seed: int = 0
    log_every: int = 1
    checkpoint_every: int = 100
    validate_every: int = 100
    keep_checkpoints: int = 2
    # Share of actions on static (non-movable) points, labelled with the identity. The paper records
    # 5%; the anticipation draws its first candidates among all unexamined points, mostly static ones,
    # so a prior that must reject them may want more (README, Training the motion prior).
    static_fraction: float = 0.05
    # Share of the part actions pulled along the part's joint (EngineConfig.joint_fraction; 0: the
    # paper's u uniform on the sphere).
    joint_fraction: float = 0.0
    init: str | None = None  # a motion-prior bundle whose parameters start the run (fine-tuning)
    # with init: any parameter of this run's network that the bundle lacks (a head option it did not
    # have, e.g. HeadConfig.mask = "relational", or extra blocks) keeps its fresh initialisation
    # instead of failing; the run's log names them
    init_partial: bool = False
    # with init: the one parameter module that trains (a top-level submodule of the network, e.g.
    # "success_head"); every other parameter keeps the bundle's value exactly, so a head added to a
    # trained prior learns without changing what the prior already anticipates, and the data may be
    # drawn for that head alone (e.g. more static actions). None: every parameter trains.
    train_only: str | None = None
    online_after: int = 100  # steps of uniform actions before online sampling starts
    online_fraction: float = 0.3  # share of each state's actions chosen by the model's movability
    online_candidates: int = 32  # candidate (point, direction) pairs scored per state
    online_temperature: float = 0.3  # softmax temperature over movability (paper, Eq. 8)
    # Which candidates the online sampler scores, and how (make_proposer): "part" (points of the acted
    # part, the camera-frame Omega) or "loop" (points of the acted part AND the static body, the AD
    # loop's local-frame Omega and its confidence / movability filters): the actions the loop would
    # choose, including those on static points it wrongly holds movable, get the engine's labels.
    online_sampler: str = "part"
    chunk: int | None = None  # engine vmap chunk (device memory)
    time_budget_s: float | None = None  # wall seconds for this invocation; sets the schedule's horizon
    model: Any = field(default_factory=MotionPriorConfig.small)  # the task's network config
    loss: LossConfig = field(default_factory=LossConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def __post_init__(self):
        from converters.errors import require_choice

        require_choice(self.online_sampler, ONLINE_SAMPLERS, "TrainConfig.online_sampler", "sampler")
        # Each field's bound, named by its train.py flag (the fields a flag sets) so that a CLI user and a
        # library caller read the same refusal.
        for name, flag in COUNT_FLAGS:
            value = getattr(self, name)
            if not value >= 1:
                if flag:
                    raise ConfigError(f"{flag} must be positive (got {value}; TrainConfig.{name})")
                raise ConfigError(f"TrainConfig.{name} must be positive (got {value})")
        for name, flag, low, high, closed in (
            ("static_fraction", "--static-fraction", 0.0, 1.0, False),
            ("joint_fraction", "--joint-fraction", 0.0, 1.0, True),
            ("online_fraction", "--online-fraction", 0.0, 1.0, True),
        ):
            value = getattr(self, name)
            if not (low <= value <= high and (closed or value < high)):
                bounds = f"[{low:g}, {high:g}{']' if closed else ')'}"
                raise ConfigError(f"{flag} must be in {bounds} (got {value}; TrainConfig.{name})")
        if not (self.learning_rate > 0 and self.warmup_steps >= 0 and self.online_after >= 0):
            raise ConfigError(
                f"--lr must be positive and --warmup, --online-after not negative (got {self.learning_rate}, "
                f"{self.warmup_steps}, {self.online_after})"
            )
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise ConfigError(
                f"--time-budget must be positive (got {self.time_budget_s} s; TrainConfig.time_budget_s)"
            )
        if self.train_only is not None and not self.init:
            raise ConfigError(
                f"--train-only {self.train_only} goes with --init: it freezes every other parameter at the "
                "bundle's values, and a fresh network's would stay random (TrainConfig.train_only)"
            )
        check_augment(self)

    @property
    def pairs_per_step(self) -> int:
        return self.states * self.actions_per_state

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["model"] = self.model.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        from mjx_iad import tasks

        d = dict(d)
        d["model"] = tasks.model_config_from_dict(d.get("task", "motion_prior"), d["model"])
        d["loss"] = LossConfig(**d["loss"])
        d["augment"] = AugmentConfig(**d["augment"])
        return cls(**d)


def preset(name: str, task: str = "motion_prior", **overrides) -> TrainConfig:
    """``cpu``: a small model on 11 procedural objects, visibly learning in a few minutes on 2 cores.
    ``gpu``: the full model, N = 4096 points, 64 states x 16 actions per step. ``task`` picks the
    network (:mod:`mjx_iad.tasks`); its ``small()`` / ``base()`` config goes with the preset."""
    from mjx_iad import tasks

    spec = tasks.get(task)
    if name == "cpu":
        cfg = TrainConfig(preset="cpu", task=task, model=spec.model_config("small"))
    elif name == "gpu":
        cfg = TrainConfig(
            preset="gpu",
            steps=20000,
            states=64,
            actions_per_state=16,
            points=4096,
            surface_points=16384,
            zbuffer=128,
            objects=330,
            val_objects=100,
            val_states=256,
            val_actions=8,
            learning_rate=1e-3,
            warmup_steps=500,
            log_every=50,
            checkpoint_every=1000,
            validate_every=1000,
            online_after=2000,
            online_candidates=64,
            task=task,
            model=spec.model_config("base"),
        )
    else:
        raise ValueError(f"unknown preset {name!r}: choose cpu or gpu")
    return dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if v is not None})


# ---------------------------------------------------------------------------------------------
# Train state and the pure step
# ---------------------------------------------------------------------------------------------


@struct.dataclass
class TrainState:
    step: jax.Array  # () int32: optimiser steps taken
    params: Any
    opt_state: Any
    key: jax.Array  # (2,) uint32 base key; step keys are fold_in(key, step)
    bad_steps: jax.Array  # () int32: steps whose loss or gradient was not finite (their update was skipped)
    horizon: (
        jax.Array
    )  # () int32: the step at which the learning-rate schedule ends (--steps or --time-budget)


def learning_rate(cfg: TrainConfig, step, horizon, xp=jnp):
    """The learning rate at optimiser step ``step`` of a run whose schedule ends at step ``horizon``.

    A linear warm-up from 0 over ``warmup_steps``; then ``cosine``: a half cosine from the peak to
    2% of it at ``horizon``, or ``constant``. ``horizon`` is an argument (it lives in the train state)
    so that ``--time-budget`` can set it once the step time is measured, without recompiling.
    """
    step = xp.asarray(step, xp.float32)
    warmup = max(cfg.warmup_steps, 1)
    peak = cfg.learning_rate
    ramp = peak * xp.minimum(step / warmup, 1.0)
    if cfg.schedule == "constant":
        return ramp
    if cfg.schedule != "cosine":
        raise ValueError(f"unknown schedule {cfg.schedule!r}: cosine or constant")
    span = xp.maximum(xp.asarray(horizon, xp.float32) - warmup, 1.0)
    frac = xp.clip((step - warmup) / span, 0.0, 1.0)
    floor = 0.02 * peak
    cosine = floor + (peak - floor) * 0.5 * (1.0 + xp.cos(np.pi * frac))
    return xp.where(step < warmup, ramp, cosine)


def trainable_labels(params, train_only: str):
    """The optimiser's label of every parameter leaf: "train" inside the top-level module
    ``train_only`` (the first key of the task's parameter tree, e.g. "success_head"), else "frozen"."""
    return jax.tree_util.tree_map_with_path(
        lambda path, _: "train" if path[0].key == train_only else "frozen", params
    )


def check_train_only(cfg: TrainConfig, params) -> None:
    """A :class:`ConfigError` where ``cfg.train_only`` names no top-level module of the network
    ``params`` (naming those it has)."""
    if cfg.train_only is not None and cfg.train_only not in params:
        raise ConfigError(
            f"--train-only {cfg.train_only}: the network has no such module; it has {sorted(params)} "
            "(a head the bundle lacks needs its flag, e.g. --success-head --init-partial)"
        )


def make_optimizer(cfg: TrainConfig) -> optax.GradientTransformation:
    """AdamW without its step size; the train step scales the direction by ``-learning_rate(cfg, step,
    horizon)`` itself (AdamW's update is ``-lr (adam + wd params)``), so the schedule can read the
    run's horizon from the train state. With ``cfg.train_only``, every parameter outside that module
    gets a zero direction (no Adam moments, no weight decay), so it stays the bundle's value exactly;
    the gradient clip then reads only the trained module's gradient.
    """
    learning_rate(cfg, 0, 1, xp=np)  # reject an unknown schedule here, not inside a trace
    adamw = optax.chain(
        optax.clip_by_global_norm(cfg.grad_clip),
        optax.scale_by_adam(),
        optax.add_decayed_weights(cfg.weight_decay),
    )
    if cfg.train_only is None:
        return adamw
    return optax.multi_transform(
        {"train": adamw, "frozen": optax.set_to_zero()},
        lambda params: trainable_labels(params, cfg.train_only),
    )


def init_state(model, tx: optax.GradientTransformation, cfg: TrainConfig) -> TrainState:
    from mjx_iad import tasks

    key = jax.random.PRNGKey(cfg.seed)
    params = tasks.get(cfg.task).init(model, key, cfg)
    return TrainState(
        jnp.zeros((), jnp.int32),
        params,
        tx.init(params),
        jax.random.fold_in(key, 4),
        jnp.zeros((), jnp.int32),
        jnp.asarray(cfg.steps, jnp.int32),
    )


def _match_init(ours: list, theirs: dict, cfg: TrainConfig) -> list[str]:
    """Names of this run's parameters that ``cfg.init``'s bundle lacks (kept fresh with
    ``cfg.init_partial``); a :class:`ConfigError` naming the bundle and the first parameter that
    differs otherwise. ``ours``: (path, leaf) pairs of the run's network, ``theirs``: {path: leaf} of
    the bundle's (leaves: arrays or shape structs).

    Every difference is collected first, so the refusal names what no flag of this run can mend (a
    shape that differs, a bundle parameter with no place in the network) before the parameters the
    bundle lacks, and suggests ``--init-partial`` only where those are the only difference."""
    ours_paths = {path for path, _ in ours}
    missing = [jax.tree_util.keystr(path) for path, _ in ours if path not in theirs]
    shapes = [
        (jax.tree_util.keystr(path), theirs[path].shape, leaf.shape)
        for path, leaf in ours
        if path in theirs and theirs[path].shape != leaf.shape
    ]
    extra = sorted(jax.tree_util.keystr(path) for path in set(theirs) - ours_paths)
    same = "pass a bundle of the same --model, --size and heads (--motion-head, --mask-head)"
    if shapes:
        name, there, here = shapes[0]
        more = f" (and {len(shapes) - 1} more)" if len(shapes) > 1 else ""
        raise ConfigError(
            f"--init {cfg.init}: parameter {name} is shape {there} there, {here} in this run's network{more}; "
            f"{same}"
        )
    if extra:
        more = f" and {len(extra) - 1} more" if len(extra) > 1 else ""
        raise ConfigError(
            f"--init {cfg.init}: the bundle has {len(theirs)} parameters, this run's network {len(ours)}, "
            f"which has no place for {extra[0]}{more}; {same}"
        )
    if missing and not cfg.init_partial:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise ConfigError(
            f"--init {cfg.init}: parameter {missing[0]} of this run's network is missing there{more}; "
            f"{same}, or --init-partial to start the parameters it lacks fresh"
        )
    return missing


def has_checkpoint(out) -> bool:
    """Whether the run folder ``out`` holds a finished checkpoint step, by orbax's own step listing
    (the one ``train``'s CheckpointManager resumes from; a step still being written is not listed)."""
    import orbax.checkpoint as ocp

    return bool(ocp.utils.checkpoint_steps(Path(out) / "checkpoints"))


def load_init(cfg: TrainConfig, resume: bool = False):
    """The bundle ``cfg.init`` as :func:`mjx_iad.model.checkpoint.load` gives it, or None without
    ``cfg.init`` or on a ``resume`` whose run folder holds a checkpoint (the run continues from it
    and never reads the bundle, which may be gone). A bundle that cannot be read raises a
    :class:`ConfigError` prefixed with ``--init`` (the bundle's :class:`InputError` its cause)."""
    if not cfg.init or (resume and has_checkpoint(cfg.out)):
        return None
    from converters.errors import InputError
    from mjx_iad.model import checkpoint as model_checkpoint

    try:
        return model_checkpoint.load(cfg.init, task=cfg.task)
    except InputError as e:
        raise ConfigError(f"--init: {e}") from e


def check_init(cfg: TrainConfig, resume: bool = False, loaded=None) -> list[str]:
    """Before any work (:func:`train` calls it first): raise a :class:`ConfigError` where the bundle
    ``cfg.init`` cannot start ``cfg``'s network, by the rule :func:`initial_parameters` applies (same
    parameter shapes; those the bundle lacks only with ``cfg.init_partial``), or cannot be read
    (:func:`load_init`; ``loaded``, its result where the caller already has it). The run's parameter
    shapes come from ``jax.eval_shape`` of the task's init (traced, not computed). Returns the names
    that would start fresh: [] where :func:`load_init` reads nothing."""
    loaded = loaded if loaded is not None else load_init(cfg, resume)
    if loaded is None:
        return []
    from mjx_iad import tasks

    task = tasks.get(cfg.task)
    model = task.network(cfg.model)
    shapes = jax.eval_shape(lambda key: task.init(model, key, cfg), jax.random.PRNGKey(cfg.seed))
    check_train_only(cfg, shapes)
    return _match_init(
        jax.tree_util.tree_flatten_with_path(shapes)[0],
        dict(jax.tree_util.tree_flatten_with_path(loaded.params)[0]),
        cfg,
    )


def initial_parameters(
    state: TrainState, tx: optax.GradientTransformation, cfg: TrainConfig, loaded=None
) -> tuple[TrainState, list[str]]:
    """``state`` with the parameters of the bundle ``cfg.init`` and a fresh optimiser state (fine-tuning).

    The bundle must hold the same network as ``cfg.model`` (task and parameter shapes); otherwise a
    :class:`TrainingError` names the bundle and the first differing parameter. With
    ``cfg.init_partial`` the run's parameters that the bundle lacks keep their values in ``state``
    (its fresh initialisation); a shape that differs, or a bundle parameter the run has no place
    for, is still refused. ``loaded``: the bundle as :func:`load_init` read it (read here if None).
    Returns (state, names of the parameters kept fresh).
    """
    loaded = loaded if loaded is not None else load_init(cfg)
    ours = jax.tree_util.tree_flatten_with_path(state.params)[0]
    theirs = dict(jax.tree_util.tree_flatten_with_path(loaded.params)[0])
    fresh = _match_init(ours, theirs, cfg)
    params = jax.tree_util.tree_unflatten(
        jax.tree_util.tree_structure(state.params),
        [leaf if path not in theirs else jnp.asarray(theirs[path], leaf.dtype) for path, leaf in ours],
    )
    return state.replace(params=params, opt_state=tx.init(params)), fresh


def augment(key: jax.Array, xyz, features, cloud_index, cfg: AugmentConfig):
    """Noisy copies of a batch of clouds and the index map of the points (for the mask labels).

    xyz (B, N, 3) camera frame, features (B, N, 6) RGB + normals, cloud_index (B, K) action points.
    Returns xyz, features, index (B, N) with xyz_new[:, i] = noisy xyz[:, index[:, i]].
    """
    b, n, _ = xyz.shape
    k_drop, k_pick, k_depth, k_normal, k_rgb = jax.random.split(key, 5)
    is_action = jnp.zeros((b, n), bool).at[jnp.arange(b)[:, None], cloud_index].set(True)
    keep = (jax.random.uniform(k_drop, (b, n)) >= cfg.drop_fraction) | is_action

    def refill(key, keep):  # dropped slots take copies of kept points
        pick = jax.random.choice(key, n, (n,), p=keep / jnp.sum(keep))
        return jnp.where(keep, jnp.arange(n), pick)

    index = jax.vmap(refill)(jax.random.split(k_pick, b), keep)  # (B, N)
    xyz = jnp.take_along_axis(xyz, index[..., None], axis=1)
    features = jnp.take_along_axis(features, index[..., None], axis=1)
    ray = xyz / jnp.linalg.norm(xyz, axis=-1, keepdims=True)
    xyz = xyz + ray * cfg.depth_noise * jax.random.normal(k_depth, (b, n, 1))
    normal = features[..., 3:] + cfg.normal_noise * jax.random.normal(k_normal, (b, n, 3))
    normal = normal / jnp.maximum(jnp.linalg.norm(normal, axis=-1, keepdims=True), 1e-6)
    normal = jnp.where(jnp.sum(normal * xyz, -1, keepdims=True) > 0, -normal, normal)  # face the camera
    rgb = jnp.clip(features[..., :3] + cfg.rgb_noise * jax.random.normal(k_rgb, (b, n, 3)), 0.0, 1.0)
    return xyz, jnp.concatenate([rgb, normal], axis=-1), index


def mix_objects(key: jax.Array, xyz, features, cloud_index, fraction: float, shift: float):
    """Out-of-context copies of a batch of clouds (Mix3D, Nekrasov et al. 2021, for single objects).

    A share ``fraction`` of the states keep a random half of their points (the action points always)
    and fill the other slots with points of the previous state in the batch (another object, most
    often), translated so that its centroid lies at this cloud's centroid plus a uniform shift of up
    to ``shift`` metres along camera x and y (depth unchanged). The two objects then overlap in the
    image, and the whole-object shape no longer tells which motion an action gives: what p's
    neighbourhood shows must. Why: with 11 training categories the prior otherwise learns the motion
    of each category's silhouette and anticipates almost none on the test categories (per-category
    one-step error 0.84-1.30 there; docs/evaluation.md, eleventh session). Actions, motions and the
    own points are unchanged, so the labels stay exact; the foreign points never move with p.
    Measured at fraction 0.5 (twelfth session): a lower direction error, no better movability.

    xyz (B, N, 3) camera frame, features (B, N, 6), cloud_index (B, K). Returns xyz, features and
    ``own`` (B, N) bool: the slots that still hold the state's own point (slot i: point i).
    """
    b, n, _ = xyz.shape
    k_mix, k_keep, k_pick, k_shift = jax.random.split(key, 4)
    is_action = jnp.zeros((b, n), bool).at[jnp.arange(b)[:, None], cloud_index].set(True)
    mixed = jax.random.uniform(k_mix, (b, 1)) < fraction  # (B, 1)
    own = ~mixed | is_action | (jax.random.uniform(k_keep, (b, n)) < 0.5)  # (B, N)
    partner = jnp.roll(jnp.arange(b), 1)
    pick = jax.vmap(lambda kk: jax.random.permutation(kk, n))(jax.random.split(k_pick, b))  # (B, N)
    partner_xyz = xyz[partner]  # (B, N, 3)
    foreign_xyz = jnp.take_along_axis(partner_xyz, pick[..., None], axis=1)  # (B, N, 3)
    foreign_features = jnp.take_along_axis(features[partner], pick[..., None], axis=1)
    offset = jnp.concatenate(
        [jax.random.uniform(k_shift, (b, 1, 2), minval=-shift, maxval=shift), jnp.zeros((b, 1, 1))], -1
    )
    foreign_xyz = foreign_xyz - partner_xyz.mean(axis=1, keepdims=True) + xyz.mean(axis=1, keepdims=True)
    foreign_xyz = foreign_xyz + offset
    xyz = jnp.where(own[..., None], xyz, foreign_xyz)
    features = jnp.where(own[..., None], features, foreign_features)
    return xyz, features, own


def roll_about_optical_axis(key: jax.Array, xyz, features, position, direction, motion, max_angle: float):
    """Turn each state about the camera's optical axis (z, through the camera centre) by an angle
    uniform in [-max_angle, max_angle] radians: an in-plane rotation of the image.

    A rigid change of frame, so the labels stay exact: points, normals, p and u turn by R, and the
    camera-frame motion T becomes R T R^T (whose local form at R p is then R R_L R^T, R t_L). Gravity
    turns with it, which the engine's outcomes (a lid falling shut) do not: keep the angle moderate.
    Why: the training categories hinge most doors about the camera's vertical, some test ones
    (dishwasher, oven, box) about its horizontal; a rolled training cloud shows a door hinged about
    every in-plane axis. Measured at 1.57 rad (twelfth session, a CPU fine-tune): worse on both
    category sets, so the camera's up is a cue the prior uses.

    xyz (B, N, 3), features (B, N, 6) RGB + normals, position (B, K, 3), direction (B, K, 3), motion
    (B, K, 4, 4), camera frame (OpenCV). Returns the same, turned.
    """
    b = xyz.shape[0]
    angle = jax.random.uniform(key, (b,), minval=-max_angle, maxval=max_angle)
    c, s = jnp.cos(angle), jnp.sin(angle)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    rot = jnp.stack(
        [jnp.stack([c, -s, zero], -1), jnp.stack([s, c, zero], -1), jnp.stack([zero, zero, one], -1)], -2
    )  # (B, 3, 3)
    turn = lambda v: jnp.einsum("bij,b...j->b...i", rot, v)  # noqa: E731
    features = jnp.concatenate([features[..., :3], turn(features[..., 3:])], axis=-1)
    rot4 = jnp.zeros((b, 4, 4)).at[:, :3, :3].set(rot).at[:, 3, 3].set(1.0)
    motion = jnp.einsum("bij,bkjl,bml->bkim", rot4, motion, rot4)  # R T R^T
    return turn(xyz), features, turn(position), turn(direction), motion


def check_augment(cfg: TrainConfig) -> None:
    """Raise a :class:`ConfigError` naming the flag where ``cfg.augment``'s motion-prior
    augmentations are out of range (mix_fraction in [0, 1], mix_shift >= 0, roll in [0, pi]) or set
    for another network, which does not read them. :class:`TrainConfig` calls it when built."""
    a = cfg.augment
    if not 0.0 <= a.mix_fraction <= 1.0 or a.mix_shift < 0:
        raise ConfigError(
            f"--mix-fraction must be in [0, 1] and mix_shift >= 0 (got {a.mix_fraction}, {a.mix_shift} m)"
        )
    if not 0.0 <= a.roll <= math.pi:
        raise ConfigError(f"--roll must be in [0, pi] radians (got {a.roll})")
    if (a.mix_fraction > 0 or a.roll > 0) and cfg.task != "motion_prior":
        raise ConfigError(
            f"mix_fraction and roll are the motion prior's augmentations (its labels follow them); "
            f"the {cfg.task} network does not read them: leave --mix-fraction and --roll at 0"
        )


@struct.dataclass
class Targets:
    """The labels the loss reads (camera frame), after augmentation."""

    motion: jax.Array  # (B, K, 4, 4)
    local_rotation: jax.Array  # (B, K, 3, 3)
    local_translation: jax.Array  # (B, K, 3)
    mask: jax.Array  # (B, K, N) bool
    end_state: jax.Array  # (B, K) bool
    success: jax.Array  # (B, K) bool: p moved (the engine's success); LossConfig.moving_weight reads it


def prepare(key: jax.Array, batch, cfg: TrainConfig, train: bool = True):
    """Network inputs and targets of an engine batch: (xyz, features, cloud_index, position, direction), Targets.

    With ``train`` the cloud is augmented; p then moves with its cloud point and the local translation
    label is recomputed for the moved p from the true motion (Eq. 3), so labels stay exact.
    """
    xyz, features, ci = batch.cloud.xyz, batch.cloud.features, batch.cloud_index
    mask, position = batch.mask, batch.position
    if train:
        if cfg.augment.mix_fraction > 0:  # (the key is split only then: runs without it are unchanged)
            k_mix, key = jax.random.split(key)
            xyz, features, own = mix_objects(
                k_mix, xyz, features, ci, cfg.augment.mix_fraction, cfg.augment.mix_shift
            )
            mask = mask & own[:, None, :]  # another object's points never move with p
        xyz_new, features, index = augment(key, xyz, features, ci, cfg.augment)
        shift = jnp.take_along_axis(xyz_new, ci[..., None], axis=1) - jnp.take_along_axis(
            xyz, ci[..., None], axis=1
        )
        position = position + shift
        mask = jnp.take_along_axis(mask, index[:, None, :], axis=2)
        xyz = xyz_new
    direction, motion = batch.direction, batch.motion
    if train and cfg.augment.roll > 0:  # (the key is folded in only then: runs without it are unchanged)
        xyz, features, position, direction, motion = roll_about_optical_axis(
            jax.random.fold_in(key, 7), xyz, features, position, direction, motion, cfg.augment.roll
        )
    rot = motion[..., :3, :3]
    t_local = motion[..., :3, 3] - jnp.einsum("bkij,bkj->bki", jnp.eye(3) - rot, position)
    targets = Targets(motion, rot, t_local, mask, batch.end_state, batch.success)
    return (xyz, features, ci, position, direction), targets


def make_train_step(model, tx: optax.GradientTransformation, cfg: TrainConfig) -> Callable:
    """The pure ``train_step(state, batch) -> (state, metrics)``; jit it at the edge, donating ``state``.

    A step whose loss or gradient is not finite leaves parameters and optimiser state unchanged and
    counts in ``state.bad_steps``; the host stops at the next log with a clear message.
    """

    from mjx_iad import tasks

    task = tasks.get(cfg.task)

    def train_step(state: TrainState, batch):
        key = jax.random.fold_in(state.key, state.step)

        def loss_fn(params):
            return task.loss(model, params, batch, key, cfg, True)

        (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        grad_norm = optax.global_norm(grads)
        direction, opt_state = tx.update(grads, state.opt_state, state.params)
        lr = learning_rate(cfg, state.step, state.horizon)
        params = jax.tree_util.tree_map(lambda p, d: p - lr * d, state.params, direction)
        finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
        keep = lambda new, old: jax.tree_util.tree_map(lambda a, b: jnp.where(finite, a, b), new, old)  # noqa: E731
        new_state = state.replace(
            step=state.step + 1,
            params=keep(params, state.params),
            opt_state=keep(opt_state, state.opt_state),
            bad_steps=state.bad_steps + (~finite).astype(jnp.int32),
        )
        metrics = dict(metrics, loss=loss, grad_norm=grad_norm, lr=lr, finite=finite)
        return new_state, metrics

    return train_step


def make_eval_step(model, cfg: TrainConfig) -> Callable:
    """``eval_step(params, batch) -> metrics`` on un-augmented clouds: the task's validation metrics.

    For the motion prior, the paper's Table 2 quantities from :func:`mjx_iad.model.motion_prior_loss`:
    transform_mse (mean squared error of the 16 entries of the predicted vs true 4x4 motion, camera
    frame), mask_iou (predicted mask: logit > 0), end_state_accuracy, confidence; and
    contact_error_m, the distance between the predicted and true positions of p after the motion,
    which by Eq. 3 (T p = p + t_L) is the loss's local-translation error. All are means over valid
    actions (static-point actions included). A prior with a success head also reports
    success_accuracy (its logit > 0 against the engine's success) and success_rate (the share of
    actions that moved p: the accuracy of always guessing "moves").
    """
    from mjx_iad import tasks

    task = tasks.get(cfg.task)

    def eval_step(params, batch):
        _, metrics = task.loss(model, params, batch, jax.random.PRNGKey(0), cfg, False)
        return {k: metrics[k] for k in task.validation + task.optional_validation if k in metrics}

    return eval_step


# ---------------------------------------------------------------------------------------------
# Online sampling: actions where the current model predicts motion
# ---------------------------------------------------------------------------------------------


def make_proposer(model: MotionPrior, cfg: TrainConfig) -> Callable:
    """``propose(params, key, cloud, part_points, static_points) -> (cloud_index (B, K), direction
    (B, K, 3), use (B, K), static (B, K))``, camera frame.

    For each state, ``online_candidates`` random (point, direction on the sphere) pairs are scored by
    the model, and the first ``round(online_fraction K)`` actions are drawn from softmax(Omega /
    temperature) over them (Eq. 8); the others stay the engine's (``use`` False). ``part_points`` and
    ``static_points`` (B, N) bool mark the cloud points of the acted part and of the static body (the
    sampler knows them; the model does not see them). ``static`` marks chosen points of the static body.

    - ``online_sampler="part"``: points of the acted part, Omega of the camera-frame T.
    - ``"loop"``: points of the acted part or the static body (the engine simulates one part per state,
      so another part's points are not candidates), Omega of the local-frame motion at p and the AD
      loop's first-stage filters (:func:`online_logits`; the loop's DBSCAN noise removal is not
      repeated): close to the choice the loop makes at a part's first step, whose mistakes (a static
      point held movable, a pull predicted to move a part much farther than it does) are then
      labelled by the engine.

    A pick whose point lies outside the region (the region had no point in this cloud, so the draw
    fell anywhere) keeps the engine's action (``use`` False).
    """
    from mjx_iad.anticipation import AnticipationConfig, movability

    k_online = int(round(cfg.online_fraction * cfg.actions_per_state))
    c = cfg.online_candidates
    loop = cfg.online_sampler == "loop"
    loop_cfg = AnticipationConfig(temperature=cfg.online_temperature)

    def propose(params, key, cloud, part_points, static_points):
        b, n = part_points.shape
        k_pt, k_dir, k_pick = jax.random.split(key, 3)
        region = (part_points | static_points) if loop else part_points
        weights = region.astype(jnp.float32) + 1e-9
        idx = jax.vmap(lambda kk, w: jax.random.choice(kk, n, (c,), p=w / jnp.sum(w)))(
            jax.random.split(k_pt, b), weights
        )  # (B, C)
        u = jax.random.normal(k_dir, (b, c, 3))
        u = u / jnp.linalg.norm(u, axis=-1, keepdims=True)
        p = jnp.take_along_axis(cloud.xyz, idx[..., None], axis=1)  # (B, C, 3)
        feats = model.apply(
            {"params": params}, cloud.xyz, cloud.features, train=False, method=MotionPrior.encode
        )
        motion = model.apply({"params": params}, feats, idx, p, u, method=MotionPrior.motion)
        frame = "local" if loop else "camera"
        omega = movability(motion.rotation, motion.local_translation, motion.transform, frame)  # (B, C)
        logits = online_logits(omega, motion.confidence, loop_cfg) if loop else omega / cfg.online_temperature
        logits = jax.lax.stop_gradient(logits)
        pick = jax.random.categorical(k_pick, logits[:, None, :], axis=-1, shape=(b, k_online))  # (B, K_on)
        k = cfg.actions_per_state
        chosen = jnp.take_along_axis(idx, pick, axis=1)  # (B, K_on)
        chosen_idx = jnp.zeros((b, k), jnp.int32).at[:, :k_online].set(chosen)
        chosen_u = jnp.zeros((b, k, 3)).at[:, :k_online].set(jnp.take_along_axis(u, pick[..., None], axis=1))
        use = (jnp.arange(k) < k_online) & jnp.take_along_axis(region, chosen_idx, axis=1)  # (B, K)
        static = use & jnp.take_along_axis(static_points, chosen_idx, axis=1)  # part and static are disjoint
        return chosen_idx, chosen_u, use, static

    return propose


def online_logits(omega: jax.Array, confidence: jax.Array, loop_cfg) -> jax.Array:
    """(B, C) logits of softmax(Omega / T) over the candidates the AD loop's first filtering stage
    keeps (confidence >= ``min_confidence`` and Omega >= ``min_movability``:
    :func:`mjx_iad.anticipation.passes_filters`), -inf for the others. ``omega`` and ``confidence``
    are (B, C); ``loop_cfg`` an :class:`~mjx_iad.anticipation.AnticipationConfig`. A state where none
    passes draws among all its candidates (the loop would stop there; training still needs actions)."""
    from mjx_iad.anticipation import passes_filters

    keep = passes_filters(confidence, omega, loop_cfg)  # (B, C)
    z = omega / loop_cfg.temperature
    return jnp.where(keep.any(axis=-1, keepdims=True), jnp.where(keep, z, -jnp.inf), z)


def generate_online(engine, key: jax.Array, lib, num_states: int, actions_per_state: int, propose: Callable):
    """The engine's batch (as ``Engine.generate``) with some actions chosen by ``propose``.

    The engine's stages run as in :meth:`Engine.generate` (state, observation, uniform actions); then
    ``propose(key, cloud (B,), part_points (B, N), static_points (B, N)) -> (cloud_index, direction,
    use, static)`` (camera frame) replaces the non-static actions where ``use`` is set by the chosen
    cloud point (its world position and normal), direction and static flag (a chosen point of the
    static body is labelled as the engine's static actions are: identity, the weld off), and the engine
    simulates and labels all K actions.
    """
    keys = jax.random.split(key, num_states + 1)

    def observe_one(k):
        k = jax.random.split(k, 3)
        st = engine.sample_state(k[0], lib, actions_per_state)
        cloud, visible = engine.observe(k[1], lib, st)
        return st, cloud, engine.choose_actions(k[2], st, visible)

    st, cloud, actions = jax.vmap(observe_one)(keys[1:])
    part_points = jax.vmap(lambda sub, body: sub[body])(st.subtree, cloud.body)  # (B, N)
    static_points = jax.vmap(lambda sb, body: sb[body])(st.static_body, cloud.body)  # (B, N)
    idx, u_c, use, static = propose(keys[0], cloud, part_points, static_points)
    use = use & ~actions.static
    r_wc = st.camera_rotation  # (B, 3, 3): p_w = R_wc p_c + eye
    p_w = jnp.einsum("bij,bkj->bki", r_wc, jnp.take_along_axis(cloud.xyz, idx[..., None], axis=1))
    p_w = p_w + st.camera_position[:, None]
    n_w = jnp.einsum("bij,bkj->bki", r_wc, jnp.take_along_axis(cloud.normal, idx[..., None], axis=1))
    u_w = jnp.einsum("bij,bkj->bki", r_wc, u_c)
    pick = lambda new, old: jnp.where(use[..., None], new, old)  # noqa: E731
    actions = actions.replace(
        position=pick(p_w, actions.position),
        normal=pick(n_w, actions.normal),
        direction=pick(u_w, actions.direction),
        static=jnp.where(use, static, actions.static),
        valid=actions.valid | use,
    )
    return jax.vmap(engine.act, in_axes=(None, 0, 0, 0))(lib, st, cloud, actions)


# ---------------------------------------------------------------------------------------------
# Host side: objects, logging, checkpoints, the loop
# ---------------------------------------------------------------------------------------------


def training_objects(cfg: TrainConfig, cache: Path, log=print) -> list[str]:
    """Converted MJCF folders to train on: procedural (default) or ``cfg.object_dir`` (converted once, cached)."""
    from mjx_iad.datagen import procedural_objects

    if cfg.object_dir is None:
        return procedural_objects(cache / "objects", cfg.objects, TRAIN_CATEGORIES, cfg.seed)
    from converters.errors import InputError
    from converters.urdf2mjcf import convert

    src = Path(cfg.object_dir)
    if not src.is_dir():
        raise InputError(
            src, None, "not a folder", "pass --objects DIR with PartNet-Mobility-style object folders"
        )
    folders = []
    for obj in sorted(p for p in src.iterdir() if p.is_dir()):
        if (obj / "model.xml").is_file():
            out = obj
        elif (obj / "mobility.urdf").is_file():
            out = cache / "converted" / obj.name
            if not (out / "model.xml").is_file():
                convert(obj, out)
        else:
            continue
        summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else {}
        category = summary.get("category")
        if not cfg.all_categories and category not in TRAIN_CATEGORIES:
            raise InputError(
                obj,
                None,
                f"category {category!r} is not one of the 11 training categories "
                f"{', '.join(TRAIN_CATEGORIES)}",
                "remove it (the test categories must stay unseen) or pass --all-categories",
            )
        folders.append(str(out))
    if not folders:
        raise InputError(
            src,
            None,
            "no object folders (mobility.urdf or model.xml) found",
            "point --objects at a folder of PartNet-Mobility object folders",
        )
    log(f"objects: {len(folders)} from {src}")
    return folders


class MetricsLog:
    """``OUT/metrics.csv`` (one row per logged step) and TensorBoard event files under ``OUT/tb``."""

    def __init__(self, out: Path, resume_step: int):
        self.path = out / "metrics.csv"
        self.val_path = out / "validation.csv"
        for p in (
            self.path,
            self.val_path,
        ):  # on resume, drop rows past the restored step (they will be redone)
            if p.is_file():
                rows = list(csv.DictReader(p.open()))
                keep = [r for r in rows if int(r["step"]) <= resume_step]
                if keep:
                    with p.open("w", newline="") as f:
                        w = csv.DictWriter(f, fieldnames=list(keep[0]))
                        w.writeheader()
                        w.writerows(keep)
                else:
                    p.unlink()
        try:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(out / "tb"), purge_step=resume_step + 1)
        except ImportError:  # optional at run time; a dependency of the package
            self.tb = None

    def _append(self, path: Path, row: dict) -> None:
        new = not path.is_file()
        with path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            if new:
                w.writeheader()
            w.writerow(row)

    def write(self, step: int, row: dict, validation: bool = False) -> None:
        row = {"step": step, **{k: (float(v) if not isinstance(v, str) else v) for k, v in row.items()}}
        self._append(self.val_path if validation else self.path, row)
        if self.tb is not None:
            prefix = "val/" if validation else "train/"
            for k, v in row.items():
                if k != "step" and isinstance(v, float) and math.isfinite(v):
                    self.tb.add_scalar(prefix + k, v, step)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


class _StopRequest:
    """SIGINT/SIGTERM set a flag; the loop checkpoints and exits at the end of the current step."""

    def __init__(self):
        self.signal = None
        self._old = {}

    def __enter__(self):
        for s in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[s] = signal.signal(s, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def _handle(self, signum, frame):
        self.signal = signum

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)


def put_global(tree, sharding: NamedSharding):
    """Lay out a host pytree (the same values on every process) as global arrays with ``sharding``.

    Unlike ``jax.device_put`` this also works when the mesh spans other processes' devices: each
    process fills only the shards its own devices hold.
    """

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree_util.tree_map(put, jax.device_get(tree))


def data_mesh() -> Mesh:
    """A one-axis ``data`` mesh over every visible device (all hosts after jax.distributed.initialize)."""
    return Mesh(np.array(jax.devices()), ("data",))


def make_engine(cfg: TrainConfig):
    """The MJX engine a run of ``cfg`` trains on (camera z-buffer, cloud size, static and joint-aligned shares)."""
    from mjx_iad.observe.camera import CameraConfig
    from mjx_iad.observe.pointcloud import PointCloudConfig
    from mjx_iad.sim.interaction import Engine, EngineConfig

    return Engine(
        EngineConfig(
            camera=CameraConfig(height=cfg.zbuffer, width=cfg.zbuffer),
            cloud=PointCloudConfig(num_points=cfg.points),
            static_fraction=cfg.static_fraction,
            joint_fraction=cfg.joint_fraction,
        )
    )


def save_config(cfg: TrainConfig, engine, out: Path) -> None:
    from converters.atomic import atomic_write_text

    doc = {"train": cfg.to_dict(), "engine": dataclasses.asdict(engine.cfg)}
    atomic_write_text(out / "config.json", json.dumps(doc, indent=1, default=list) + "\n")


def load_config(out: Path) -> TrainConfig:
    path = Path(out) / "config.json"
    if not path.is_file():
        raise TrainingError(
            f"{path}: no config.json, so there is no run to resume here; start one without --resume"
        )
    return TrainConfig.from_dict(json.loads(path.read_text())["train"])


def _commit() -> str | None:
    """The source commit: $MJX_IAD_COMMIT (set where the tree travels without .git), else git's HEAD."""
    import os
    import subprocess

    if os.environ.get("MJX_IAD_COMMIT"):
        return os.environ["MJX_IAD_COMMIT"]
    try:
        return (
            subprocess.run(
                ["git", "rev-parse", "HEAD"],
                capture_output=True,
                text=True,
                check=True,
                cwd=Path(__file__).parent,
            ).stdout.strip()
            or None
        )
    except (OSError, subprocess.CalledProcessError):
        return None


class _Budget:
    """``--time-budget``: the schedule's horizon from the measured step time, and when to stop.

    The step time is measured over ``window`` steps after the first (compiling) ones, and measured
    again once online sampling starts (its generator also runs the model). Then, a quarter of the
    remaining steps later each time, the mean step time since the last measurement (validations
    included) re-fits the horizon, so a machine that slows down (shared cores) still ends on time.
    The horizon leaves a reserve for the last validation, checkpoint, export and figures. Only the
    cosine part of the schedule depends on the horizon; it is first set during the warm-up.
    """

    def __init__(self, cfg: TrainConfig, t_start: float, t_val: float, start: int, log, window: int = 20):
        self.cfg, self.t_start, self.log, self.window = cfg, t_start, log, window
        self.reserve = 30.0 + 3.0 * t_val  # s: final validation + checkpoint + export + figures
        self.t_val = t_val
        self.horizon: int | None = None
        first = start + 3  # the first steps compile
        self.marks = [first]
        if cfg.online_fraction > 0 and cfg.steps > cfg.online_after >= start:
            self.marks.append(max(first, cfg.online_after + 3))
        self._t0: float | None = None
        self._mark: int | None = None
        self._since: tuple[int, float] | None = None  # (step, time) of the last measurement
        self._recheck: int | None = None

    def _set(self, step: int, t_step: float, left: float) -> int | None:
        horizon = int(min(self.cfg.steps, step + max(left, 0.0) / t_step))
        self._recheck = step + max(5 * self.window, (horizon - step) // 4)
        if self.horizon is None or horizon < 0.97 * self.horizon or horizon > 1.03 * self.horizon:
            self.log(
                f"time budget: {t_step * 1e3:.0f} ms/step at step {step}, {left:.0f} s left -> the "
                f"schedule ends at step {horizon}"
            )
            self.horizon = horizon
            return horizon
        return None

    def update(self, step: int, metrics) -> int | None:
        """Call after each step; returns a new horizon when one is set, else None."""
        if self._mark is None and not (self.marks and step == self.marks[0]) and step == self._recheck:
            jax.block_until_ready(metrics)
            now = time.perf_counter()
            since_step, since_t = self._since
            left = self.cfg.time_budget_s - (now - self.t_start) - self.reserve
            return self._set(step, (now - since_t) / max(step - since_step, 1), left)
        if self.marks and step == self.marks[0]:
            jax.block_until_ready(metrics)
            self._t0, self._mark = time.perf_counter(), step
            self.marks.pop(0)
        elif self._mark is not None and step == self._mark + self.window:
            jax.block_until_ready(metrics)
            now = time.perf_counter()
            t_step = (now - self._t0) / self.window + self.t_val / max(self.cfg.validate_every, 1)
            left = self.cfg.time_budget_s - (now - self.t_start) - self.reserve
            self._mark = None
            self._since = (step, now)
            return self._set(step, t_step, left)
        return None

    def out_of_time(self) -> bool:
        return time.perf_counter() - self.t_start > self.cfg.time_budget_s - self.reserve


def train(cfg: TrainConfig, resume: bool = False, log=print, progress: bool = True) -> dict:
    """Run (or resume) training into ``cfg.out``; returns the final summary (also ``OUT/summary.json``)."""
    import orbax.checkpoint as ocp
    from tqdm import tqdm

    from mjx_iad.model import checkpoint as model_checkpoint
    from mjx_iad.sim.library import LibraryConfig, build_library

    # What can refuse the run does so before any folder or object is made (TrainConfig has checked its
    # own values when built).
    t_start = time.perf_counter()
    engine = make_engine(cfg)
    heads_cfg = getattr(cfg.model, "heads", None)
    if getattr(heads_cfg, "motion", "direct") == "joint" and not np.isclose(
        heads_cfg.action_distance, engine.cfg.suction.distance
    ):
        raise ConfigError(
            f"the joint motion head moves p by action_distance = {heads_cfg.action_distance} m but the "
            f"engine's actions are {engine.cfg.suction.distance} m long; set HeadConfig.action_distance "
            "to SuctionConfig.distance"
        )
    bundle = load_init(cfg, resume)  # read once: checked here, its parameters used below
    check_init(cfg, resume, bundle)
    out = Path(cfg.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    save_config(cfg, engine, out)
    lib_cfg = LibraryConfig(num_points=cfg.surface_points, seed=cfg.seed)
    cache = Path(cfg.cache).resolve() if cfg.cache else out
    folders = training_objects(cfg, cache, log)
    lib, meta = build_library(folders, lib_cfg)
    from mjx_iad.datagen import procedural_objects

    val_folders = procedural_objects(cache / "val_objects", cfg.val_objects, TEST_CATEGORIES, cfg.seed + 1000)
    val_lib, val_meta = build_library(val_folders, lib_cfg)
    mesh = data_mesh()
    n_dev = mesh.devices.size
    if cfg.states % n_dev or cfg.val_states % n_dev:
        raise TrainingError(
            f"--states {cfg.states} and val_states {cfg.val_states} must be multiples of the {n_dev} devices"
        )
    replicated, sharded = NamedSharding(mesh, P()), NamedSharding(mesh, P("data"))
    lib = put_global(lib, replicated)
    val_lib = put_global(val_lib, replicated)
    log(
        f"library: {len(folders)} training objects ({len(meta.categories)} categories), {len(val_folders)} "
        f"validation objects of the test categories; {n_dev} {jax.devices()[0].platform} device(s)"
    )

    from mjx_iad import tasks

    task = tasks.get(cfg.task)
    model = task.network(cfg.model)
    tx = make_optimizer(cfg)
    state = put_global(init_state(model, tx, cfg), replicated)
    n_params = sum(x.size for x in jax.tree_util.tree_leaves(state.params))
    ckpt_dir = out / "checkpoints"
    manager = ocp.CheckpointManager(
        ckpt_dir,
        options=ocp.CheckpointManagerOptions(
            max_to_keep=cfg.keep_checkpoints, create=True, enable_async_checkpointing=False
        ),
    )
    start = 0
    if resume and manager.latest_step() is not None:
        abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, state)
        try:
            state = manager.restore(manager.latest_step(), args=ocp.args.StandardRestore(abstract))
        except (ValueError, KeyError) as e:
            raise TrainingError(
                f"{ckpt_dir}: the checkpoint at step {manager.latest_step()} does not match this version's "
                f"train state ({type(e).__name__}: {str(e)[:200]}); it was written by an older mjx-iad. "
                "Start a new run in another --out"
            ) from e
        start = int(state.step)
        log(f"resumed from {ckpt_dir} at step {start}")
    elif resume:
        log(f"--resume: no checkpoint in {ckpt_dir} yet, starting at step 0")
    elif manager.latest_step() is not None:
        raise TrainingError(
            f"{ckpt_dir} already holds checkpoints (step {manager.latest_step()}): pass --resume to "
            "continue that run, or choose another --out"
        )
    if start == 0 and cfg.init is not None:  # a resumed run keeps its checkpoint (the bundle may be gone)
        state, fresh = initial_parameters(state, tx, cfg, bundle)
        state = put_global(state, replicated)
        kept = f"; {len(fresh)} it lacks start fresh: {', '.join(fresh)}" if fresh else ""
        log(f"parameters initialised from {cfg.init}{kept}")
    if cfg.time_budget_s is None:  # the schedule ends at --steps (also when a resume raised it)
        state = state.replace(horizon=put_global(jnp.asarray(cfg.steps, jnp.int32), replicated))

    # The library is an argument, not a closure: closed-over global arrays that span other
    # processes' devices cannot be baked into a multi-host program.
    def generate(key, library, states, actions):
        return task.generate(engine, key, library, states, actions, cfg)

    data_key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 7)
    gen_uniform = jax.jit(
        lambda key, library: generate(key, library, cfg.states, cfg.actions_per_state),
        out_shardings=sharded,
    )
    propose = make_proposer(model, cfg)

    def gen_online(params, key, library):
        return generate_online(
            engine,
            key,
            library,
            cfg.states,
            cfg.actions_per_state,
            lambda k, cloud, part_points, static_points: propose(
                params, k, cloud, part_points, static_points
            ),
        )

    gen_online = jax.jit(gen_online, out_shardings=sharded)
    train_step = jax.jit(make_train_step(model, tx, cfg), donate_argnums=(0,))
    eval_step = jax.jit(make_eval_step(model, cfg))
    val_batch = jax.jit(
        lambda key, library: generate(key, library, cfg.val_states, cfg.val_actions), out_shardings=sharded
    )(put_global(jax.random.PRNGKey(cfg.seed + 12345), replicated), val_lib)
    online = task.online and cfg.online_fraction > 0 and cfg.online_after < cfg.steps

    metrics_log = MetricsLog(out, start)
    summary: dict = {"params": int(n_params), "devices": n_dev, "platform": jax.devices()[0].platform}
    pairs = cfg.pairs_per_step if task.actions else cfg.states  # the classifier sees frames, not actions
    last_val: dict = {}

    def validate(step):
        m = {k: float(v) for k, v in jax.device_get(eval_step(state.params, val_batch)).items()}
        metrics_log.write(step, m, validation=True)
        return m

    def checkpoint(step):
        manager.save(step, args=ocp.args.StandardSave(state), force=True)
        manager.wait_until_finished()

    budget = None
    if cfg.time_budget_s is not None:
        # Compile (and time) everything the loop will call, so that the measured step time is the
        # steady one and no compile lands late in the budget.
        jax.block_until_ready(eval_step(state.params, val_batch))  # compiles
        t0 = time.perf_counter()
        jax.block_until_ready(eval_step(state.params, val_batch))
        t_val = time.perf_counter() - t0
        if online:
            jax.block_until_ready(gen_online(state.params, data_key, lib))
        budget = _Budget(cfg, t_start, t_val, start, log)

    def batch_at(step):
        key = jax.random.fold_in(data_key, step)
        if online and step > cfg.online_after:
            return gen_online(state.params, key, lib)
        return gen_uniform(key, lib)

    bar = tqdm(total=cfg.steps, initial=start, disable=not progress, unit="step", dynamic_ncols=True)
    t_log, step_log = time.perf_counter(), start
    t_loop = t_log
    step = start
    stopped_by = None
    with _StopRequest() as stop:
        for step in range(start + 1, cfg.steps + 1):
            state, metrics = train_step(state, batch_at(step))
            if budget is not None:
                horizon = budget.update(step, metrics)
                if horizon is not None:
                    state = state.replace(horizon=put_global(jnp.asarray(horizon, jnp.int32), replicated))
                    bar.total = horizon
            end = int(budget.horizon) if budget is not None and budget.horizon else cfg.steps
            out_of_time = budget is not None and budget.out_of_time()
            last = step >= end or stop.signal is not None or out_of_time
            if step % cfg.log_every == 0 or last:
                m = jax.device_get(metrics)
                bad = int(state.bad_steps)
                if bad:
                    good = manager.latest_step()
                    raise TrainingError(
                        f"non-finite loss or gradient at or before step {step} (loss {float(m['loss'])}); the last "
                        f"good checkpoint is step {good} in {ckpt_dir}. Lower --lr or raise --warmup and --resume, "
                        "or report the config.json of this run"
                    )
                now = time.perf_counter()
                rate = (step - step_log) * pairs / max(now - t_log, 1e-9)
                t_log, step_log = now, step
                row = {k: float(v) for k, v in m.items() if k != "finite"}
                row.update(pairs_seen=step * pairs, pairs_per_s=rate, wall_s=now - t_start)
                metrics_log.write(step, row)
                bar.set_postfix(loss=f"{row['loss']:.3f}", pairs_s=f"{rate:,.0f}")
            bar.update(1)
            if step % cfg.validate_every == 0 or last:
                last_val = validate(step)
                log(f"step {step}: validation " + ", ".join(f"{k} {v:.4f}" for k, v in last_val.items()))
            if step % cfg.checkpoint_every == 0 or last:
                checkpoint(step)
            if stop.signal is not None:
                stopped_by = signal.Signals(stop.signal).name
                log(f"{stopped_by}: checkpointed step {step} in {ckpt_dir}; continue with --resume")
                break
            if last:
                if out_of_time and step < end:
                    stopped_by = "time budget"
                    log(
                        f"time budget: stopped at step {step} of {end} after {time.perf_counter() - t_start:.0f} s "
                        f"(set-up and compiles took {t_loop - t_start:.0f} s); checkpointed in {ckpt_dir}; "
                        "continue with --resume"
                    )
                break
    bar.close()
    metrics_log.close()
    if step == start and start > 0:
        log(f"nothing to do: the run in {out} is already at step {start} (raise --steps to continue)")
        last_val = validate(start)
    final = int(state.step)
    bundle = model_checkpoint.export(
        state.params,
        cfg.model,
        engine.cfg,
        out / cfg.task,
        task=cfg.task,
        card={
            "model": cfg.task,
            "command": " ".join(["python", *sys.argv])
            if sys.argv and sys.argv[0].endswith("train.py")
            else None,
            "card": getattr(jax.devices()[0], "device_kind", jax.devices()[0].platform),
            "devices": n_dev,
            "platform": jax.devices()[0].platform,
            "steps": final,
            "pairs_seen": final * pairs,
            "wall_s": time.perf_counter() - t_start,
            "commit": _commit(),
            "validation": last_val,
            "params": int(n_params),
            "train_config": cfg.to_dict(),
        },
    )
    summary.update(
        step=final,
        pairs_seen=final * pairs,
        validation=last_val,
        stopped_by=stopped_by,
        wall_s=time.perf_counter() - t_start,
        bundle=str(bundle),
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    try:
        plot_curves(out)
        if cfg.task == "motion_prior":
            plot_predictions(
                model, state.params, jax.device_get(val_batch), val_meta, cfg, out / "predictions.png"
            )
    except Exception as e:  # figures must never lose a finished run
        log(f"warning: figures failed: {e}")
    return summary


# ---------------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------------


def plot_curves(out: Path) -> None:
    """``OUT/curves.png``: the loss terms and validation metrics over steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader((out / "metrics.csv").open()))
    val = list(csv.DictReader((out / "validation.csv").open())) if (out / "validation.csv").is_file() else []
    steps = [int(r["step"]) for r in rows]
    names = ("loss", "mask_bce", "geodesic", "translation_l2", "end_state_bce", "confidence_term")
    terms = [k for k in names if k in rows[0]] or [
        k for k in rows[0] if k == "loss" or k.endswith(("_bce", "_ce", "_loss"))
    ]
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.8))
    for k in terms:
        axes[0].plot(steps, [float(r[k]) for r in rows], label=k, lw=1)
    axes[0].set_xlabel("step")
    axes[0].set_title("training loss and its terms")
    axes[0].legend(fontsize=7)
    if val and "transform_mse" not in val[0]:  # a baseline's network: its own validation metrics
        vs = [int(r["step"]) for r in val]
        for ax, unit in ((axes[1], False), (axes[2], True)):
            for k in (k for k in val[0] if k != "step"):
                ys = [float(r[k]) for r in val]
                if (max(ys) <= 1.0 and min(ys) >= 0.0) == unit:
                    ax.plot(vs, ys, "o-", label=k)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=8)
            ax.set_title("validation (test categories)" + (": rates" if unit else ""))
    elif val:
        vs = [int(r["step"]) for r in val]
        axes[1].plot(vs, [float(r["transform_mse"]) for r in val], "o-", label="transform MSE")
        axes[1].set_yscale("log")
        axes[1].set_title("validation (test categories): transform MSE")
        axes[2].plot(vs, [float(r["mask_iou"]) for r in val], "o-", label="mask IoU")
        axes[2].plot(vs, [float(r["end_state_accuracy"]) for r in val], "s-", label="end-state accuracy")
        axes[2].set_ylim(0, 1)
        axes[2].legend(fontsize=8)
        axes[2].set_title("validation: mask IoU, end-state accuracy")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=110)
    plt.close(fig)


def plot_predictions(model, params, batch, meta, cfg: TrainConfig, path: Path, count: int = 4) -> None:
    """Predicted vs true mask and motion of p for a few validation actions that move their part."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    inputs, targets = prepare(jax.random.PRNGKey(0), batch, cfg, train=False)
    pred = jax.device_get(jax.jit(lambda p, *a: model.apply({"params": p}, *a, train=False))(params, *inputs))
    ok = np.asarray(batch.valid & batch.success)
    ok = ok if ok.any() else np.asarray(batch.valid)
    picks = [(b, int(np.argmax(ok[b]))) for b in np.flatnonzero(ok.any(axis=1))][:count]  # one per state
    fig = plt.figure(figsize=(4.2 * len(picks), 8))
    for j, (b, k) in enumerate(picks):
        xyz = np.asarray(batch.cloud.xyz[b])
        p = np.asarray(batch.position[b, k])
        for row, (mask, t, title) in enumerate(
            (
                (batch.mask[b, k], batch.motion[b, k], "true"),
                (pred.mask_logits[b, k] > 0, pred.transform[b, k], "predicted"),
            )
        ):
            ax = fig.add_subplot(2, len(picks), row * len(picks) + j + 1, projection="3d")
            m = np.asarray(mask)
            ax.scatter(xyz[~m, 0], xyz[~m, 2], -xyz[~m, 1], s=0.4, c="0.65")
            ax.scatter(xyz[m, 0], xyz[m, 2], -xyz[m, 1], s=0.7, c="tab:orange")
            q = np.asarray(t)[:3, :3] @ p + np.asarray(t)[:3, 3]
            ax.plot([p[0], q[0]], [p[2], q[2]], [-p[1], -q[1]], c="tab:blue", lw=2)
            u = np.asarray(batch.direction[b, k])
            ax.quiver(p[0], p[2], -p[1], u[0] * 0.3, u[2] * 0.3, -u[1] * 0.3, color="tab:red")
            name = meta.names[int(batch.object[b])]
            ax.set_title(f"{title}: {name}\n|p'-p| {np.linalg.norm(q - p):.3f} m", fontsize=8)
            ax.view_init(elev=5, azim=-80)
            ax.set_axis_off()
    fig.suptitle(
        "validation pairs (test categories): orange = mask, red = action u, blue = p moved by the motion"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
