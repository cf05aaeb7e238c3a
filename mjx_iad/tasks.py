"""What each trained network learns from the engine: one training loop (:mod:`mjx_iad.training`), several networks.

A :class:`Task` names the network, its configuration, the batch it needs (made on the device from the
engine's interaction batch and the library, jittable, the library an argument) and its loss. The loop
in :func:`mjx_iad.training.train` is the same for all of them: ``train.py --model NAME``.

- ``motion_prior``: the paper's Psi(S, a) (section 3.2), Eq. 6, with online sampling;
- ``where2act``: the actionability + joint network of baselines C, D and E (section 4.3), trained
  on the same engine batches (label: the engine's ``success``; joints from the library);
- ``classifier``: the frame-wise anomaly classifier of baselines A, B and C, trained on normal frames
  and online pseudo-anomalies (:mod:`mjx_iad.pseudo_anomalies`).

Every task augments the clouds the same way (:func:`mjx_iad.training.augment`) so that no network
depends on the engine's exact normals.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp


@dataclass(frozen=True)
class Task:
    name: str
    config_type: type  # the network's frozen config (to_dict / from_dict, small() / base())
    network: type  # flax module class built as network(config)
    init: Callable  # (model, key, cfg) -> params
    generate: Callable  # (engine, key, lib, num_states, actions_per_state, cfg) -> batch (leading axis B)
    loss: Callable  # (model, params, batch, key, cfg, train) -> (scalar loss, metrics dict)
    validation: tuple[str, ...]  # the metrics validation reports (from the eval-mode loss)
    optional_validation: tuple[str, ...] = ()  # ... and these where the network computes them
    online: bool = False  # online sampling of actions (paper 4.2): the motion prior only
    actions: bool = True  # trains on action-motion pairs (False: on frames; "pairs" then counts frames)

    def model_config(self, size: str):
        return getattr(self.config_type, size)()


def _dummy_cloud(cfg, key):
    n = cfg.points
    xyz = jax.random.normal(jax.random.fold_in(key, 1), (1, n, 3)) * 0.3 + jnp.array([0.0, 0.0, 5.0])
    return xyz, jnp.zeros((1, n, 6))


def _init_rngs(key):
    return {"params": jax.random.fold_in(key, 2), "shuffle": jax.random.fold_in(key, 3)}


# ---------------------------------------------------------------------------------------------
# The motion prior
# ---------------------------------------------------------------------------------------------


def _motion_prior_init(model, key, cfg):
    xyz, features = _dummy_cloud(cfg, key)
    k = 1
    ci = jnp.zeros((1, k), jnp.int32)
    u = jnp.ones((1, k, 3)) / 3**0.5
    return model.init(_init_rngs(key), xyz, features, ci, xyz[:, :k], u, train=False)["params"]


def _engine_batch(engine, key, lib, num_states, actions_per_state, cfg):
    return engine.generate(key, lib, num_states, actions_per_state, cfg.chunk)


def _motion_prior_loss(model, params, batch, key, cfg, train):
    from mjx_iad.model import motion_prior_loss
    from mjx_iad.training import prepare

    k_aug, k_shuffle = jax.random.split(key)
    inputs, targets = prepare(k_aug, batch, cfg, train=train)
    rngs = {"shuffle": k_shuffle} if train else None
    pred = model.apply({"params": params}, *inputs, train=train, rngs=rngs)
    loss, metrics = motion_prior_loss(pred, targets, batch.valid, cfg.loss)
    # T p = p + t_L (Eq. 3): the error of the moved contact point is the local-translation error
    return loss, dict(metrics, contact_error_m=metrics["translation_l2"])


# ---------------------------------------------------------------------------------------------
# Where2Act (baselines C, D, E)
# ---------------------------------------------------------------------------------------------


def _where2act_init(model, key, cfg):
    xyz, features = _dummy_cloud(cfg, key)
    ci = jnp.zeros((1, 1), jnp.int32)
    u = jnp.ones((1, 1, 3)) / 3**0.5
    return model.init(_init_rngs(key), xyz, features, ci, u, train=False)["params"]


def _where2act_batch(engine, key, lib, num_states, actions_per_state, cfg):
    from mjx_iad.model.where2act import where2act_labels

    batch = engine.generate(key, lib, num_states, actions_per_state, cfg.chunk)
    return batch, where2act_labels(batch, lib, engine.cfg.template)


def _where2act_loss(model, params, data, key, cfg, train):
    from mjx_iad.model.where2act import Where2ActLossConfig, where2act_loss
    from mjx_iad.training import augment

    batch, labels = data
    xyz, features, ci = batch.cloud.xyz, batch.cloud.features, batch.cloud_index
    k_aug, k_shuffle = jax.random.split(key)
    if train:
        xyz, features, index = augment(k_aug, xyz, features, ci, cfg.augment)
        labels = labels.gather(index, xyz)
    rngs = {"shuffle": k_shuffle} if train else None
    pred = model.apply({"params": params}, xyz, features, ci, batch.direction, train=train, rngs=rngs)
    return where2act_loss(pred, labels, Where2ActLossConfig())


def _tasks() -> dict[str, Task]:
    from mjx_iad.model import MotionPrior, MotionPriorConfig
    from mjx_iad.model.where2act import Where2Act, Where2ActConfig

    tasks = [
        Task(
            "motion_prior",
            MotionPriorConfig,
            MotionPrior,
            _motion_prior_init,
            _engine_batch,
            _motion_prior_loss,
            ("transform_mse", "mask_iou", "end_state_accuracy", "confidence", "contact_error_m"),
            optional_validation=("success_accuracy", "success_rate"),  # HeadConfig.success
            online=True,
        ),
        Task(
            "where2act",
            Where2ActConfig,
            Where2Act,
            _where2act_init,
            _where2act_batch,
            _where2act_loss,
            (
                "actionability_accuracy",
                "success_rate",
                "movable_iou",
                "joint_type_accuracy",
                "axis_error_deg",
            ),
        ),
    ]
    try:
        tasks.append(_classifier_task())
    except ImportError:  # pragma: no cover - the classifier modules are optional until they land
        pass
    return {t.name: t for t in tasks}


# ---------------------------------------------------------------------------------------------
# The frame-wise anomaly classifier (baselines A, B, C)
# ---------------------------------------------------------------------------------------------


def _classifier_init(model, key, cfg):
    xyz, features = _dummy_cloud(cfg, key)
    return model.init(_init_rngs(key), xyz, features, train=False)["params"]


def _classifier_batch(engine, key, lib, num_states, actions_per_state, cfg):
    """Observed frames (no physics) and their pseudo-anomalous versions (half of them, by default)."""
    from mjx_iad import pseudo_anomalies

    k_obs, k_pa = jax.random.split(key)
    frames = pseudo_anomalies.observe_frames(engine, k_obs, lib, num_states)
    perturbed = pseudo_anomalies.perturb(
        k_pa, frames, lib, pseudo_anomalies.PseudoAnomalyConfig(), engine.kinds
    )
    return frames.cloud, perturbed


def _classifier_loss(model, params, data, key, cfg, train):
    from mjx_iad.model.classifier import classifier_loss
    from mjx_iad.training import augment

    cloud, perturbed = data
    xyz, features = perturbed.xyz, perturbed.features(cloud.rgb)
    point_label = perturbed.point_label
    k_aug, k_shuffle = jax.random.split(key)
    if train:
        no_action = jnp.zeros((xyz.shape[0], 1), jnp.int32)
        xyz, features, index = augment(k_aug, xyz, features, no_action, cfg.augment)
        point_label = jnp.take_along_axis(point_label, index, axis=1)
    rngs = {"shuffle": k_shuffle} if train else None
    pred = model.apply({"params": params}, xyz, features, train=train, rngs=rngs)
    return classifier_loss(pred, perturbed.frame_label, point_label, model.config)


def _classifier_task() -> Task:
    from mjx_iad.model.classifier import ClassifierConfig, FrameClassifier

    return Task(
        "classifier",
        ClassifierConfig,
        FrameClassifier,
        _classifier_init,
        _classifier_batch,
        _classifier_loss,
        ("frame_accuracy", "point_iou", "anomalous_point_iou", "anomalous_fraction"),
        actions=False,
    )


_REGISTRY: dict[str, Task] | None = None


def tasks() -> dict[str, Task]:
    """name -> :class:`Task` of every trainable network."""
    global _REGISTRY
    if _REGISTRY is None:
        _REGISTRY = _tasks()
    return _REGISTRY


def get(name: str) -> Task:
    registry = tasks()
    if name not in registry:
        raise ValueError(f"unknown model {name!r}: choose one of {', '.join(registry)}")
    return registry[name]


def model_config_from_dict(task: str, d: dict[str, Any]):
    return get(task).config_type.from_dict(d)
