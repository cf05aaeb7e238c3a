"""On-device interaction data for the motion prior, on the embedded default object set.

The embedded default is the procedural PartNet-Mobility-style library (:mod:`mjx_iad.objects`):
objects of the paper's 11 training categories, generated, converted to MJCF, packed into an
:class:`~mjx_iad.sim.library.ObjectLibrary` and fed to the batched MJX engine, which returns
action-motion pairs with point clouds and labels (:class:`~mjx_iad.sim.interaction.Interaction`):
``batch`` observed states per call, ``actions_per_state`` pairs on each (per-action fields (B, K)).
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mjx_iad.objects.registry import GENERATORS, TRAIN_CATEGORIES
from mjx_iad.workers import exit_with_parent


def _make_object(job: tuple[str, int, str]) -> str:
    category, seed, root = job
    from converters.urdf2mjcf import convert
    from mjx_iad.objects.registry import generate

    out = Path(root) / "mjcf" / f"{category}_{seed:05d}"
    if not (out / "model.xml").is_file():  # cached: objects are deterministic in (category, seed)
        src = generate(category, seed).write(Path(root) / "urdf" / f"{category}_{seed:05d}")
        convert(src, out)
    return str(out)


def procedural_objects(
    root: str | Path, count: int, categories=TRAIN_CATEGORIES, seed: int = 0, workers: int | None = None
) -> list[str]:
    """Generate and convert ``count`` objects cycling over ``categories``; returns MJCF folders (cached)."""
    cats = [c for c in categories if c in GENERATORS]
    jobs = [(cats[i % len(cats)], seed * 100000 + i // len(cats), str(root)) for i in range(count)]
    workers = workers or max(1, min(len(jobs), (os.cpu_count() or 2) - 1))
    if workers == 1:
        return [_make_object(j) for j in jobs]
    with ProcessPoolExecutor(workers, initializer=exit_with_parent) as pool:
        return list(pool.map(_make_object, jobs))


@dataclass(frozen=True)
class DatagenConfig:
    out: str = "runs/datagen"  # objects cache, sample batch and figure go here
    objects: int = 22  # procedural training objects (2 per training category)
    points: int = 8192  # surface samples per object
    cloud: int = 4096  # points per observed cloud (paper-style N)
    batch: int = 256  # observed states per device call (pairs per call: batch x actions_per_state)
    actions_per_state: int = 1  # K actions on every observed state (one observation serves K pairs)
    batches: int = 4
    seed: int = 0
    chunk: int | None = None  # vmap at most this many states at once (device memory)
    categories: tuple[str, ...] = field(default=TRAIN_CATEGORIES)


def run(cfg: DatagenConfig, log=print) -> dict:
    """Build the library, generate ``batches`` x ``batch`` pairs, save stats, one batch and a figure."""
    import jax

    from mjx_iad.observe.pointcloud import PointCloudConfig
    from mjx_iad.sim.interaction import Engine, EngineConfig
    from mjx_iad.sim.library import LibraryConfig, build_library, to_device

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    folders = procedural_objects(out / "objects", cfg.objects, cfg.categories, cfg.seed)
    lib, meta = build_library(folders, LibraryConfig(num_points=cfg.points, seed=cfg.seed))
    lib = to_device(lib)
    log(
        f"library: {len(folders)} objects, {len(meta.categories)} categories, built in {time.perf_counter() - t:.0f} s "
        f"on {jax.devices()[0].platform}"
    )
    engine = Engine(EngineConfig(cloud=PointCloudConfig(num_points=cfg.cloud)))
    key = jax.random.PRNGKey(cfg.seed)
    pairs = cfg.batch * cfg.actions_per_state
    totals: dict[str, float] = {}
    rates = []
    batch = None
    for i in range(cfg.batches):
        key, sub = jax.random.split(key)
        t = time.perf_counter()
        batch = jax.block_until_ready(engine.generate(sub, lib, cfg.batch, cfg.actions_per_state, cfg.chunk))
        dt = time.perf_counter() - t
        if i > 0:  # the first call compiles
            rates.append(pairs / dt)
        stats = pair_stats(jax.device_get(batch))
        for k, v in stats.items():
            totals[k] = totals.get(k, 0.0) + float(v) / cfg.batches
        log(
            f"batch {i + 1}/{cfg.batches}: {cfg.batch} states x {cfg.actions_per_state} actions in {dt:.2f} s"
            + (" (compile)" if i == 0 else "")
            + ", "
            + ", ".join(f"{k} {v:.3f}" for k, v in stats.items())
        )
    b = jax.device_get(batch)
    np.savez_compressed(out / "sample_batch.npz", **{k: np.asarray(v) for k, v in _flat(b).items()})
    report = {
        "config": asdict(cfg),
        "objects": meta.names,
        "categories": meta.categories,
        "stats": totals,
        "pairs_per_s": float(np.median(rates)) if rates else None,
        "platform": jax.devices()[0].platform,
    }
    (out / "datagen.json").write_text(json.dumps(report, indent=1, default=str) + "\n")
    plot_interactions(b, meta, out / "interactions.png")
    log(f"wrote {out / 'datagen.json'}, {out / 'sample_batch.npz'}, {out / 'interactions.png'}")
    return report


def pair_stats(b) -> dict[str, float]:
    """Shares over the (B, K) pairs of a host batch (success, end state, detached and displacement among
    the valid pairs)."""
    valid = np.asarray(b.valid)
    return {
        "valid": valid.mean(),
        "success": b.success[valid].mean(),
        "end_state": b.end_state[valid].mean(),
        "detached": b.detached[valid].mean(),
        "static": (b.part < 0).mean(),
        "mean displacement m": b.displacement[valid].mean(),
    }


def _flat(tree, prefix="") -> dict:
    import dataclasses

    out = {}
    for f in dataclasses.fields(tree):
        v = getattr(tree, f.name)
        if dataclasses.is_dataclass(v):
            out.update(_flat(v, prefix + f.name + "."))
        else:
            out[prefix + f.name] = v
    return out


def plot_interactions(b, meta, path: Path, count: int = 6) -> None:
    """A few sampled pairs (state b, action k): the state's cloud (grey), points moving with p (orange),
    p and u (arrow), p after T (blue). Successful actions of different states first."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    good = b.valid & (b.part >= 0) & b.success  # (B, K)
    pairs = [(i, int(np.flatnonzero(good[i])[0])) for i in np.flatnonzero(good.any(axis=1))][:count]
    pairs = pairs or [(i, 0) for i in range(min(count, len(b.object)))]
    fig = plt.figure(figsize=(4 * len(pairs), 4.2))
    for j, (i, k) in enumerate(pairs):
        ax = fig.add_subplot(1, len(pairs), j + 1, projection="3d")
        xyz = b.cloud.xyz[i]
        m = b.mask[i, k]
        ax.scatter(xyz[~m, 0], xyz[~m, 2], -xyz[~m, 1], s=0.5, c="0.6")
        ax.scatter(xyz[m, 0], xyz[m, 2], -xyz[m, 1], s=0.8, c="tab:orange")
        p, u, t = b.position[i, k], b.direction[i, k], b.motion[i, k]
        q = t[:3, :3] @ p + t[:3, 3]
        ax.quiver(p[0], p[2], -p[1], u[0] * 0.3, u[2] * 0.3, -u[1] * 0.3, color="tab:red")
        ax.scatter([q[0]], [q[2]], [-q[1]], c="tab:blue", s=20)
        name = meta.names[b.object[i]]
        link = meta.part_links[b.object[i]][b.part[i, k]] if b.part[i, k] >= 0 else "static"
        ax.set_title(
            f"{name} / {link} (action {k})\nmoved {b.displacement[i, k]:.3f} m"
            + (" (end)" if b.end_state[i, k] else ""),
            fontsize=8,
        )
        ax.view_init(elev=5, azim=-80)  # roughly through the camera (the plot's y axis is depth)
        ax.set_axis_off()
    fig.suptitle("camera frame; orange: points moving with p; red: action u at p; blue: p after the motion T")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
