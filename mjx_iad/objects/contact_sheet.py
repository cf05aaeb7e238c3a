"""Render one object of every category into a labelled grid, so a person can look at them."""

from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import mujoco
import numpy as np

from converters.urdf2mjcf import convert, visual_bounds
from mjx_iad.objects.registry import GENERATORS, TEST_CATEGORIES, TRAIN_CATEGORIES, generate
from mjx_iad.observe.camera import CameraConfig
from mjx_iad.observe.render import RgbdRenderer


def render_object(model_xml: Path, tile: int, open_fraction: float = 0.35) -> np.ndarray:
    """(tile, tile, 3) RGB of the object with every joint ``open_fraction`` into its range."""
    m = mujoco.MjModel.from_xml_path(str(model_xml))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    for j in range(m.njnt):
        if m.jnt_limited[j]:
            lo, hi = m.jnt_range[j]
            d.qpos[m.jnt_qposadr[j]] = lo + open_fraction * (hi - lo)
    mujoco.mj_forward(m, d)
    lo, hi = visual_bounds(m, d)
    center = (lo + hi) / 2
    cfg = CameraConfig(height=tile, width=tile)
    # Frame the object: distance so the bounding sphere fills ~80% of the view.
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    distance = radius / np.tan(np.deg2rad(cfg.fovy) / 2) / 0.8
    with RgbdRenderer(m, cfg) as r:
        frame = r.render(d, center, azimuth=215.0, altitude=30.0, distance=distance)
    return frame.rgb


def contact_sheet(out: Path, seed: int = 0, tile: int = 256, cols: int = 6) -> Path:
    cats = [c for c in TRAIN_CATEGORIES + TEST_CATEGORIES if c in GENERATORS]
    tiles = []
    with tempfile.TemporaryDirectory() as tmp:
        for c in cats:
            src = generate(c, seed).write(Path(tmp) / c)
            convert(src, Path(tmp) / f"{c}_mjcf")
            img = np.ascontiguousarray(render_object(Path(tmp) / f"{c}_mjcf" / "model.xml", tile)[:, :, ::-1])
            split = "train" if c in TRAIN_CATEGORIES else "test"
            cv2.putText(
                img, f"{c} ({split})", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA
            )
            tiles.append(img)
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[i : i + cols], axis=1) for i in range(0, len(tiles), cols)]
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), np.concatenate(rows, axis=0))
    return out
