"""One training code path for 1 and many devices, and for several processes (jax.distributed on loopback).

Each check runs in subprocesses, since the device count and the distributed runtime are fixed when
JAX starts. The sharded step must give the same losses as one device on the same global batch.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).with_name("data_parallel_check.py")


def _env(devices: int) -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}")
    env["PYTHONPATH"] = str(SCRIPT.parents[1]) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _check(result: dict) -> None:
    np.testing.assert_allclose(result["sharded"], result["single"], rtol=2e-4, atol=1e-5)
    assert result["single"][-1] != result["single"][0]  # the steps did update the parameters


@pytest.mark.slow
def test_four_devices_match_one(tmp_path, two_link_model):
    out = tmp_path / "four.json"
    subprocess.run(
        [sys.executable, str(SCRIPT), str(out), "--model-xml", str(two_link_model)],
        env=_env(4),
        check=True,
        timeout=900,
    )
    result = json.loads(out.read_text())
    assert result["devices"] == 4
    _check(result)


@pytest.mark.slow
def test_two_processes_match_one_device(tmp_path, two_link_model):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "two.json"
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                str(SCRIPT),
                str(out),
                "--model-xml",
                str(two_link_model),
                "--process-id",
                str(i),
                "--num-processes",
                "2",
                "--port",
                str(port),
            ],
            env=_env(2),
        )
        for i in range(2)
    ]
    try:
        codes = [p.wait(timeout=900) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert codes == [0, 0]
    result = json.loads(out.read_text())
    assert result["devices"] == 4 and result["processes"] == 2
    _check(result)
