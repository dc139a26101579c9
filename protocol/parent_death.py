"""Children that never outlive the process that started them (Linux ``PR_SET_PDEATHSIG``).

Two ways to ask the kernel for SIGTERM when the parent dies:

- :func:`die_with_parent` as a ``preexec_fn`` of ``subprocess.Popen``: set between fork and
  exec. It forces a full ``fork`` of the parent (Popen cannot ``vfork`` with a preexec_fn).
- The launcher passes :func:`child_env` as the child's environment and the child calls
  :func:`die_with_launcher` first thing: the parent spawns with ``vfork`` (several times
  faster, and nothing runs in a forked copy of a threaded parent), and the child, after
  setting the signal, checks that its parent is still the launcher, so a launcher that died
  in between is not missed.

Either way the signal fires when the *thread* that started the child exits (that is how
Linux defines "parent"): start children from a thread that lives as long as they should,
e.g. the main thread.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal

__all__ = ["PARENT_PID_ENV", "child_env", "die_with_launcher", "die_with_parent"]

PARENT_PID_ENV = "PLUMEFLEET_PARENT_PID"  # the launcher's pid, as its children see it
_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Ask the kernel to send this process SIGTERM when its parent dies (Linux prctl);
    a no-op where that is not available."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def child_env() -> dict[str, str]:
    """This process's environment plus its pid under PARENT_PID_ENV, for a child that calls
    :func:`die_with_launcher`."""
    return {**os.environ, PARENT_PID_ENV: str(os.getpid())}


def die_with_launcher() -> None:
    """In a child started with :func:`child_env`: SIGTERM when the launcher dies, and SIGTERM
    at once if it has died already (this process was re-parented before it could ask).
    Without PARENT_PID_ENV (started by hand) nothing happens."""
    launcher = os.environ.pop(PARENT_PID_ENV, None)
    if launcher is None:
        return
    die_with_parent()
    if os.getppid() != int(launcher):
        os.kill(os.getpid(), signal.SIGTERM)
