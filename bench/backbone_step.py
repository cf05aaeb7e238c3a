"""Where the motion prior's training step goes: the backbone's forward + backward, variant by variant.

    python bench/backbone_step.py                        # base model, B = 64, N = 4096 (run it on the GPU)
    python bench/backbone_step.py --states 4 --points 1024 --steps 2    # a CPU smoke run
    python bench/backbone_step.py --json out.json

Times, after compilation, on synthetic surface clouds (points on the faces of boxes, as the engine's
clouds of cabinets): ``levels`` (serialization, cells, neighbour maps and pooling runs: the integer
geometry of every level), the forward pass alone, and forward + backward of a scalar loss of the
features (what the train step pays per state) for each variant of ``BackboneConfig``: ``gradients``
"scatter" (autodiff's scatter-add transposes: the baseline) and "gather" (mjx_iad.model.gathers),
with the full sparse-conv CPE and the depthwise one. Prints a markdown table (states/s and ms per
step); paste it into bench/RESULTS.md with the card and the command.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def surface_clouds(rng, states: int, points: int):
    """(B, N, 3) points on the faces of random boxes (metres, about 5 m in front of a camera) and
    (B, N, 6) features (RGB in [0, 1], unit normals)."""
    import numpy as np

    size = rng.uniform(0.3, 1.2, size=(states, 1, 3))
    face = rng.integers(0, 3, size=(states, points))
    side = rng.choice([-0.5, 0.5], size=(states, points))
    xyz = (rng.uniform(-0.5, 0.5, size=(states, points, 3))).astype(np.float32)
    np.put_along_axis(xyz, face[..., None], side[..., None], axis=2)
    normals = np.zeros_like(xyz)
    np.put_along_axis(normals, face[..., None], np.sign(side)[..., None], axis=2)
    xyz = xyz * size + np.array([0.0, 0.0, 5.0])
    rgb = rng.uniform(0, 1, size=xyz.shape)
    return xyz.astype(np.float32), np.concatenate([rgb, normals], axis=-1).astype(np.float32)


def timed(fn, args, steps: int) -> tuple[float, float]:
    """(compile + first call seconds, mean seconds per call afterwards)."""
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(steps):
        out = fn(*args)
    jax.block_until_ready(out)
    return first, (time.perf_counter() - t0) / steps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--states", type=int, default=64, help="clouds per step (B)")
    ap.add_argument("--points", type=int, default=4096, help="points per cloud (N)")
    ap.add_argument("--model", choices=["small", "base"], default="base", help="model preset")
    ap.add_argument("--steps", type=int, default=10, help="timed calls per measurement")
    ap.add_argument(
        "--variants",
        nargs="+",
        default=["scatter", "gather", "gather-depthwise"],
        help="GRADIENTS[-depthwise]: BackboneConfig.gradients, and the depthwise CPE if suffixed",
    )
    ap.add_argument(
        "--no-forward", action="store_true", help="time forward + backward only (half the compiles)"
    )
    ap.add_argument("--json", default=None, help="also write the rows here")
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp
    import numpy as np

    from mjx_iad.model import MotionPriorConfig
    from mjx_iad.model.backbone import PointTransformer, build_levels

    base = getattr(MotionPriorConfig, args.model)().backbone
    xyz, features = surface_clouds(np.random.default_rng(0), args.states, args.points)
    xyz, features = jnp.asarray(xyz), jnp.asarray(features)
    rows = []

    centred = xyz - jnp.mean(xyz, axis=1, keepdims=True)
    first, per = timed(jax.jit(lambda p: build_levels(p, base)), (centred,), args.steps)
    rows.append({"variant": "levels only", "pass": "geometry", "ms": per * 1e3, "compile_s": first})

    for variant in args.variants:
        gradients, _, cpe = variant.partition("-")
        cfg = dataclasses.replace(base, gradients=gradients, cpe=cpe or base.cpe)
        model = PointTransformer(cfg)
        rngs = {"params": jax.random.key(0), "shuffle": jax.random.key(1)}
        params = jax.jit(lambda x, f, model=model, rngs=rngs: model.init(rngs, x, f, train=True))(
            xyz, features
        )

        def loss(params, x, f, model=model):
            out = model.apply(params, x, f, train=True, rngs={"shuffle": jax.random.key(2)})
            return jnp.mean(jnp.square(out))

        forward = jax.jit(loss)
        backward = jax.jit(jax.grad(loss))
        passes = [("forward + backward", backward)]
        if not args.no_forward:
            passes.insert(0, ("forward", forward))
        for name, fn in passes:
            first, per = timed(fn, (params, xyz, features), args.steps)
            rows.append({"variant": variant, "pass": name, "ms": per * 1e3, "compile_s": first})
            print(rows[-1], flush=True)

    device = jax.devices()[0].device_kind
    print(
        f"\nbackbone {args.model}, B = {args.states}, N = {args.points}, {base.dtype}, device {device}, "
        f"jax {jax.__version__}\n"
    )
    print("| variant | pass | ms / step | states/s | compile s |")
    print("|---|---|---|---|---|")
    for r in rows:
        r["states_per_s"] = args.states / (r["ms"] / 1e3)
        print(
            f"| {r['variant']} | {r['pass']} | {r['ms']:.1f} | {r['states_per_s']:,.0f} | {r['compile_s']:.1f} |"
        )
    if args.json:
        meta = {"device": device, "states": args.states, "points": args.points, "model": args.model}
        Path(args.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
