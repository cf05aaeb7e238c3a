"""CPU evaluation: execute actions on objects in C MuJoCo and score them.

Today: the random-interaction policy (the paper's baseline B action sampler: a random movable part,
a visible point of it, a direction uniform on the sphere) executed by the C MuJoCo reference, with
the paper's action success rate (ASR: the contact point moves more than 0.01 m or the part's primary
joint more than half its range; one definition with the MJX labels, :mod:`mjx_iad.sim.outcome`).
The interactive anomaly-detection loop builds on this module.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class RandomPolicyConfig:
    actions: int = 64  # actions per object
    seed: int = 0
    points: int = 4096  # surface samples per object (action points are drawn among the visible ones)


def random_policy(folders: list[str], cfg: RandomPolicyConfig = RandomPolicyConfig(), log=print) -> dict:
    """ASR and detachment rate of random actions per object and category, executed in C MuJoCo."""
    import jax

    from mjx_iad.observe.camera import CameraConfig
    from mjx_iad.observe.pointcloud import PointCloudConfig
    from mjx_iad.sim.cpu import CpuSim
    from mjx_iad.sim.interaction import Engine, EngineConfig
    from mjx_iad.sim.library import LibraryConfig, build_library, to_device

    lib, meta = build_library(folders, LibraryConfig(num_points=cfg.points, seed=cfg.seed))
    lib = to_device(lib)
    engine = Engine(
        EngineConfig(
            camera=CameraConfig(height=64, width=64),
            cloud=PointCloudConfig(num_points=256),
            static_fraction=0.0,
        )
    )

    def sample(key, obj):
        sub = jax.tree_util.tree_map(lambda x: x[obj][None], lib)
        ks = jax.random.split(key, 3)
        st = engine.sample_setup(ks[0], sub)
        _, visible = engine.observe(ks[1], sub, st)
        p, n, u, valid = engine.choose_action(ks[2], sub, st, visible)
        return st.part, st.q0, p, n, u, valid

    n_obj = len(folders)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), n_obj * cfg.actions)
    objs = np.repeat(np.arange(n_obj), cfg.actions)
    part, q0, p, n, u, valid = jax.device_get(jax.jit(jax.vmap(sample))(keys, objs))
    active = np.asarray(lib.parts.active)
    primary = np.asarray(lib.parts.primary)
    per_object = {}
    for o, folder in enumerate(folders):
        sim = CpuSim(Path(folder) / "model.xml", engine.cfg.suction)
        m = sim.model
        ok = moved = detached = 0
        for i in np.flatnonzero((objs == o) & valid):
            k = part[i]
            body = m.body(meta.part_links[o][k]).id
            joints = range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body])
            slots = list(np.flatnonzero(active[o, k]))
            qpos = sim.rest_qpos.copy()
            for j, s in zip(joints, slots, strict=True):
                qpos[m.jnt_qposadr[j]] = q0[i, s]
            out = sim.act(qpos, body, p[i].astype(float), n[i].astype(float), u[i].astype(float))
            primary_joint = joints[slots.index(primary[o, k])]
            _, success, _ = action_outcome(
                sim, body, primary_joint, qpos, out.qpos, p[i].astype(float), engine.cfg.outcome
            )
            moved += bool(success)
            detached += out.detached
            ok += 1
        name = meta.names[o]
        per_object[name] = {
            "category": meta.categories[int(lib.category[o])],
            "actions": ok,
            "asr": moved / max(ok, 1),
            "detached": detached / max(ok, 1),
        }
        log(
            f"{name:40s} {per_object[name]['category']:18s} actions {ok:4d}  ASR {per_object[name]['asr']:.3f}  "
            f"detached {per_object[name]['detached']:.3f}"
        )
    per_category = {}
    for row in per_object.values():
        c = per_category.setdefault(row["category"], {"actions": 0, "moved": 0.0})
        c["actions"] += row["actions"]
        c["moved"] += row["asr"] * row["actions"]
    for c in per_category.values():
        c["asr"] = c.pop("moved") / max(c["actions"], 1)
    total = sum(r["actions"] for r in per_object.values())
    asr = sum(r["asr"] * r["actions"] for r in per_object.values()) / max(total, 1)
    return {
        "policy": "random",
        "config": cfg.__dict__,
        "asr": asr,
        "actions": total,
        "per_category": per_category,
        "per_object": per_object,
    }


def action_outcome(
    sim, body: int, primary_joint: int, qpos0: np.ndarray, qpos1: np.ndarray, p: np.ndarray, cfg=None
) -> tuple[float, bool, bool]:
    """(displacement m, success, end_state) of a C MuJoCo action on ``body`` from ``qpos0`` to ``qpos1``.

    The definition of the MJX labels (:mod:`mjx_iad.sim.outcome`): ``p`` the contact point (world) at
    the start, ``primary_joint`` the C joint of the part's primary template slot; ``cfg`` an
    :class:`~mjx_iad.sim.outcome.OutcomeConfig` (default thresholds if None).
    """
    from mjx_iad.sim import outcome

    cfg = cfg or outcome.OutcomeConfig()
    m = sim.model
    x0, r0 = sim.body_pose(qpos0, body)
    x1, r1 = sim.body_pose(qpos1, body)
    adr = m.jnt_qposadr[primary_joint]
    lo, hi = m.jnt_range[primary_joint]
    disp, success, end = outcome.outcome(
        p, x0, r0, x1, r1, qpos0[adr], qpos1[adr], lo, hi, bool(m.jnt_limited[primary_joint]), cfg, xp=np
    )
    return float(disp), bool(success), bool(end)


def plot_asr(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cats = sorted(report["per_category"])
    fig, ax = plt.subplots(figsize=(max(4, 0.5 * len(cats) + 2), 3.5))
    ax.bar(cats, [report["per_category"][c]["asr"] for c in cats], color="tab:blue")
    ax.set_ylabel("action success rate")
    ax.set_ylim(0, 1)
    ax.set_title(f"random actions, C MuJoCo: ASR {report['asr']:.3f} over {report['actions']} actions")
    plt.setp(ax.get_xticklabels(), rotation=45, ha="right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def save(report: dict, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "evaluation.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
    plot_asr(report, out / "asr.png")
