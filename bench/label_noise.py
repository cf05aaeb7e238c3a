"""How much does an action's outcome change when the cup lands a little elsewhere on the same part?

Every motion prior trained so far stops at the same validation error (transform MSE 0.069-0.070 on
the `gpu` preset's validation, 1.5M to 16M pairs; docs/evaluation.md, nineteenth session). This script
measures how much of that the labels themselves carry. For engine states and part actions (p, u), it
pulls the part again from the same state with the same u at another visible point p' of the same
part, drawn at a distance r from p (within +-25%), and compares the two outcomes:

- the squared difference of the 16 entries of the two camera-frame motions (the validation's
  transform-MSE units), its mean, median and the share above 0.01;
- the difference of the two displacements t_L of the contact point, and how often success and the
  cup letting go (``detached``) flip.

If T(p) and T(p') were two independent draws of what a network that cannot resolve the part below r
sees as one action, the best such network would still err by half their mean squared difference: that
is the ``floor`` column, to hold against the prior's own error on the same actions (``--bundle``) and
against the error of predicting no motion at all (``no-motion MSE``: how much the labels vary between
actions).
The network sees 512 points (about 7 cm apart on a 1.5 m object) through 5 cm cells, so r of 2-5 cm
is its scale. ``r = 0`` pulls at p again: a self-check that must give exactly the engine's labels.
``--stretch`` repeats the measurement with other distances at which the cup lets go
(``SuctionConfig.stretch``, 0.15 m by default): how much of the spread the cup letting go makes.

Run on CPU: ``python bench/label_noise.py --bundle runs/gpu/motion_prior`` (a few minutes);
``--json FILE`` also writes the numbers there. Camera frame, metres.
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

BAND = 0.25  # p' is drawn at a distance within r (1 +- BAND) of p


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--categories",
        choices=("test", "train"),
        nargs="+",
        default=["train", "test"],
        help="procedural objects of the 11 training categories and/or the 10 test ones (default both)",
    )
    ap.add_argument(
        "--objects", type=int, default=22, help="procedural objects per category set (default 22)"
    )
    ap.add_argument("--states", type=int, default=32, help="observed states per category set (default 32)")
    ap.add_argument("--actions", type=int, default=8, help="part actions per state (default 8)")
    ap.add_argument(
        "--radii",
        type=float,
        nargs="+",
        default=[0.0, 0.01, 0.02, 0.04],
        help="distances r (metres) of the second contact point from the first (default 0 0.01 0.02 0.04)",
    )
    ap.add_argument(
        "--stretch",
        type=float,
        nargs="+",
        default=[0.15],
        help="distances (metres) between the commanded gripper and the contact point at which the cup "
        "lets go, one measurement each (default 0.15, the engine's; e.g. 0.15 10 for a cup that never lets go)",
    )
    ap.add_argument(
        "--joint-fraction",
        type=float,
        default=0.0,
        help="share of the part actions pulled along the joint, as train.py --joint-fraction (default 0)",
    )
    ap.add_argument("--points", type=int, default=512, help="cloud points N (default 512; --bundle: its own)")
    ap.add_argument(
        "--zbuffer", type=int, default=64, help="engine camera resolution, pixels a side (default 64)"
    )
    ap.add_argument(
        "--bundle", default=None, help="a motion-prior bundle: also its error on the same actions"
    )
    ap.add_argument("--seed", type=int, default=777, help="seed of the objects and the data (default 777)")
    ap.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    return ap


def offset_points(key, points, candidates, position, low: float, high: float):
    """For each contact point, another candidate pool point at a distance in [low, high] from it.

    ``points`` (P, 3) and ``position`` (K, 3) in one frame (metres), ``candidates`` (P,) bool. Returns
    (index (K,) int32 drawn uniformly among the candidates in the band, ok (K,) bool: the band held one).
    """
    import jax
    import jax.numpy as jnp

    distance = jnp.linalg.norm(points[None, :, :] - position[:, None, :], axis=-1)  # (K, P)
    band = candidates[None, :] & (distance >= low) & (distance <= high)
    score = jnp.where(band, jax.random.gumbel(key, distance.shape), -jnp.inf)  # uniform draw in the band
    return jnp.argmax(score, axis=-1).astype(jnp.int32), jnp.any(band, axis=-1)


def make_pulls(engine, num_actions: int, radii: tuple[float, ...]):
    """Jitted ``(key, lib) -> (base Interaction, tuple of (Interaction, ok (K,)) per radius)`` for one
    state; vmap it over keys. The second pulls keep the state, u and the cloud of the first."""
    import jax
    import jax.numpy as jnp

    from mjx_iad.sim.interaction import Actions

    def one(key, lib):
        keys = jax.random.split(key, 3 + len(radii))
        state = engine.sample_state(keys[0], lib, num_actions)
        cloud, visible = engine.observe(keys[1], lib, state)
        actions = engine.choose_actions(keys[2], state, visible)
        base = engine.act(lib, state, cloud, actions)
        again = []
        for radius, k in zip(radii, keys[3:], strict=True):
            if radius == 0.0:
                index, ok = jnp.zeros(num_actions, jnp.int32), jnp.ones(num_actions, bool)
                p, n = actions.position, actions.normal
            else:
                index, ok = offset_points(
                    k,
                    state.points,
                    visible & state.moving,
                    actions.position,
                    radius * (1 - BAND),
                    radius * (1 + BAND),
                )
                p, n = state.points[index], state.normals[index]  # (K, 3) world
                facing = jnp.sum((state.camera_position - p) * n, axis=-1) >= 0
                n = n * jnp.where(facing, 1.0, -1.0)[:, None]
            moved = Actions(p, n, actions.direction, actions.static, actions.valid & ok)
            again.append((engine.act(lib, state, cloud, moved), ok))
        return base, tuple(again)

    return jax.jit(jax.vmap(one, in_axes=(0, None)))


def _transform_se(a, b):
    """(..., 4, 4) twice -> (...) mean squared difference of the 16 entries (the transform-MSE units)."""
    import numpy as np

    return np.mean((np.asarray(a) - np.asarray(b)) ** 2, axis=(-2, -1))


def compare(base, again, ok, prior_transform=None) -> dict:
    """Numbers for one radius over the part actions valid in both pulls (numpy; see the module doc)."""
    import numpy as np

    keep = np.asarray(base.valid) & np.asarray(again.valid) & np.asarray(ok) & (np.asarray(base.part) >= 0)

    def mean(x):  # over the kept actions; NaN where none is kept
        x = np.asarray(x)[keep]
        return float(x.mean()) if x.size else float("nan")

    se = _transform_se(base.motion, again.motion)
    out = {
        "actions": int(keep.sum()),
        "transform_difference_mean": mean(se),
        "transform_difference_median": float(np.median(se[keep])) if keep.any() else float("nan"),
        "share_above_0.01": mean(se > 0.01),
        "floor": mean(se) / 2,
        "translation_difference_mean_m": mean(
            np.linalg.norm(np.asarray(base.local_translation) - np.asarray(again.local_translation), axis=-1)
        ),
        "success_flips": mean(np.asarray(base.success) != np.asarray(again.success)),
        "detached_flips": mean(np.asarray(base.detached) != np.asarray(again.detached)),
        "success_rate": mean(base.success),
        "detached_rate": mean(base.detached),
        # A predictor of no motion at all, for scale: what the labels vary by between actions.
        "identity_transform_mse": mean(_transform_se(base.motion, np.eye(4))),
    }
    if prior_transform is not None:
        out["prior_transform_mse"] = mean(_transform_se(prior_transform, base.motion))
    return out


@functools.cache
def _movability():
    """bench/movability.py as a module (its ``predict``), loaded once."""
    spec = importlib.util.spec_from_file_location("movability", Path(__file__).with_name("movability.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _predict(bundle, batch):
    motion, _ = _movability().predict(bundle, batch)
    return motion.transform


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if any(r < 0 for r in args.radii) or any(s <= 0 for s in args.stretch):
        _parser().error("--radii must be >= 0 and --stretch > 0")
    if not 0.0 <= args.joint_fraction <= 1.0:
        _parser().error(f"--joint-fraction must be in [0, 1] (got {args.joint_fraction})")
    import dataclasses

    import jax

    from converters.errors import InputError
    from mjx_iad.datagen import procedural_objects
    from mjx_iad.model import checkpoint
    from mjx_iad.objects.registry import TEST_CATEGORIES, TRAIN_CATEGORIES
    from mjx_iad.observe.camera import CameraConfig
    from mjx_iad.observe.pointcloud import PointCloudConfig
    from mjx_iad.sim.interaction import Engine, EngineConfig
    from mjx_iad.sim.library import LibraryConfig, build_library, to_device
    from mjx_iad.sim.suction import SuctionConfig

    bundle = None
    if args.bundle:
        try:
            bundle = checkpoint.load(args.bundle)
        except InputError as e:
            print(f"label_noise: error: {e}", file=sys.stderr)
            return 2
    points = bundle.engine_config.cloud.num_points if bundle else args.points
    radii = tuple(args.radii)
    results: dict = {"radii": list(radii), "band": BAND, "config": vars(args)}
    with tempfile.TemporaryDirectory() as tmp:
        for which in args.categories:
            categories = TEST_CATEGORIES if which == "test" else TRAIN_CATEGORIES
            folders = procedural_objects(Path(tmp) / which, args.objects, categories, args.seed)
            lib = to_device(build_library(folders, LibraryConfig(num_points=16384, seed=0))[0])
            for stretch in args.stretch:
                engine = Engine(
                    EngineConfig(
                        suction=dataclasses.replace(SuctionConfig(), stretch=stretch),
                        camera=CameraConfig(height=args.zbuffer, width=args.zbuffer),
                        cloud=PointCloudConfig(num_points=points),
                        static_fraction=0.0,
                        joint_fraction=args.joint_fraction,
                    )
                )
                pulls = make_pulls(engine, args.actions, radii)
                keys = jax.random.split(jax.random.PRNGKey(args.seed), args.states)
                base, again = pulls(keys, lib)
                prior = _predict(bundle, base) if bundle else None
                rows = {}
                for radius, (second, ok) in zip(radii, again, strict=True):
                    row = compare(base, second, ok, prior)
                    rows[f"{radius:g}"] = row
                    print(
                        f"{which} categories, stretch {stretch:g} m, r = {100 * radius:.0f} cm: {row['actions']} "
                        f"actions (success {row['success_rate']:.2f}, detached {row['detached_rate']:.2f}); "
                        f"transform difference mean {row['transform_difference_mean']:.4f} / median "
                        f"{row['transform_difference_median']:.4f} / > 0.01: {row['share_above_0.01']:.2f}; "
                        f"floor {row['floor']:.4f}; t_L difference {100 * row['translation_difference_mean_m']:.1f} "
                        f"cm; flips: success {row['success_flips']:.2f}, detached {row['detached_flips']:.2f}"
                        + f"; no-motion MSE {row['identity_transform_mse']:.4f}"
                        + (f"; prior's MSE {row['prior_transform_mse']:.4f}" if prior is not None else "")
                    )
                results.setdefault(which, {})[f"{stretch:g}"] = rows
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
