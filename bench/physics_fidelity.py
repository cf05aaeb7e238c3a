"""Physics fidelity of the suction interaction (CPU is fine).

    python bench/physics_fidelity.py [--actions 512] [--c-actions 32] [--fine-factor 4] [--real DIR] [--append]

Over the paper's action distribution (the engine's own sampler: a random movable part, at rest or
uniform in range; a visible point of it; u uniform on the sphere), on the two-link cabinet, one
object of every procedural category and the real PartNet-Mobility samples, this reports per joint
kind: the overshoot past a joint limit during the action as a fraction of the range (p50, p99,
max), the fraction of actions that move the part, the fraction that detach, the cup's peak force
over its bound (the force the engine applies, and the force C's solver realised in the weld's
constraint rows), and MJX (the engine, float32) against C MuJoCo (the full object, float64) on the
final joint values. The timestep-convergence table replays the same C actions with a
``--fine-factor`` times finer step (same weld, limits and duration) and reports the final joint
values' difference in % of the range (unlimited hinges: of 2 pi), the fraction of actions whose
detach decision flips, and the difference among the actions that do not flip. Targets (issue 8):
overshoot p99 <= 2% / max <= 5% of the range, force <= 1.05x the bound, MJX vs C p99 <= 1%, against
the finer step p99 <= 2%. With ``--append`` the tables go to bench/RESULTS.md.
"""

from __future__ import annotations

import argparse
import dataclasses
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


def stats(x, percentiles=(50, 99)) -> str:
    """'p.. / p.. / max' of fractions, in %."""
    x = np.asarray(x, float)
    if len(x) == 0:
        return "-"
    return " / ".join(f"{v * 100:.2f}" for v in [*np.percentile(x, percentiles), x.max()])


