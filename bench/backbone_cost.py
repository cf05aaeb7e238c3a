"""XLA's cost estimate of one backbone training pass (forward + backward) per state, and its time here.

    python bench/backbone_cost.py                          # the gpu preset's base backbone, N = 4096
    python bench/backbone_cost.py --cpe depthwise --states 2

Prints GFLOP and GB accessed per state from ``jax.jit(...).lower().compile().cost_analysis()`` of
the gradient of a scalar of the backbone's output (the motion prior's heads are small next to it),
and the seconds per step on this machine. With a card's peak FLOP/s and memory bandwidth this gives
a roofline for the train step that bench/train_throughput.py measures (bench/RESULTS.md). The input
is a random cloud 5 m in front of the camera (the grid structure, not the values, sets the cost).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", choices=["small", "base"], default="base", help="model preset")
    ap.add_argument("--points", type=int, default=4096, help="points per cloud (N)")
    ap.add_argument("--states", type=int, default=2, help="clouds per pass (B)")
    ap.add_argument(
        "--cpe", nargs="+", default=["sparse_conv", "depthwise"], help="positional encodings to compare"
    )
    ap.add_argument("--dtype", default="float32", help="compute dtype (bfloat16 on GPUs)")
    ap.add_argument("--repeats", type=int, default=3, help="timed passes after the first")
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp

    from mjx_iad import tasks
    from mjx_iad.model.backbone import PointTransformer

    base = tasks.get("motion_prior").model_config(args.model).backbone
    print(
        f"| CPE | GFLOP / state | GB accessed / state | s / pass here ({jax.default_backend()}, B = {args.states}) |"
    )
    print("|---|---|---|---|")
    b, n = args.states, args.points
    xyz = jax.random.normal(jax.random.PRNGKey(0), (b, n, 3)) * 0.3 + jnp.array([0.0, 0.0, 5.0])  # (B, N, 3)
    feats = jax.random.uniform(jax.random.PRNGKey(1), (b, n, 6))  # (B, N, 6)
    for cpe in args.cpe:
        net = PointTransformer(dataclasses.replace(base, cpe=cpe, dtype=args.dtype))
        rngs = {"params": jax.random.PRNGKey(2), "shuffle": jax.random.PRNGKey(3)}
        params = net.init(rngs, xyz, feats, train=True)

        def loss(p, net=net):
            out = net.apply(p, xyz, feats, train=True, rngs={"shuffle": jax.random.PRNGKey(4)})
            return jnp.mean(out**2)

        grad = jax.jit(jax.grad(loss))
        cost = grad.lower(params).compile().cost_analysis()
        cost = cost[0] if isinstance(cost, list) else cost
        jax.block_until_ready(grad(params))
        t0 = time.perf_counter()
        for _ in range(args.repeats):
            jax.block_until_ready(grad(params))
        seconds = (time.perf_counter() - t0) / args.repeats
        print(
            f"| {cpe} | {cost.get('flops', 0.0) / b / 1e9:.2f} | {cost.get('bytes accessed', 0.0) / b / 1e9:.2f} "
            f"| {seconds:.2f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
