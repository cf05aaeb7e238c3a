"""Throughput of the interaction engine: action-motion pairs per second, observations and labels included.

    python bench/datagen.py [--objects 128] [--batches 1024 8192 65536] [--physics A|B] [--append]

Builds a library of mixed procedural objects (all registered categories, cycled), then times
``Engine.generate`` for each batch size B (warm-up call excluded; median of ``--repeats``), and
breaks one batch down into its stages (sampling + observation, simulation, the whole). The
baseline measured in the same run is the C MuJoCo reference (``mjx_iad.sim.cpu``) on one CPU core
(simulation only, no observation); the paper's PyBullet pipeline ran about 500 pairs/s
(145M pairs in 3-4 days on 64 cores). With ``--append`` the table goes to bench/RESULTS.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PAPER_PAIRS_PER_S = 145e6 / (3.5 * 86400)  # ~480 pairs/s


def timed(fn, repeats: int) -> float:
    import jax

    jax.block_until_ready(fn())  # warm-up (compile)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return statistics.median(times)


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
        sim.act(sim.rest_qpos, body, x + rng.normal(size=3) * 0.05, np.array([-1.0, 0, 0]), u / np.linalg.norm(u))
    return actions / (time.perf_counter() - t)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", type=int, default=128, help="procedural objects in the library (default 128)")
    ap.add_argument("--points", type=int, default=16384, help="surface samples per object (default 16384)")
    ap.add_argument("--cloud", type=int, default=4096, help="points per observed cloud N (default 4096)")
    ap.add_argument("--batches", type=int, nargs="+", default=[1024, 8192, 65536], help="batch sizes B to time")
    ap.add_argument("--chunk", type=int, default=8192, help="envs vmapped at once inside a batch (memory bound)")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per batch size (median reported)")
    ap.add_argument("--physics", choices=["A", "B"], default="A",
                    help="A: dt 0.01, 40+10 steps (default); B: dt 0.02, 20+5 steps, weld timeconst 0.2")
    ap.add_argument("--zbuffer", type=int, default=128, help="z-buffer resolution (pixels per side)")
    ap.add_argument("--iterations", type=int, default=None, help="Newton iterations (default: SuctionConfig's)")
    ap.add_argument("--cpu-actions", type=int, default=200, help="actions for the C MuJoCo baseline (0: skip)")
    ap.add_argument("--workdir", default=None, help="where objects are generated (default: a temp dir)")
    ap.add_argument("--append", action="store_true", help="append the table to bench/RESULTS.md")
    args = ap.parse_args()

    import jax

    from mjx_iad.datagen import procedural_objects
    from mjx_iad.objects.registry import GENERATORS
    from mjx_iad.observe.camera import CameraConfig
    from mjx_iad.observe.pointcloud import PointCloudConfig
    from mjx_iad.sim.interaction import Engine, EngineConfig
    from mjx_iad.sim.library import LibraryConfig, build_library, to_device
    from mjx_iad.sim.suction import SuctionConfig

    suction = SuctionConfig() if args.physics == "A" else SuctionConfig(
        timestep=0.02, move_steps=20, settle_steps=5, weld_solref=(0.2, 1.0))
    if args.iterations is not None:
        suction = dataclasses.replace(suction, iterations=args.iterations)
    cfg = EngineConfig(suction=suction, camera=CameraConfig(height=args.zbuffer, width=args.zbuffer),
                       cloud=PointCloudConfig(num_points=args.cloud))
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
    print(f"device: {card} x{jax.device_count()}; {len(folders)} objects from {len(meta.categories)} categories "
          f"(objects {t_objects:.0f} s, library {t_library:.0f} s); P={args.points} N={args.cloud} "
          f"physics {args.physics} ({suction.num_steps} steps of {suction.timestep} s, {suction.iterations} Newton "
          f"iterations)", flush=True)

    engine = Engine(cfg)
    rows = []
    for b in args.batches:
        chunk = min(args.chunk, b)
        key = jax.random.PRNGKey(b)
        t_compile = time.perf_counter()
        out = engine.generate(key, lib, b, chunk)
        jax.block_until_ready(out)
        t_compile = time.perf_counter() - t_compile
        sec = timed(lambda b=b, chunk=chunk, key=key: engine.generate(key, lib, b, chunk), args.repeats)
        objs = len(np.unique(np.asarray(out.object)))
        cats = len(np.unique(np.asarray(lib.category)[np.asarray(out.object)]))
        stats = {k: float(np.asarray(getattr(out, k)).mean()) for k in ("valid", "success", "end_state", "detached")}
        rows.append((b, b / sec, sec, t_compile, objs, cats, stats))
        print(f"B={b:6d}: {b / sec:10.0f} pairs/s ({sec * 1e3:.1f} ms/batch, first call {t_compile:.1f} s), "
              f"{objs} objects / {cats} categories in the batch, " + ", ".join(f"{k} {v:.2f}" for k, v in stats.items()),
              flush=True)
        del out

    # Stage breakdown on the middle batch size.
    b = args.batches[len(args.batches) // 2]
    chunk = min(args.chunk, b)
    keys = jax.random.split(jax.random.PRNGKey(7), b).reshape(b // chunk, chunk, 2)

    def staged(fn):
        return jax.jit(lambda k: jax.lax.map(lambda kk: jax.vmap(fn, in_axes=(0, None))(kk, lib), k))

    def observe_only(k, lib):
        ks = jax.random.split(k, 3)
        st = engine.sample_setup(ks[0], lib)
        cloud, visible = engine.observe(ks[1], lib, st)
        return cloud, engine.choose_action(ks[2], lib, st, visible)

    def simulate_only(k, lib):
        ks = jax.random.split(k, 3)
        st = engine.sample_setup(ks[0], lib)
        idx = jax.random.randint(ks[1], (), 0, st.points.shape[0])  # any pool point: no observation
        u = jax.random.normal(ks[2], (3,))
        return engine.simulate(st, st.points[idx], st.normals[idx], u / jax.numpy.linalg.norm(u), ~st.static).q

    obs_fn, sim_fn = staged(observe_only), staged(simulate_only)
    t_obs = timed(lambda: obs_fn(keys), args.repeats)
    t_sim = timed(lambda: sim_fn(keys), args.repeats)
    t_all = next(r[2] for r in rows if r[0] == b)
    print(f"stages at B={b}: sample+observe {b / t_obs:.0f} pairs/s ({t_obs * 1e3:.1f} ms), "
          f"sample+simulate {b / t_sim:.0f} pairs/s ({t_sim * 1e3:.1f} ms), all {b / t_all:.0f} pairs/s "
          f"({t_all * 1e3:.1f} ms)", flush=True)

    cpu = cpu_baseline(folders, args.cpu_actions, suction) if args.cpu_actions else float("nan")
    print(f"baseline: C MuJoCo reference, one CPU core, simulation only: {cpu:.0f} pairs/s", flush=True)

    date = datetime.date.today().isoformat()
    cmd = "python bench/datagen.py " + " ".join(sys.argv[1:])
    lines = [f"\n### Interaction data throughput, {card}, {date}\n",
             f"`{cmd}` — {len(folders)} procedural objects from {len(meta.categories)} categories, P={args.points} "
             f"surface points, N={args.cloud} points per cloud, {args.zbuffer}x{args.zbuffer} z-buffer, physics "
             f"{args.physics} ({suction.num_steps} steps of {suction.timestep} s, {suction.iterations} Newton iterations), "
             f"chunk {args.chunk}.\n",
             "| B | pairs/s | valid pairs/s | ms / batch | x paper (~480/s) | x C MuJoCo 1 core | "
             "objects / categories in batch | valid | success | end state | detached |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for b, rate, sec, _, objs, cats, st in rows:
        lines.append(f"| {b} | {rate:,.0f} | {rate * st['valid']:,.0f} | {sec * 1e3:.1f} | "
                     f"{rate / PAPER_PAIRS_PER_S:,.0f} | {rate / cpu:,.0f} | "
                     f"{objs} / {cats} | {st['valid']:.3f} | {st['success']:.3f} | {st['end_state']:.3f} | "
                     f"{st['detached']:.3f} |")
    b = args.batches[len(args.batches) // 2]
    lines.append(f"\nStages at B={b}: sample+observe {b / t_obs:,.0f} pairs/s, sample+simulate {b / t_sim:,.0f} "
                 f"pairs/s, everything {b / t_all:,.0f} pairs/s. Baseline in the same run: C MuJoCo reference "
                 f"{cpu:,.0f} pairs/s on one CPU core (simulation only).\n")
    text = "\n".join(lines)
    print(text)
    if args.append:
        with open(ROOT / "bench" / "RESULTS.md", "a") as f:
            f.write(text)
    if os.environ.get("OUT"):
        name = f"datagen_{args.physics}_P{args.points}_it{suction.iterations}.md"
        (Path(os.environ["OUT"]) / name).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