def finer(cfg, factor: int):
    """The same action with a ``factor`` times finer step: same weld, limits, distance and duration."""
    return dataclasses.replace(
        cfg,
        timestep=cfg.timestep / factor,
        move_steps=cfg.move_steps * factor,
        settle_steps=cfg.settle_steps * factor,
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--actions", type=int, default=512, help="MJX actions per object (default 512)")
    ap.add_argument(
        "--c-actions", type=int, default=32, help="of those, replayed in C MuJoCo per object (default 32)"
    )
    ap.add_argument(
        "--fine-factor",
        type=int,
        default=4,
        help="timestep convergence: replay the C actions with this many times finer steps (0: skip)",
    )
    ap.add_argument("--real", type=Path, default=DEFAULT_REAL, help="folder of real PartNet-Mobility objects")
    ap.add_argument("--workdir", type=Path, default=None, help="where objects are converted (default: temp)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--soft-limits",
        action="store_true",
        help="measure MuJoCo's soft limits alone (SuctionConfig.project_limits=False)",
    )
    ap.add_argument(
        "--physics",
        choices=["A", "B"],
        default="A",
        help="A: the default SuctionConfig; B: dt 0.02 s, 20+5 steps, weld timeconst 0.2 (as bench/datagen.py)",
    )
    ap.add_argument("--iterations", type=int, default=None, help="Newton iterations (default: the config's)")
    ap.add_argument("--append", action="store_true", help="append the tables to bench/RESULTS.md")
    args = ap.parse_args()

    import jax
    import jax.numpy as jnp

    from mjx_iad.observe.camera import CameraConfig
    from mjx_iad.observe.pointcloud import PointCloudConfig
    from mjx_iad.sim.cpu import CpuSim
    from mjx_iad.sim.interaction import Engine, EngineConfig
    from mjx_iad.sim.library import LibraryConfig, build_library, to_device
    from mjx_iad.sim.suction import SuctionConfig

    suction = SuctionConfig(project_limits=not args.soft_limits)
    if args.physics == "B":
        suction = dataclasses.replace(
            suction, timestep=0.02, move_steps=20, settle_steps=5, weld_solref=(0.2, 1.0)
        )
    if args.iterations is not None:
        suction = dataclasses.replace(suction, iterations=args.iterations)
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="mjx_iad_fidelity_"))
    t0 = time.perf_counter()
    objs = objects(workdir, args.real)
    lib, meta = build_library([o[2] for o in objs], LibraryConfig(num_points=4096))
    lib = to_device(lib)
    cfg = EngineConfig(
        suction=suction,
        static_fraction=0.0,
        camera=CameraConfig(height=64, width=64),
        cloud=PointCloudConfig(num_points=256),
    )
    engine = Engine(cfg)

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
    fine = finer(suction, args.fine_factor) if args.fine_factor > 1 else None

    rows = {}  # (group, kind) -> dict of lists, one entry per action and joint
    obj_idx = np.asarray(obj_idx)
    sims, fine_sims = {}, {}
    t_c = t_fine = 0.0
    for i in range(len(keys)):
        if not valid[i]:
            continue
        o, k = obj_idx[i], part[i]
        group = objs[o][0]
        replay = (i % args.actions) < args.c_actions
        if replay:  # C MuJoCo replay of the first c_actions actions per object (and with the finer step)
            if o not in sims:
                sims[o] = CpuSim(Path(objs[o][2]) / "model.xml", suction)
                if fine is not None:
                    fine_sims[o] = CpuSim(Path(objs[o][2]) / "model.xml", fine)
            sim = sims[o]
            m = sim.model
            body = m.body(meta.part_links[o][k]).id
            joints = list(range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body]))
            slots = list(np.flatnonzero(active_all[o, k]))
            qpos = sim.rest_qpos.copy()
            for j, sl in zip(joints, slots, strict=True):
                qpos[m.jnt_qposadr[j]] = q0[i, sl]
            action = (qpos, body, p[i].astype(np.float64), n[i].astype(np.float64), u[i].astype(np.float64))
            t = time.perf_counter()
            ref = sim.act(*action)
            t_c += time.perf_counter() - t
            if fine is not None:
                t = time.perf_counter()
                ref_fine = fine_sims[o].act(*action)
                t_fine += time.perf_counter() - t
        for s in np.flatnonzero(active_all[o, k]):
            limited = bool(limited_all[o, k, s])
            lo, hi = lo_all[o, k, s], hi_all[o, k, s]
            span = hi - lo if limited else 2 * np.pi
            if span < 1e-5:  # locked joints have no meaningful fraction
                continue
            kind = ("hinge" if kinds[s] == 0 else "slide") + ("" if limited else ", unlimited")
            q = roll.q_trace[i, :, s]
            d = rows.setdefault(
                (group, kind),
                {
                    key: []
                    for key in (
                        "over",
                        "moved",
                        "det",
                        "force",
                        "err",
                        "c_over",
                        "c_force",
                        "fine_err",
                        "flip",
                        "fine_moved",
                    )
                },
            )
            d["over"].append(max(0.0, (lo - q).max(), (q - hi).max()) / span if limited else 0.0)
            d["moved"].append(bool(success[i]))
            d["det"].append(bool(roll.detached[i]))
            d["force"].append(roll.peak_force[i] / suction.max_force)
            if replay:
                qadr = m.jnt_qposadr[joints[slots.index(s)]]
                qc = ref.qpos_trace[:, qadr]
                d["err"].append(abs(qc[-1] - q[-1]) / span)
                d["c_over"].append(max(0.0, (lo - qc).max(), (qc - hi).max()) / span if limited else 0.0)
                d["c_force"].append(ref.weld_force_trace.max() / suction.max_force)
                if fine is not None:
                    d["fine_err"].append(abs(ref_fine.qpos[qadr] - ref.qpos[qadr]) / span)
                    d["flip"].append(ref_fine.detached != ref.detached)
                    d["fine_moved"].append(
                        (
                            abs(ref.qpos[qadr] - qpos[qadr]) / span > 0.01,
                            abs(ref_fine.qpos[qadr] - qpos[qadr]) / span > 0.01,
                        )
                    )
    t_all = time.perf_counter() - t0

    date = datetime.date.today().isoformat()
    cmd = "python bench/physics_fidelity.py " + " ".join(sys.argv[1:])
    lines = [
        f"\n### Physics fidelity, CPU (MJX float32 engine vs C MuJoCo float64), {date}\n",
        f"`{cmd}` — {n_obj} objects ({sum(o[0] == 'procedural' for o in objs)} procedural categories, "
        f"{sum(o[0] == 'PartNet-Mobility' for o in objs)} real), {args.actions} actions each from the engine's "
        f"sampler, {args.c_actions} of them replayed in C. Physics {args.physics}: dt {suction.timestep} s, "
        f"{suction.move_steps}+{suction.settle_steps} steps, weld solref {suction.weld_solref}, "
        f"{suction.iterations} Newton iterations, max force {suction.max_force} N, stretch {suction.stretch} m, "
        f"exact stops {'on' if suction.project_limits else 'OFF (soft limits only)'}. {t_all:.0f} s "
        f"({t_mjx:.0f} s for the MJX part, compile included; C {t_c:.0f} s, finer step {t_fine:.0f} s).\n",
        "| objects | joints | actions | overshoot % of range p50 / p99 / max (MJX) | same in C | moved | "
        "detached | peak force / bound p99 / max (MJX) | C weld rows p99 / max | "
        "MJX vs C final q, % of range p99 / max |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]

    def force(x):
        return f"{np.percentile(x, 99):.3f} / {np.max(x):.3f}" if len(x) else "-"

    for (group, kind), d in sorted(rows.items()):
        lines.append(
            f"| {group} | {kind} | {len(d['over'])} | {stats(d['over'])} | {stats(d['c_over'])} | "
            f"{np.mean(d['moved']):.2f} | {np.mean(d['det']):.2f} | {force(d['force'])} | "
            f"{force(d['c_force'])} | {stats(d['err'], (99,))} |"
        )
    if fine is not None:
        lines += [
            f"\nTimestep convergence (C MuJoCo): final joint values at dt {suction.timestep} s against dt "
            f"{fine.timestep:g} s ({fine.move_steps}+{fine.settle_steps} steps, same weld, limits and duration), "
            "per action and joint, % of the range (unlimited hinges: of 2 pi); a flip is an action that "
            "detaches at one step and not at the other; moved: the joint moved > 1% of its range.\n",
            "| objects | joints | actions | final q vs finer step p50 / p90 / p99 / max | detach flips | "
            "without flips p99 / max | moved (dt / finer) |",
            "|---|---|---|---|---|---|---|",
        ]
        everything = {key: [] for key in ("fine_err", "flip", "fine_moved")}
        for (group, kind), d in sorted(rows.items()):
            for key in everything:
                everything[key] += d[key]
            lines.append(convergence_row(group, kind, d))
        lines.append(convergence_row("**all**", "all", everything))
    text = "\n".join(lines) + "\n"
    print(text)
    if args.append:
        with open(ROOT / "bench" / "RESULTS.md", "a") as fh:
            fh.write(text)
    return 0


def convergence_row(group: str, kind: str, d: dict) -> str:
    err, flip = np.asarray(d["fine_err"], float), np.asarray(d["flip"], bool)
    if len(err) == 0:
        return f"| {group} | {kind} | 0 | - | - | - | - |"
    moved = np.asarray(d["fine_moved"], bool).reshape(-1, 2).mean(axis=0)
    return (
        f"| {group} | {kind} | {len(err)} | {stats(err, (50, 90, 99))} | {flip.mean() * 100:.1f}% | "
        f"{stats(err[~flip], (99,))} | {moved[0]:.2f} / {moved[1]:.2f} |"
    )


if __name__ == "__main__":
    sys.exit(main())
