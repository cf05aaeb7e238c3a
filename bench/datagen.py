"""Throughput of the interaction engine: action-motion pairs per second, observations and labels included.

    python bench/datagen.py [--actions-per-state 1 4 16 64] [--batches 65536] [--objects 128]
                            [--physics A|B] [--other-parts rest|random] [--json OUT.json] [--append]

Builds a library of mixed procedural objects (all registered categories, cycled), then, for every
pairs-per-call size in ``--batches`` and every K in ``--actions-per-state``, times
``Engine.generate(key, lib, pairs // K, K, chunk)`` (warm-up call excluded; median of ``--repeats``)
and breaks the same call down into its stages:

- sample+observe: the state sampling, the z-buffer + resampling and choosing the K actions (once
  per state; reported in states/s);
- simulate: the state sampling and the K MJX rollouts at random pool points (no observation);
- labels: sample+observe plus the labels of K actions that did not move, minus sample+observe.

The baseline measured in the same run is the C MuJoCo reference (``mjx_iad.sim.cpu``) on one CPU
core (simulation only, no observation); the paper's PyBullet pipeline ran about 500 pairs/s (145M
pairs in 3-4 days on 64 cores). The markdown table goes to stdout; ``--json`` also writes the numbers,
``--append`` appends the table to bench/RESULTS.md, and with ``$OUT`` set a copy goes there.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from flax import struct

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PAPER_PAIRS_PER_S = 145e6 / (3.5 * 86400)  # ~480 pairs/s


def timed(fn, repeats: int) -> tuple[float, float]:
    """(median seconds of ``repeats`` calls, seconds of the first call, compile included)."""
    import jax

    t = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return statistics.median(times), first


def cpu_baseline(folders: list[str], actions: int, cfg) -> float:
    """Pairs/s of the C MuJoCo reference on one core (simulation only)."""
    from mjx_iad.sim.cpu import CpuSim

    rng = np.random.default_rng(0)
    sims = [CpuSim(Path(f) / "model.xml", cfg) for f in folders[:8]]
    t = time.perf_counter()
    for i in range(actions):
        sim = sims[i % len(sims)]
        m = sim.model
        body = m.body(sim.movable[rng.integers(len(sim.movable))]).id
        x, _ = sim.body_pose(sim.rest_qpos, body)
        u = rng.normal(size=3)
        sim.act(
            sim.rest_qpos, body, x + rng.normal(size=3) * 0.05, np.array([-1.0, 0, 0]), u / np.linalg.norm(u)
        )
    return actions / (time.perf_counter() - t)


@struct.dataclass
class NoMotion:
    """Stands in for K rollouts in the labels stage: nothing moved (the fields ``Engine.label`` reads)."""

    q: np.ndarray  # (K, S)
    detached: np.ndarray  # (K,)
    peak_force: np.ndarray  # (K,)


def stage_functions(engine, lib, num_actions: int):
    """Per-state functions of a key for the three stages (vmap them over states)."""
    import jax
    import jax.numpy as jnp

    from mjx_iad.sim.suction import rollout
    from mjx_iad.sim.template import env_model

    def observed(key):
        ks = jax.random.split(key, 3)
        st = engine.sample_state(ks[0], lib, num_actions)
        cloud, visible = engine.observe(ks[1], lib, st)
        return st, cloud, engine.choose_actions(ks[2], st, visible)

    def observe_stage(key):  # the state itself (its posed pool) stays on chip, as in generate
        _, cloud, actions = observed(key)
        return cloud, actions

    def simulate_stage(key):
        ks = jax.random.split(key, 3)
        st = engine.sample_state(ks[0], lib, num_actions)
        idx = jax.random.randint(
            ks[1], (num_actions,), 0, st.points.shape[0]
        )  # any pool point: no observation
        u = jax.random.normal(ks[2], (num_actions, 3))
        u = u / jnp.linalg.norm(u, axis=-1, keepdims=True)
        model = env_model(engine.model, st.params)

        def one(i, direction, static):
            return rollout(
                model,
                st.params,
                st.q0,
                st.points[i],
                st.normals[i],
                direction,
                ~static,
                engine.cfg.suction,
                engine.kinds,
            ).q

        return jax.vmap(one)(idx, u, st.static)

    def label_stage(key):
        st, cloud, actions = observed(key)
        q = jnp.broadcast_to(st.q0, (num_actions, st.q0.shape[0]))
        still = NoMotion(q, jnp.zeros(num_actions, bool), jnp.zeros(num_actions))

        def one(a, r):
            return engine.label(lib, st, cloud, a.position, a.normal, a.direction, a.valid, r, a.static)

        return cloud, jax.vmap(one)(actions, still)

    return observe_stage, simulate_stage, label_stage


def chunked(fn, num_states: int, chunk: int):
    """jit(keys -> fn vmapped over states, ``chunk`` states at a time), as Engine.generate does."""
    import jax

    def run(key):
        keys = jax.random.split(key, num_states).reshape(num_states // chunk, chunk, -1)
        return jax.lax.map(jax.vmap(fn), keys)

    return jax.jit(run)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--objects", type=int, default=128, help="procedural objects in the library (default 128)"
    )
    ap.add_argument("--points", type=int, default=16384, help="surface samples per object (default 16384)")
    ap.add_argument("--cloud", type=int, default=4096, help="points per observed cloud N (default 4096)")
    ap.add_argument(
        "--actions-per-state",
        type=int,
        nargs="+",
        default=[1, 4, 16, 64],
        help="K values to time, actions per observed state (default 1 4 16 64)",
    )
    ap.add_argument(
        "--batches",
        type=int,
        nargs="+",
        default=[65536],
        help="pairs per call to time (states = pairs / K; default 65536)",
    )
    ap.add_argument(
        "--chunk",
        type=int,
        default=8192,
        help="states vmapped at once inside a call (x K rollouts; bounds device memory; default 8192)",
    )
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per configuration (median reported)")
    ap.add_argument(
        "--physics",
        choices=["A", "B"],
        default="A",
        help="A: SuctionConfig's defaults; B: dt 0.02, 20+5 steps, weld timeconst 0.2",
    )
    ap.add_argument("--zbuffer", type=int, default=128, help="z-buffer resolution (pixels per side)")
    ap.add_argument(
        "--iterations", type=int, default=None, help="Newton iterations (default: SuctionConfig's)"
    )
    ap.add_argument(
        "--other-parts",
        choices=["rest", "random"],
        default="rest",
        help="EngineConfig.other_parts: the non-nested parts at rest (default) or at random states",
    )
    ap.add_argument(
        "--cpu-actions", type=int, default=200, help="actions for the C MuJoCo baseline (0: skip)"
    )
    ap.add_argument("--workdir", default=None, help="where objects are generated (default: a temp dir)")
    ap.add_argument("--json", type=Path, default=None, help="also write the measurements to this JSON file")
    ap.add_argument("--append", action="store_true", help="append the table to bench/RESULTS.md")
    args = ap.parse_args()
    for pairs in args.batches:
        for k in args.actions_per_state:
            if k < 1 or pairs % k or (pairs // k) % min(args.chunk, pairs // k):
                ap.error(
                    f"pairs per call {pairs} must split into states of K={k} and chunks of {args.chunk} states"
                )

    import jax

    from mjx_iad.datagen import procedural_objects
    from mjx_iad.objects.registry import GENERATORS
    from mjx_iad.observe.camera import CameraConfig
    from mjx_iad.observe.pointcloud import PointCloudConfig
    from mjx_iad.sim.interaction import Engine, EngineConfig
    from mjx_iad.sim.library import LibraryConfig, build_library, to_device
    from mjx_iad.sim.suction import SuctionConfig

    suction = (
        SuctionConfig()
        if args.physics == "A"
        else SuctionConfig(timestep=0.02, move_steps=20, settle_steps=5, weld_solref=(0.2, 1.0))
    )
    if args.iterations is not None:
        suction = dataclasses.replace(suction, iterations=args.iterations)
    cfg = EngineConfig(
        suction=suction,
        camera=CameraConfig(height=args.zbuffer, width=args.zbuffer),
        cloud=PointCloudConfig(num_points=args.cloud),
        other_parts=args.other_parts,
    )
    workdir = Path(args.workdir or tempfile.mkdtemp(prefix="mjx_iad_bench_"))
    t = time.perf_counter()
    folders = procedural_objects(workdir, args.objects, categories=sorted(GENERATORS), seed=1)
    t_objects = time.perf_counter() - t
    t = time.perf_counter()
    lib, meta = build_library(folders, LibraryConfig(num_points=args.points))
    lib = to_device(lib)
    t_library = time.perf_counter() - t
    device = jax.devices()[0]
    card = getattr(device, "device_kind", str(device))
    print(
        f"device: {card} x{jax.device_count()}; {len(folders)} objects from {len(meta.categories)} categories "
        f"(objects {t_objects:.0f} s, library {t_library:.0f} s); P={args.points} N={args.cloud} "
        f"physics {args.physics} ({suction.num_steps} steps of {suction.timestep} s, {suction.iterations} Newton "
        f"iterations), other parts {args.other_parts}",
        flush=True,
    )

    engine = Engine(cfg)
    rows = []
    for pairs in args.batches:
        for k in args.actions_per_state:
            states = pairs // k
            chunk = min(args.chunk, states)
            key = jax.random.PRNGKey(pairs + k)
            sec, first = timed(
                lambda key=key, states=states, k=k, chunk=chunk: engine.generate(key, lib, states, k, chunk),
                args.repeats,
            )
            out = jax.device_get(engine.generate(key, lib, states, k, chunk))
            objs = len(np.unique(out.object))
            cats = len(np.unique(np.asarray(lib.category)[out.object]))
            stats = {
                f: float(np.mean(getattr(out, f))) for f in ("valid", "success", "end_state", "detached")
            }
            stats["static"] = float(np.mean(out.part < 0))
            del out
            observe_fn, simulate_fn, label_fn = (
                chunked(f, states, chunk) for f in stage_functions(engine, lib, k)
            )
            t_obs, _ = timed(lambda f=observe_fn, key=key: f(key), args.repeats)
            t_sim, _ = timed(lambda f=simulate_fn, key=key: f(key), args.repeats)
            t_lab, _ = timed(lambda f=label_fn, key=key: f(key), args.repeats)
            row = {
                "pairs": pairs,
                "K": k,
                "states": states,
                "chunk_states": chunk,
                "seconds": sec,
                "first_call_s": first,
                "pairs_per_s": pairs / sec,
                "states_per_s": states / sec,
                "sample_observe_s": t_obs,
                "simulate_s": t_sim,
                "labels_s": max(t_lab - t_obs, 0.0),
                "objects": objs,
                "categories": cats,
                **stats,
            }
            rows.append(row)
            print(
                f"pairs {pairs:6d} K={k:3d} ({states} states): {row['pairs_per_s']:10.0f} pairs/s "
                f"({sec * 1e3:.1f} ms/call, first call {first:.1f} s); sample+observe {t_obs * 1e3:.1f} ms "
                f"({states / t_obs:.0f} states/s), simulate {t_sim * 1e3:.1f} ms ({pairs / t_sim:.0f} pairs/s), "
                f"labels {row['labels_s'] * 1e3:.1f} ms; "
                + ", ".join(f"{n} {v:.2f}" for n, v in stats.items()),
                flush=True,
            )

    cpu = cpu_baseline(folders, args.cpu_actions, suction) if args.cpu_actions else float("nan")
    print(f"baseline: C MuJoCo reference, one CPU core, simulation only: {cpu:.0f} pairs/s", flush=True)

    date = datetime.date.today().isoformat()
    cmd = "python bench/datagen.py " + " ".join(sys.argv[1:])
    lines = [
        f"\n### Interaction data throughput, {card}, {date}\n",
        f"`{cmd}` — {len(folders)} procedural objects from {len(meta.categories)} categories, P={args.points} "
        f"surface points, N={args.cloud} points per cloud, {args.zbuffer}x{args.zbuffer} z-buffer, physics "
        f"{args.physics} ({suction.num_steps} steps of {suction.timestep} s, {suction.iterations} Newton "
        f"iterations), other parts {args.other_parts}, chunk {args.chunk} states. Stages of the same call: "
        "sample+observe (once per state, K actions chosen), simulate (state sampling + K rollouts), labels.\n",
        "| pairs / call | K | states | pairs/s | valid pairs/s | ms / call | sample+observe ms (states/s) | "
        "simulate ms (pairs/s) | labels ms | x paper (~480/s) | x C MuJoCo 1 core | objects / categories | "
        "valid | success | end state | detached | static |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['pairs']} | {r['K']} | {r['states']} | {r['pairs_per_s']:,.0f} | "
            f"{r['pairs_per_s'] * r['valid']:,.0f} | {r['seconds'] * 1e3:.1f} | "
            f"{r['sample_observe_s'] * 1e3:.1f} ({r['states'] / r['sample_observe_s']:,.0f}) | "
            f"{r['simulate_s'] * 1e3:.1f} ({r['pairs'] / r['simulate_s']:,.0f}) | {r['labels_s'] * 1e3:.1f} | "
            f"{r['pairs_per_s'] / PAPER_PAIRS_PER_S:,.0f} | {r['pairs_per_s'] / cpu:,.0f} | "
            f"{r['objects']} / {r['categories']} | {r['valid']:.3f} | {r['success']:.3f} | "
            f"{r['end_state']:.3f} | {r['detached']:.3f} | {r['static']:.3f} |"
        )
    lines.append(
        f"\nBaseline in the same run: C MuJoCo reference {cpu:,.0f} pairs/s on one CPU core (simulation "
        "only).\n"
    )
    text = "\n".join(lines)
    print(text)
    report = {
        "command": cmd,
        "date": date,
        "device": card,
        "device_count": jax.device_count(),
        "objects": len(folders),
        "categories": len(meta.categories),
        "points": args.points,
        "cloud": args.cloud,
        "zbuffer": args.zbuffer,
        "physics": args.physics,
        "suction": dataclasses.asdict(suction),
        "other_parts": args.other_parts,
        "chunk_states": args.chunk,
        "c_mujoco_pairs_per_s": cpu,
        "rows": rows,
    }
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    if args.append:
        with open(ROOT / "bench" / "RESULTS.md", "a") as f:
            f.write(text)
    if os.environ.get("OUT"):
        name = f"datagen_{args.physics}_P{args.points}_it{suction.iterations}"
        (Path(os.environ["OUT"]) / f"{name}.md").write_text(text)
        (Path(os.environ["OUT"]) / f"{name}.json").write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
