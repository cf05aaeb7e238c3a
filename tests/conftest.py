"""Shared fixtures: converted models are built once per session (conversion is the slow part)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

ROOT = Path(__file__).resolve().parents[1]
TWO_LINK = ROOT / "assets" / "two_link_cabinet"
PARTNET = Path(os.environ.get("MJX_IAD_PARTNET", ROOT.parent / "shared" / "data" / "partnet_mobility"))
PARTNET_FOLDERS = (
    sorted(p for p in PARTNET.iterdir() if (p / "mobility.urdf").is_file()) if PARTNET.is_dir() else []
)


def partnet_or_skip() -> list[Path]:
    if not PARTNET_FOLDERS:
        pytest.skip(f"real PartNet-Mobility samples not found at {PARTNET}")
    return PARTNET_FOLDERS


@pytest.fixture(scope="session")
def converted_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("converted")


@pytest.fixture(scope="session")
def two_link_model(converted_dir) -> Path:
    """The two-link cabinet converted with default options: returns OUTDIR/model.xml."""
    from converters.urdf2mjcf import convert

    out = converted_dir / "two_link_cabinet"
    convert(TWO_LINK, out)
    return out / "model.xml"


@pytest.fixture(scope="session")
def partnet_models(converted_dir) -> dict[str, Path]:
    """All real PartNet-Mobility samples converted: name -> OUTDIR."""
    from converters.urdf2mjcf import convert

    folders = partnet_or_skip()
    out = {}
    for f in folders:
        convert(f, converted_dir / f.name)
        out[f.name] = converted_dir / f.name
    return out
