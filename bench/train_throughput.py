"""Motion-prior training throughput: action-motion pairs/s and states/s consumed, with the generator's share.

    python bench/train_throughput.py                       # K = 1, 4, 16 at N = 4096, the gpu preset's model
    python bench/train_throughput.py --devices 1 all       # data-parallel scaling (same per-device batch)
    python bench/train_throughput.py --json out.json

For each K (and device count) it times, after compilation, (a) the engine's generate alone, (b) the
jitted train step alone on a fixed batch, (c) the real loop (generate + train step each step, as
``train.py`` runs it). pairs/s = steps * B * K / time of (c); the generator's share = (a) / (c).
Prints a markdown table (paste it into bench/RESULTS.md with the card and the command).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--actions-per-state", type=int, nargs="+", default=[1, 4, 16], help="K values")
    ap.add_argument("--states", type=int, default=64, help="states per step per device (B)")
    ap.add_argument("--points", type=int, default=4096, help="points per cloud (N)")
    ap.add_argument("--objects", type=int, default=110, help="procedural training objects in the library")
    ap.add_argument("--model", choices=["small", "base"], default="base", help="model preset")
    ap.add_argument("--steps", type=int, default=20, help="timed steps per measurement")
    ap.add_argument(
        "--devices", nargs="+", default=["all"], help="device counts to run on: integers or 'all'"
    )
    ap.add_argument(
        "--gradients",
        nargs="+",
        default=["gather"],
        choices=["gather", "scatter"],
        help="BackboneConfig.gradients to time (scatter: autodiff's scatter-add transposes, the baseline)",
    )
    ap.add_argument("--online", action="store_true", help="time the online-sampling generator instead")
    ap.add_argument("--workdir", default="runs/bench_train", help="objects cache")
    ap.add_argument("--json", default=None, help="also write the rows here")
    args = ap.parse_args(argv)

    import jax
    import numpy as np
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    from mjx_iad import training
    from mjx_iad.datagen import procedural_objects
    from mjx_iad.model import MotionPrior, MotionPriorConfig
    from mjx_iad.objects.registry import TRAIN_CATEGORIES
    from mjx_iad.sim.library import LibraryConfig, build_library, to_device

    folders = procedural_objects(Path(args.workdir) / "objects", args.objects, TRAIN_CATEGORIES, 0)
    lib_host, _ = build_library(folders, LibraryConfig(num_points=16384))
    rows = []
    all_devices = jax.devices()
    for dev_arg in args.devices:
        n_dev = len(all_devices) if dev_arg == "all" else int(dev_arg)
        mesh = Mesh(np.array(all_devices[:n_dev]), ("data",))
        replicated, sharded = NamedSharding(mesh, P()), NamedSharding(mesh, P("data"))
        lib = jax.device_put(to_device(lib_host), replicated)
        for k, gradients in itertools.product(args.actions_per_state, args.gradients):
            b = args.states * n_dev
            model_cfg = getattr(MotionPriorConfig, args.model)()
            model_cfg = dataclasses.replace(
                model_cfg, backbone=dataclasses.replace(model_cfg.backbone, gradients=gradients)
            )
            cfg = dataclasses.replace(
                training.preset("gpu"),
                states=b,
                actions_per_state=k,
                points=args.points,
                model=model_cfg,
            )
            engine = training.make_engine(cfg)
            model = MotionPrior(cfg.model)
            tx = training.make_optimizer(cfg)
            state = jax.device_put(training.init_state(model, tx, cfg), replicated)
            if args.online:
                propose = training.make_proposer(model, cfg)

                # Loop variables bound as defaults: each jit closes over this iteration's values.
                def online(params, key, engine=engine, lib=lib, b=b, k=k, propose=propose):
                    return training.generate_online(
                        engine,
                        key,
                        lib,
                        b,
                        k,
                        lambda kk, cloud, part, static: propose(params, kk, cloud, part, static),
                    )

                gen = jax.jit(online, out_shardings=sharded)
                generate = lambda key: gen(state.params, key)  # noqa: E731,B023
            else:
                gen = jax.jit(lambda key: engine.generate(key, lib, b, k), out_shardings=sharded)  # noqa: B023
                generate = gen
            step = jax.jit(training.make_train_step(model, tx, cfg), donate_argnums=(0,))
            key = jax.random.PRNGKey(0)
            t0 = time.perf_counter()
            batch = jax.block_until_ready(generate(key))
            state, m = step(state, batch)
            jax.block_until_ready(m)
            compile_s = time.perf_counter() - t0

            def timed(fn):
                t = time.perf_counter()
                out = None
                for i in range(args.steps):
                    out = fn(i)
                jax.block_until_ready(out)
                return time.perf_counter() - t

            t_gen = timed(lambda i: generate(jax.random.fold_in(key, i)))  # noqa: B023

            def train_only(i):
                nonlocal state
                state, metrics = step(state, batch)  # noqa: B023
                return metrics

            t_train = timed(train_only)

            def loop(i):
                nonlocal state
                state, metrics = step(state, generate(jax.random.fold_in(key, 1000 + i)))  # noqa: B023
                return metrics

            t_loop = timed(loop)
            pairs = args.steps * b * k
            row = {
                "devices": n_dev,
                "K": k,
                "B": b,
                "N": args.points,
                "model": args.model,
                "gradients": gradients,
                "params": int(sum(x.size for x in jax.tree_util.tree_leaves(state.params))),
                "pairs_per_s": pairs / t_loop,
                "states_per_s": args.steps * b / t_loop,
                "train_only_pairs_per_s": pairs / t_train,
                "generator_pairs_per_s": pairs / t_gen,
                "generator_share": t_gen / t_loop,
                "step_ms": 1e3 * t_loop / args.steps,
                "compile_s": compile_s,
                "online": args.online,
            }
            rows.append(row)
            if args.json:  # after every row: a run cut short keeps what it measured
                Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
            print(
                f"devices {n_dev} K {k} {gradients}: {row['pairs_per_s']:,.0f} pairs/s, generator share "
                f"{row['generator_share']:.2f}, step {row['step_ms']:.1f} ms",
                flush=True,
            )
    dev = all_devices[0]
    print(
        f"\n{dev.platform} {getattr(dev, 'device_kind', '')}, {len(all_devices)} device(s) visible, jax "
        f"{jax.__version__}\n"
    )
    print(
        "| devices | gradients | K | B states | N | pairs/s | states/s | train step alone (pairs/s) | generator alone (pairs/s) "
        "| generator share | step ms |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['devices']} | {r['gradients']} | {r['K']} | {r['B']} | {r['N']} | {r['pairs_per_s']:,.0f} | {r['states_per_s']:,.0f} "
            f"| {r['train_only_pairs_per_s']:,.0f} | {r['generator_pairs_per_s']:,.0f} | {r['generator_share']:.2f} "
            f"| {r['step_ms']:.1f} |"
        )
    base = {(r["K"], r["gradients"]): r for r in rows if r["devices"] == 1}
    for r in rows:
        if r["devices"] > 1 and (r["K"], r["gradients"]) in base:
            eff = r["pairs_per_s"] / (r["devices"] * base[r["K"], r["gradients"]]["pairs_per_s"])
            print(f"scaling K={r['K']}: {r['devices']} devices at {eff:.1%} of linear")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
