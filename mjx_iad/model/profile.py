"""Time the motion prior's training step alone (no engine): compile time, step time, states/s, pairs/s.

Synthetic partial views (points on three faces of a 1 m box about 5 m from the camera, so the grid
neighbourhoods look like real clouds'), random actions and labels; one step is forward + backward +
an AdamW update, as training runs it. One JSON line per configuration::

    python -m mjx_iad.model.profile --preset base --states 64 --actions 16 --points 4096 \
        --cpe depthwise sparse_conv --attention xla cudnn
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjx_iad.model.config import MotionPriorConfig
from mjx_iad.model.losses import motion_prior_loss
from mjx_iad.model.motion_prior import MotionPrior, count_parameters


def synthetic_batch(key: jax.Array, states: int, actions: int, points: int):
    """Network inputs and Eq. 6 targets for ``states`` views of a box, camera frame, metres."""
    k = jax.random.split(key, 8)
    face = jax.random.randint(k[0], (states, points), 0, 3)
    uv = jax.random.uniform(k[1], (states, points, 2))
    zero = jnp.zeros((states, points))
    xyz = jnp.where(
        (face == 0)[..., None],
        jnp.stack([uv[..., 0], uv[..., 1], zero], -1),
        jnp.where(
            (face == 1)[..., None],
            jnp.stack([zero, uv[..., 0], uv[..., 1]], -1),
            jnp.stack([uv[..., 0], zero, uv[..., 1]], -1),
        ),
    )
    xyz = xyz + jnp.array([-0.5, -0.5, 4.5])  # (B, N, 3)
    features = jax.random.uniform(k[2], (states, points, 6))
    index = jax.random.randint(k[3], (states, actions), 0, points)
    position = jnp.take_along_axis(xyz, index[..., None], axis=1)
    direction = jax.random.normal(k[4], (states, actions, 3))
    direction = direction / jnp.linalg.norm(direction, axis=-1, keepdims=True)
    eye = jnp.broadcast_to(jnp.eye(3), (states, actions, 3, 3))
    targets = SimpleNamespace(
        local_rotation=eye,
        local_translation=0.05 * direction,
        motion=jnp.broadcast_to(jnp.eye(4), (states, actions, 4, 4)),
        mask=jax.random.uniform(k[5], (states, actions, points)) < 0.3,
        end_state=jax.random.uniform(k[6], (states, actions)) < 0.5,
    )
    return (xyz, features, index, position, direction), targets


def profile(cfg: MotionPriorConfig, states: int, actions: int, points: int, steps: int = 10) -> dict:
    model = MotionPrior(cfg)
    inputs, targets = synthetic_batch(jax.random.PRNGKey(0), states, actions, points)
    valid = jnp.ones((states, actions), bool)
    params = jax.jit(model.init)(jax.random.PRNGKey(1), *inputs)
    tx = optax.adamw(1e-3)
    opt = tx.init(params)

    @jax.jit
    def step(params, opt, key):
        def loss(p):
            pred = model.apply(p, *inputs, train=True, rngs={"shuffle": key})
            return motion_prior_loss(pred, targets, valid)

        (value, _), grads = jax.value_and_grad(loss, has_aux=True)(params)
        updates, opt = tx.update(grads, opt, params)
        return optax.apply_updates(params, updates), opt, value

    start = time.perf_counter()
    params, opt, value = jax.block_until_ready(step(params, opt, jax.random.PRNGKey(0)))
    compile_s = time.perf_counter() - start
    times = []
    for i in range(steps):
        start = time.perf_counter()
        params, opt, value = jax.block_until_ready(step(params, opt, jax.random.PRNGKey(i + 1)))
        times.append(time.perf_counter() - start)
    step_s = float(np.median(times))
    memory = getattr(jax.devices()[0], "memory_stats", lambda: None)() or {}
    backbone = cfg.backbone
    return {
        "device": jax.devices()[0].device_kind,
        "cpe": backbone.cpe,
        "attention": backbone.attention,
        "dtype": backbone.dtype,
        "patch": backbone.patch_size,
        "states": states,
        "actions": actions,
        "points": points,
        "params": count_parameters(params),
        "compile_s": round(compile_s, 2),
        "step_ms": round(1e3 * step_s, 2),
        "states_per_s": round(states / step_s, 1),
        "pairs_per_s": round(states * actions / step_s, 1),
        "loss": float(value),
        "peak_gib": round(memory.get("peak_bytes_in_use", 0) / 2**30, 2),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--preset", choices=("small", "base"), default="small", help="MotionPriorConfig preset"
    )
    parser.add_argument("--states", type=int, default=2, help="clouds per batch (B)")
    parser.add_argument("--actions", type=int, default=4, help="actions per cloud (K)")
    parser.add_argument("--points", type=int, default=512, help="points per cloud (N)")
    parser.add_argument("--steps", type=int, default=10, help="timed steps after the compiling one")
    parser.add_argument("--cpe", nargs="+", default=[None], help="CPE kinds to time (default: the preset's)")
    parser.add_argument(
        "--attention",
        nargs="+",
        default=["preset"],
        help="attention implementations: none, xla, cudnn (default: the preset's)",
    )
    parser.add_argument("--dtype", default=None, help="compute dtype (default: the preset's)")
    parser.add_argument(
        "--patch", type=int, nargs="+", default=[None], help="patch sizes (default: the preset's)"
    )
    args = parser.parse_args(argv)
    base = getattr(MotionPriorConfig, args.preset)()
    for cpe in args.cpe:
        for attention in args.attention:
            for patch in args.patch:
                backbone = base.backbone
                changes = {
                    "cpe": cpe or backbone.cpe,
                    "dtype": args.dtype or backbone.dtype,
                    "patch_size": patch or backbone.patch_size,
                }
                if attention != "preset":
                    changes["attention"] = None if attention == "none" else attention
                cfg = dataclasses.replace(base, backbone=dataclasses.replace(backbone, **changes))
                print(
                    json.dumps(profile(cfg, args.states, args.actions, args.points, args.steps)), flush=True
                )


if __name__ == "__main__":
    main()
