"""Bad input: one clear line on stderr naming the file and element, exit status 2, nothing half-written."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

from converters.urdf2mjcf import main
from tests.conftest import ROOT, TWO_LINK


@pytest.fixture
def cabinet(tmp_path):
    dst = tmp_path / "cabinet"
    shutil.copytree(TWO_LINK, dst)
    return dst


def _edit(folder, old: str, new: str, count: int = 1):
    urdf = folder / "mobility.urdf"
    text = urdf.read_text()
    assert old in text, old
    urdf.write_text(text.replace(old, new, count))


def _run(capsys, src, out):
    code = main([str(src), "-o", str(out)])
    err = capsys.readouterr().err.strip()
    return code, err


def _assert_clean_failure(code, err, out, *needles):
    assert code == 2
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, (n, err)
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")], (
        "temp folder left behind"
    )


def test_require_choice_names_the_element_the_value_and_the_choices():
    from converters.errors import InputError, require_choice

    require_choice("held", ("held", "mask"), "LoopConfig.part_map", "mapping")  # a member passes
    with pytest.raises(InputError) as e:
        require_choice("vote", ("held", "mask"), "LoopConfig.part_map", "mapping")
    assert str(e.value) == "LoopConfig.part_map: unknown mapping 'vote' (fix: use one of held, mask)"


def test_missing_mesh(capsys, cabinet, tmp_path):
    (cabinet / "textured_objs" / "link_1.obj").unlink()
    code, err = _run(capsys, cabinet, tmp_path / "out")
    _assert_clean_failure(
        code, err, tmp_path / "out", "link_1.obj", "not found", 'link name="link_1"', "fix:"
    )


def test_malformed_xml(capsys, cabinet, tmp_path):
    _edit(cabinet, "</robot>", "")
    code, err = _run(capsys, cabinet, tmp_path / "out")
    _assert_clean_failure(code, err, tmp_path / "out", "mobility.urdf", "malformed XML", "line")


@pytest.mark.parametrize(
    "jtype, needle",
    [
        ("banana", "unknown joint type 'banana'"),
        ("planar", "'planar' is not supported"),
        ("floating", "'floating' is not supported"),
    ],
)
def test_unknown_or_unsupported_joint_type(capsys, cabinet, tmp_path, jtype, needle):
    _edit(cabinet, 'type="revolute"', f'type="{jtype}"')
    code, err = _run(capsys, cabinet, tmp_path / "out")
    _assert_clean_failure(code, err, tmp_path / "out", needle, 'joint name="joint_1"')


@pytest.mark.parametrize(
    "old, new, needle",
    [
        ('upper="1.5707963267948966"', 'upper="nan"', "upper"),
        ('upper="0.35"', 'upper="inf"', "upper"),
        ('<axis xyz="0 1 0" />', '<axis xyz="0 nan 0" />', "axis"),
        ('<axis xyz="0 1 0" />', '<axis xyz="0 0 0" />', "zero length"),
    ],
)
def test_non_finite_limit_or_axis(capsys, cabinet, tmp_path, old, new, needle):
    _edit(cabinet, old, new)
    code, err = _run(capsys, cabinet, tmp_path / "out")
    _assert_clean_failure(code, err, tmp_path / "out", needle, "mobility.urdf")


def test_unreadable_mesh(capsys, cabinet, tmp_path):
    (cabinet / "textured_objs" / "link_0.obj").write_bytes(b"\x00\xff garbage \x13" * 50)
    code, err = _run(capsys, cabinet, tmp_path / "out")
    _assert_clean_failure(code, err, tmp_path / "out", "link_0.obj")


def test_failure_keeps_existing_output(capsys, cabinet, tmp_path):
    out = tmp_path / "out"
    assert main([str(TWO_LINK), "-o", str(out)]) == 0
    before = (out / "model.xml").read_text()
    _edit(cabinet, 'type="prismatic"', 'type="planar"')
    assert main([str(cabinet), "-o", str(out)]) == 2
    assert (out / "model.xml").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cabinet", "out"]


def test_cli_process_prints_one_line_and_exits_2(cabinet, tmp_path):
    (cabinet / "textured_objs" / "link_2.obj").unlink()
    proc = subprocess.run(
        [sys.executable, "-m", "converters.urdf2mjcf", str(cabinet), "-o", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("urdf2mjcf: error: ") and "link_2.obj" in proc.stderr


def test_convex_decomposition_needs_coacd(capsys, tmp_path):
    """--collision decompose uses the optional coacd package; without it the error says how to get it."""
    try:
        import coacd  # noqa: F401
    except ImportError:
        code = main([str(TWO_LINK), "-o", str(tmp_path / "o"), "--collision", "decompose"])
        err = capsys.readouterr().err
        assert code == 2 and "coacd" in err and "pip install coacd" in err
        assert not (tmp_path / "o").exists()
    else:
        assert main([str(TWO_LINK), "-o", str(tmp_path / "o"), "--collision", "decompose"]) == 0
