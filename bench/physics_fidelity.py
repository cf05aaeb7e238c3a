"""Physics fidelity of the suction interaction (CPU is fine).

    python bench/physics_fidelity.py [--actions 512] [--c-actions 32] [--real DIR] [--append]

Over the paper's action distribution (the engine's own sampler: a random movable part, at rest or
uniform in range; a visible point of it; u uniform on the sphere), on the two-link cabinet, one
object of every procedural category and the real PartNet-Mobility samples, this reports per joint
kind: the overshoot past a joint limit during the action as a fraction of the range (p50, p99,
max), the fraction of actions that move the part, the fraction that detach, the cup's peak force
over its bound, and MJX (the engine, float32) against C MuJoCo (the full object, float64) on the
final joint values. With ``--append`` the tables go to bench/RESULTS.md.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DEFAULT_REAL = ROOT.parent / "shared" / "data" / "partnet_mobility"


def objects(workdir: Path, real: Path | None) -> list[tuple[str, str, str]]:
    """(group, name, converted folder) for the two-link cabinet, each procedural category, each real object."""
    from converters.urdf2mjcf import convert
    from mjx_iad.objects.registry import GENERATORS, generate

    out = []
    convert(ROOT / "assets" / "two_link_cabinet", workdir / "two_link_cabinet")
    out.append(("two-link cabinet", "two_link_cabinet", str(workdir / "two_link_cabinet")))
    for c in sorted(GENERATORS):
        src = generate(c, 0).write(workdir / "urdf" / c)
        convert(src, workdir / c)
        out.append(("procedural", c, str(workdir / c)))
    if real is not None and real.is_dir():
        for f in sorted(p for p in real.iterdir() if (p / "mobility.urdf").is_file()):
            convert(f, workdir / f"real_{f.name}")
            out.append(("PartNet-Mobility", f.name, str(workdir / f"real_{f.name}")))
    return out


def stats(x: np.ndarray) -> str:
    if len(x) == 0:
        return "-"
    return f"{np.percentile(x, 50) * 100:.2f} / {np.percentile(x, 99) * 100:.2f} / {x.max() * 100:.2f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--actions", type=int, default=512, help="MJX actions per object (default 512)")
    ap.add_argument("--c-actions", type=int, default=32, help="of those, replayed in C MuJoCo per object (default 32)")
    ap.add_argument("--real", type=Path, default=DEFAULT_REAL, help="folder of real PartNet-Mobility objects")
    ap.add_argument("--workdir", type=Path, default=None, help="where objects are converted (default: temp)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--soft-limits", action="store_true",
                    help="measure MuJoCo's soft limits alone (SuctionConfig.project_limits=False)")
    ap.add_argument("--append", action="store_true", help="append the tables to bench/RESULTS.md")
    args = ap.parse_args()

    import jax
    import jax.numpy as jnp

    from mjx_iad.observe.camera import CameraConfig
    from mjx_iad.observe.pointcloud import PointCloudConfig
    from mjx_iad.sim.cpu import CpuSim
    from mjx_iad.sim.interaction import Engine, EngineConfig
    from mjx_iad.sim.library import LibraryConfig, build_library, to_device

    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="mjx_iad_fidelity_"))
    t0 = time.perf_counter()
    objs = objects(workdir, args.real)
    lib, meta = build_library([o[2] for o in objs], LibraryConfig(num_points=4096))
    lib = to_device(lib)
    from mjx_iad.sim.suction import SuctionConfig

    cfg = EngineConfig(suction=SuctionConfig(project_limits=not args.soft_limits), static_fraction=0.0,
                       camera=CameraConfig(height=64, width=64), cloud=PointCloudConfig(num_points=256))
    engine = Engine(cfg)
    suction = cfg.suction

    def one(key, obj):
        sub = jax.tree_util.tree_map(lambda x: x[obj][None], lib)  # every object gets the same count
        ks = jax.random.split(key, 3)
        st = engine.sample_setup(ks[0], sub)
        cloud, visible = engine.observe(ks[1], sub, st)
        p, n, u, valid = engine.choose_action(ks[2], sub, st, visible)
        r = engine.simulate(st, p, n, u, valid)
        return st.part, st.q0, p, n, u, valid, r, engine.label(sub, st, cloud, p, n, u, valid, r).success

    run = jax.jit(jax.vmap(one))
    n_obj = len(objs)
    keys = jax.random.split(jax.random.PRNGKey(args.seed), n_obj * args.actions)
    obj_idx = jnp.repeat(jnp.arange(n_obj), args.actions)
    part, q0, p, n, u, valid, roll, success = jax.device_get(run(keys, obj_idx))
    t_mjx = time.perf_counter() - t0
    lo_all, hi_all = np.asarray(lib.slot_range[..., 0]), np.asarray(lib.slot_range[..., 1])
    limited_all, active_all = np.asarray(lib.slot_limited), np.asarray(lib.slot_active)
    kinds = np.asarray(engine.kinds)

    rows = {}  # (group, kind) -> dict of lists
    obj_idx = np.asarray(obj_idx)
    sims = {}
    for i in range(len(keys)):
        if not valid[i]:
            continue
        o, k = obj_idx[i], part[i]
        group = objs[o][0]
        for s in np.flatnonzero(active_all[o, k] & limited_all[o, k]):
            kind = "hinge" if kinds[s] == 0 else "slide"
            lo, hi = lo_all[o, k, s], hi_all[o, k, s]
            span = max(hi - lo, 1e-9)
            if span < 1e-5:  # locked joints have no meaningful fraction
                continue
            q = roll.q_trace[i, :, s]
            d = rows.setdefault((group, kind), {"over": [], "moved": [], "det": [], "force": [], "err": [],
                                                "c_over": [], "n": 0})
            d["over"].append(max(0.0, (lo - q).max(), (q - hi).max()) / span)
            d["moved"].append(bool(success[i]))
            d["det"].append(bool(roll.detached[i]))
            d["force"].append(roll.peak_force[i] / suction.max_force)
            d["n"] += 1
            # C MuJoCo replay of the first c_actions actions per object.
            if (i % args.actions) < args.c_actions:
                if o not in sims:
                    sims[o] = CpuSim(Path(objs[o][2]) / "model.xml", suction)
                sim = sims[o]
                m = sim.model
                body = m.body(meta.part_links[o][k]).id
                joints = list(range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body]))
                slots = np.flatnonzero(active_all[o, k])
                qpos = sim.rest_qpos.copy()
                for j, sl in zip(joints, slots, strict=True):
                    qpos[m.jnt_qposadr[j]] = q0[i, sl]
                ref = sim.act(qpos, body, p[i].astype(np.float64), n[i].astype(np.float64), u[i].astype(np.float64))
                j = joints[list(slots).index(s)]
                qc = ref.qpos_trace[:, m.jnt_qposadr[j]]
                d["err"].append(abs(qc[-1] - q[-1]) / span)
                d["c_over"].append(max(0.0, (lo - qc).max(), (qc - hi).max()) / span)
    t_all = time.perf_counter() - t0

    date = datetime.date.today().isoformat()
    cmd = "python bench/physics_fidelity.py " + " ".join(sys.argv[1:])
    lines = [f"\n### Physics fidelity, CPU (MJX float32 engine vs C MuJoCo float64), {date}\n",
             f"`{cmd}` — {n_obj} objects ({sum(o[0] == 'procedural' for o in objs)} procedural categories, "
             f"{sum(o[0] == 'PartNet-Mobility' for o in objs)} real), {args.actions} actions each from the engine's "
             f"sampler, {args.c_actions} of them replayed in C. Physics: dt {suction.timestep} s, "
             f"{suction.move_steps}+{suction.settle_steps} steps, max force {suction.max_force} N, stretch "
             f"{suction.stretch} m, exact stops {'on' if suction.project_limits else 'OFF (soft limits only)'}. {t_all:.0f} s ({t_mjx:.0f} s for the MJX part, compile included).\n",
             "| objects | joints | actions | overshoot % of range p50 / p99 / max (MJX) | same in C | moved | "
             "detached | peak force / bound p99 / max | MJX vs C final q, % of range p99 / max |",
             "|---|---|---|---|---|---|---|---|---|"]
    for (group, kind), d in sorted(rows.items()):
        f = np.array(d["force"])
        err = np.array(d["err"])
        lines.append(f"| {group} | {kind} | {d['n']} | {stats(np.array(d['over']))} | {stats(np.array(d['c_over']))} | "
                     f"{np.mean(d['moved']):.2f} | {np.mean(d['det']):.2f} | {np.percentile(f, 99):.3f} / {f.max():.3f} | "
                     f"{np.percentile(err, 99) * 100:.3f} / {err.max() * 100:.3f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.append:
        with open(ROOT / "bench" / "RESULTS.md", "a") as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
