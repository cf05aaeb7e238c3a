"""The motion prior's inference bundle: parameters, configuration and model card in one small folder.

Training keeps full orbax checkpoints (parameters + optimiser state) for resuming; what evaluation
and users load is this bundle, written atomically by :func:`export`::

    BUNDLE/params.msgpack   flax msgpack of the parameter tree (float32, or bfloat16 with dtype=)
    BUNDLE/config.json      {"model": MotionPriorConfig, "engine": EngineConfig} as nested dicts
    BUNDLE/card.json        how it was made: command, card, steps, pairs seen, wall time, commit, metrics

:func:`load` rebuilds the network from the bundle alone and runs on CPU without a GPU present.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from converters.atomic import atomic_folder
from converters.errors import InputError
from mjx_iad.model.config import MotionPriorConfig
from mjx_iad.model.motion_prior import MotionPrior


def config_from_dict(cls, d: dict):
    """Rebuild a (nested) frozen config dataclass from :func:`dataclasses.asdict` output (lists -> tuples)."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in d:
            continue  # a field added after the file was written keeps its default
        v, t = d[f.name], hints[f.name]
        args = [a for a in typing.get_args(t) if a is not type(None)]
        target = (
            t if dataclasses.is_dataclass(t) else next((a for a in args if dataclasses.is_dataclass(a)), None)
        )
        if target is not None and isinstance(v, dict):
            v = config_from_dict(target, v)
        elif isinstance(v, list):
            v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        kwargs[f.name] = v
    return cls(**kwargs)


@dataclass(frozen=True)
class LoadedPrior:
    model: MotionPrior
    params: Any
    config: MotionPriorConfig
    engine_config: Any  # mjx_iad.sim.interaction.EngineConfig the prior was trained with
    card: dict
    path: Path
    task: str = "motion_prior"  # which network (mjx_iad.tasks): motion_prior, where2act, classifier


LoadedNetwork = LoadedPrior  # any task's bundle loads into the same record


def export(
    params,
    model_cfg: MotionPriorConfig,
    engine_cfg,
    path: str | Path,
    card: dict | None = None,
    dtype: str = "float32",
    task: str = "motion_prior",
) -> Path:
    """Write the bundle to ``path`` (atomically: the old bundle stays until the new one is complete)."""
    params = jax.device_get(params)
    cast = {"float32": np.float32, "bfloat16": jnp.bfloat16}[dtype]
    params = jax.tree_util.tree_map(lambda x: np.asarray(x).astype(cast), params)
    path = Path(path)
    with atomic_folder(path) as tmp:
        (tmp / "params.msgpack").write_bytes(serialization.msgpack_serialize(params))
        doc = {
            "task": task,
            "model": model_cfg.to_dict(),
            "engine": dataclasses.asdict(engine_cfg),
            "param_dtype": dtype,
        }
        (tmp / "config.json").write_text(json.dumps(doc, indent=1) + "\n")
        (tmp / "card.json").write_text(json.dumps(card or {}, indent=1, default=float) + "\n")
    return path


def load(path: str | Path, task: str | None = "motion_prior") -> LoadedPrior:
    """Load a bundle written by :func:`export`; parameters come back as float32 host arrays.

    ``task`` is the network the caller expects (``None``: whichever the bundle holds); a bundle of
    another network is refused with a clear error. Bundles written before tasks existed are motion priors.
    """
    from mjx_iad import tasks
    from mjx_iad.sim.interaction import EngineConfig

    path = Path(path)
    for name in ("params.msgpack", "config.json"):
        if not (path / name).is_file():
            raise InputError(
                path / name,
                None,
                "missing",
                "pass a folder written by train.py (OUT/motion_prior) or "
                "the shipped assets/checkpoints/motion_prior",
            )
    try:
        doc = json.loads((path / "config.json").read_text())
        found = doc.get("task", "motion_prior")
        if task is not None and found != task:
            raise InputError(
                path,
                None,
                f"this bundle holds a {found!r} network, not a {task!r} one",
                f"pass the {task} bundle (train.py --model {task} writes OUT/{task})",
            )
        cfg = tasks.model_config_from_dict(found, doc["model"])
        engine_cfg = config_from_dict(EngineConfig, doc.get("engine", {}))
        params = serialization.msgpack_restore((path / "params.msgpack").read_bytes())
    except (ValueError, KeyError, TypeError) as e:
        raise InputError(
            path,
            None,
            f"unreadable motion-prior bundle ({type(e).__name__}: {e})",
            "re-export it with train.py or restore the shipped copy",
        ) from None
    params = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32), params)
    card = json.loads((path / "card.json").read_text()) if (path / "card.json").is_file() else {}
    return LoadedPrior(tasks.get(found).network(cfg), params, cfg, engine_cfg, card, path, found)
