"""Children that never outlive the process that started them (``die_with_parent``: see
protocol/parent_death.py)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess

from protocol.parent_death import die_with_parent

__all__ = ["die_with_parent", "stop_process_group"]


def stop_process_group(proc: subprocess.Popen, grace_s: float = 10.0) -> None:
    """SIGTERM, then SIGKILL, the process group ``proc`` leads (started with
    ``start_new_session=True``), and reap ``proc``. The ``rerun`` on PATH is a Python wrapper
    that runs the real viewer as its child: signalling only the wrapper would orphan it."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(grace_s)
            return
        except subprocess.TimeoutExpired:
            continue
