"""Suction physics fidelity: parts stay within their limits, the cup's force is bounded, MJX agrees with C."""

from __future__ import annotations

import dataclasses
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from converters.urdf2mjcf import convert
from mjx_iad.objects.storage import TWO_LINK
from mjx_iad.sim.cpu import CpuSim
from mjx_iad.sim.interaction import Engine, EngineConfig
from mjx_iad.sim.library import LibraryConfig, build_library, to_device
from mjx_iad.sim.suction import SuctionConfig
from tests.conftest import TWO_LINK as TWO_LINK_DIR

FRONT = -TWO_LINK["depth"] / 2
HINGE_X, HINGE_Y = FRONT - TWO_LINK["wall"], -TWO_LINK["width"] / 2
WIDTH = TWO_LINK["width"]


def limit_actions(sim: CpuSim, rng: np.random.Generator, per_case: int = 3):
    """Actions that drive the drawer and the door into both limits, at lever arms from 2 cm to the width.

    Returns (body, joint, qpos0, p, n, u) tuples. Directions are the part's own motion direction at the
    contact (towards the limit), perturbed by up to ~35 degrees.
    """
    m = sim.model
    out = []
    for link in ("link_0", "link_1"):
        body = m.body(link).id
        jnt = m.body_jntadr[body]
        lo, hi = m.jnt_range[jnt]
        for lever in np.linspace(0.02, WIDTH - 0.01, 6):
            for start, sign in ((lo, -1.0), (lo + 0.1 * (hi - lo), -1.0), (hi - 0.1 * (hi - lo), 1.0), (hi, 1.0)):
                qpos = sim.rest_qpos.copy()
                qpos[m.jnt_qposadr[jnt]] = start
                x, r = sim.body_pose(qpos, body)
                rx, rr = sim.body_pose(sim.rest_qpos, body)
                if link == "link_0":  # a point on the drawer front, `lever` from its left edge
                    local = rr.T @ (np.array([FRONT, -WIDTH / 2 + 0.02 + lever * 0.95, 0.3]) - rx)
                    motion = np.array([-1.0, 0, 0])  # opening direction of the drawer
                else:  # a point on the door face, `lever` from the hinge
                    local = rr.T @ (np.array([HINGE_X, HINGE_Y + lever, -0.2]) - rx)
                    motion = r @ np.array([-1.0, 0, 0])  # the door face's opening direction now
                p = x + r @ local
                n = r @ np.array([-1.0, 0, 0])
                for _ in range(per_case):
                    u = sign * motion + rng.normal(size=3) * 0.35
                    out.append((body, jnt, qpos, p, n, u / np.linalg.norm(u)))
    return out


def overshoot(sim: CpuSim, jnt: int, trace: np.ndarray) -> float:
    lo, hi = sim.model.jnt_range[jnt]
    q = trace[:, sim.model.jnt_qposadr[jnt]]
    return max(0.0, (lo - q).max(), (q - hi).max()) / (hi - lo)


@pytest.fixture(scope="module")
def sim(two_link_model):
    return CpuSim(two_link_model)


@pytest.fixture(scope="module")
def actions(sim):
    return limit_actions(sim, np.random.default_rng(0))


def _check_overshoot(sim, actions):
    over = np.array([overshoot(sim, j, sim.act(q, b, p, n, u).qpos_trace) for b, j, q, p, n, u in actions])
    return np.percentile(over, 99), over.max()


def test_parts_stay_within_their_limits(sim, actions):
    p99, worst = _check_overshoot(sim, actions)
    assert p99 <= 0.02 and worst <= 0.05, (p99, worst)


def test_solver_limits_alone_hold_drawer_and_door(two_link_model, actions):
    """Without the exact stop projection, the tuned soft limits already meet the targets on these parts."""
    soft = CpuSim(two_link_model, dataclasses.replace(SuctionConfig(), project_limits=False))
    p99, worst = _check_overshoot(soft, actions)
    assert p99 <= 0.02 and worst <= 0.05, (p99, worst)


