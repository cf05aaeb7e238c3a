"""The shipped motion prior (assets/checkpoints/motion_prior) loads on CPU and knows how a drawer moves."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_iad import geometry
from mjx_iad.model import MotionPrior
from mjx_iad.model import checkpoint as model_checkpoint
from mjx_iad.sim.interaction import Engine
from mjx_iad.sim.library import LibraryConfig, build_library, to_device

BUNDLE = Path(__file__).resolve().parents[1] / "assets" / "checkpoints" / "motion_prior"


@pytest.fixture(scope="module")
def prior():
    if not (BUNDLE / "params.msgpack").is_file():
        pytest.skip(f"no shipped checkpoint at {BUNDLE}")
    return model_checkpoint.load(BUNDLE)


def test_card_says_how_it_was_made(prior):
    for key in ("command", "steps", "pairs_seen", "validation", "platform"):
        assert key in prior.card, key
    size = (BUNDLE / "params.msgpack").stat().st_size
    assert size <= 16 * 2**20


def test_pull_on_the_drawer_front_translates_along_its_axis(prior, two_link_model):
    """States of the two-link cabinet's drawer near rest; p on the drawer front, u along the slide axis
    (opening): the predicted displacement of p lies within 20 degrees of the axis."""
    lib, meta = build_library([two_link_model.parent], LibraryConfig(num_points=8192))
    drawer = meta.part_links[0].index("link_0")
    engine = Engine(prior.engine_config)
    batch = jax.device_get(engine.generate(jax.random.PRNGKey(0), to_device(lib), 64, 1))
    body = meta.body_names[0].index("link_0")
    params = jax.tree_util.tree_map(lambda x: np.asarray(x[0, drawer]), lib.parts)
    slot = int(params.primary)
    axis_w = np.asarray(geometry.quat_to_mat(params.frame_quat)) @ params.axis[slot]
    rows = [b for b in range(64) if batch.state_part[b] == drawer and batch.q_init[b, slot] < 0.2]
    assert len(rows) >= 3
    angles = []
    model: MotionPrior = prior.model
    for b in rows[:6]:
        cloud = jax.tree_util.tree_map(lambda x: x[b], batch.cloud)  # noqa: B023
        axis_c = batch.camera_rotation[b].T @ axis_w  # camera frame
        on_drawer = cloud.body == body
        facing = cloud.normal @ axis_c  # the front face's normal points along the opening direction
        idx = int(np.argmax(np.where(on_drawer, np.abs(facing), -np.inf)))
        p = cloud.xyz[idx]
        feats = model.apply(
            {"params": prior.params},
            jnp.asarray(cloud.xyz)[None],
            jnp.asarray(cloud.features)[None],
            method=MotionPrior.encode,
        )
        motion = model.apply(
            {"params": prior.params},
            feats,
            jnp.array([[idx]]),
            jnp.asarray(p)[None, None],
            jnp.asarray(axis_c)[None, None],
            method=MotionPrior.motion,
        )
        t = np.asarray(motion.transform[0, 0])
        moved = t[:3, :3] @ p + t[:3, 3] - p
        cos = moved @ axis_c / max(np.linalg.norm(moved), 1e-9)
        angles.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    assert np.median(angles) < 20.0, angles
