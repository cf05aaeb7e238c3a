"""Pool workers exit with their parent (mjx_iad.workers): a killed evaluate.py leaves no orphans."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PARENT = textwrap.dedent(
    """
    import multiprocessing, sys, time
    from pathlib import Path
    sys.path.insert(0, {root!r})
    from mjx_iad.workers import exit_with_parent

    def child(watch, ready):
        if watch:
            exit_with_parent(0.1)
        Path(ready).touch()
        time.sleep(120)

    if __name__ == "__main__":
        ctx = multiprocessing.get_context("spawn")
        procs = [ctx.Process(target=child, args=(w, sys.argv[1] + str(w))) for w in (True, False)]
        for p in procs:
            p.start()
        print(procs[0].pid, procs[1].pid, flush=True)
        time.sleep(120)
    """
)


def _running(pid: int) -> bool:
    """Alive and not a zombie (an orphan's zombie stays until init reaps it)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads /proc (Linux)")
def test_a_worker_exits_when_its_parent_is_killed_and_one_without_the_watch_does_not(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(PARENT.format(root=str(ROOT)))
    ready = tmp_path / "ready"
    parent = subprocess.Popen([sys.executable, str(script), str(ready)], stdout=subprocess.PIPE, text=True)
    watched, unwatched = map(int, parent.stdout.readline().split())
    try:
        deadline = time.time() + 60
        while not all(Path(f"{ready}{w}").exists() for w in (True, False)) and time.time() < deadline:
            time.sleep(0.05)
        assert _running(watched) and _running(unwatched)
        os.kill(parent.pid, signal.SIGKILL)  # no clean-up in the parent: as kill -9 or the OOM killer
        parent.wait()
        deadline = time.time() + 10
        while _running(watched) and time.time() < deadline:
            time.sleep(0.05)
        assert not _running(watched)
        assert _running(unwatched)  # the control: without the watch the orphan lives on
    finally:
        for pid in (watched, unwatched):
            if _running(pid):
                os.kill(pid, signal.SIGKILL)
        parent.stdout.close()