def test_force_is_bounded(sim, actions):
    peaks = np.array([sim.act(q, b, p, n, u).peak_force for b, _, q, p, n, u in actions])
    assert peaks.max() <= sim.cfg.max_force * 1.002, peaks.max()
    assert peaks.max() >= 0.9 * sim.cfg.max_force  # limit pulls do saturate the cup


@pytest.fixture(scope="module")
def jammed_model(tmp_path_factory):
    """The two-link cabinet with both joints locked at 0 (lower == upper in the URDF)."""
    src = tmp_path_factory.mktemp("jammed") / "cabinet"
    shutil.copytree(TWO_LINK_DIR, src)
    urdf = src / "mobility.urdf"
    urdf.write_text(urdf.read_text().replace('upper="0.35"', 'upper="0"').replace('upper="1.5707963267948966"',
                                                                                   'upper="0"'))
    out = src.parent / "mjcf"
    convert(src, out)
    return out / "model.xml"


def test_jammed_part_does_not_move_and_force_stays_under_the_bound(jammed_model):
    sim = CpuSim(jammed_model)
    rng = np.random.default_rng(1)
    m = sim.model
    for link in ("link_0", "link_1"):
        body = m.body(link).id
        x, r = sim.body_pose(sim.rest_qpos, body)
        for _ in range(12):
            p = x + r @ np.array([0.0, rng.uniform(0.02, 0.6), rng.uniform(-0.1, 0.1)])
            u = rng.normal(size=3)
            out = sim.act(sim.rest_qpos.copy(), body, p, np.array([-1.0, 0, 0]), u / np.linalg.norm(u))
            assert np.abs(out.qpos_trace - sim.rest_qpos).max() < 1e-5
            assert out.peak_force <= sim.cfg.max_force


def test_cup_detaches_when_the_part_cannot_follow(sim):
    """A pull straight sideways on the closed drawer stretches the cup past its limit: it lets go."""
    body = sim.model.body("link_0").id
    out = sim.act(sim.rest_qpos.copy(), body, np.array([FRONT, 0.1, 0.3]), np.array([-1.0, 0, 0]),
                  np.array([0.0, 1.0, 0.0]))
    assert out.detached
    assert (out.force_trace[-5:] == 0).all()  # after detaching the cup applies nothing
    assert out.peak_force <= sim.cfg.max_force


def test_mjx_agrees_with_c_on_limit_actions(two_link_model, sim, actions):
    lib, meta = build_library([str(two_link_model.parent)], LibraryConfig(num_points=1024))
    lib = to_device(lib)
    engine = Engine(EngineConfig())
    sel = actions[::4]
    s = len(engine.cfg.template.slots)
    part = [meta.part_links[0].index(sim.model.body(b).name) for b, *_ in sel]
    slot = [0 if sim.model.body(b).name == "link_0" else 1 for b, *_ in sel]
    q0 = np.zeros((len(sel), s), np.float32)
    for i, (_, j, q, *_) in enumerate(sel):
        q0[i, slot[i]] = q[sim.model.jnt_qposadr[j]]
    f32 = lambda k: jnp.asarray(np.array([a[k] for a in sel]), jnp.float32)  # noqa: E731
    out = jax.device_get(engine.simulate_actions(lib, jnp.zeros(len(sel), jnp.int32), jnp.array(part),
                                                 jnp.asarray(q0), f32(3), f32(4), f32(5)))
    for i, (b, j, q, p, n, u) in enumerate(sel):
        ref = sim.act(q, b, p, n, u)
        qc = ref.qpos_trace[:, sim.model.jnt_qposadr[j]]
        np.testing.assert_allclose(out.q_trace[i, :, slot[i]], qc, atol=1e-3)
        assert bool(out.detached[i]) == ref.detached
