"""Worker processes of the parallel entry points (evaluate.py, the benchmark build, object generation).

A process pool's workers outlive a parent that is killed (``kill PID``, ``timeout -s TERM``, the OOM
killer): ``concurrent.futures`` stops them only on an orderly exit. Orphaned, they keep their cores and
memory and slow whatever runs next (seen: two evaluate.py workers still busy 40 minutes after their
parent was killed, and ``bench/device/evaluate_many.sh`` kills a variant that runs past its budget).
So every pool's initializer starts :func:`exit_with_parent`: the worker exits once its parent is gone.
Finished objects are written atomically, so nothing half-written is left; a resumed run redoes the
objects that were in flight.
"""

from __future__ import annotations

import os
import threading
import time


def exit_with_parent(poll_s: float = 1.0) -> None:
    """Exit this process (status 1, no clean-up) within ``poll_s`` seconds of its parent's death.

    A daemon thread compares ``os.getppid()`` with the parent at the call: an orphan is re-parented
    (to init or a subreaper), so a change means the parent is gone. Call it first in a pool's
    initializer, before anything slow, so the parent is still the one that started the worker.
    """
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def init_worker(*calls) -> None:
    """A pool initializer: :func:`exit_with_parent`, then each ``(function, args)`` of ``calls``."""
    exit_with_parent()
    for function, args in calls:
        function(*args)
