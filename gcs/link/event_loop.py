"""The ground station's event loop: asyncio's selector loop that counts what it is asked to run
soon, so the lockstep barrier (gcs/link/lockstep.py) can tell when the mission has nothing
left to run, with public asyncio only.

Every step of a task (its start, its wake-up when what it awaits is done, a bare yield such as
``asyncio.sleep(0)``) and every done-callback of a future is scheduled with the loop's
``call_soon`` (asyncio's C tasks and futures call it by name, so the override sees them all);
:attr:`CountingEventLoop.scheduled` counts those calls. A task that yields once and finds the
count moved by one (its own yield) knows that nothing else was made runnable meanwhile. Not
counted: callbacks handed over from other threads (``call_soon_threadsafe``: when they come
depends on those threads, not on the mission's messages), I/O callbacks and due timers (in
lockstep the fleet's messages are held by the barrier, and only wall-clock helpers use
timers). Only the loop's own thread calls ``call_soon``, so the count needs no lock.
"""

from __future__ import annotations

import asyncio
import contextvars
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

__all__ = ["CountingEventLoop", "run"]

T = TypeVar("T")


class CountingEventLoop(asyncio.SelectorEventLoop):
    """A selector event loop whose :attr:`scheduled` counts its ``call_soon`` calls."""

    def __init__(self) -> None:
        super().__init__()
        self.scheduled = 0

    def call_soon(
        self,
        callback: Callable[..., object],
        *args: Any,
        context: contextvars.Context | None = None,
    ) -> asyncio.Handle:
        self.scheduled += 1
        return super().call_soon(callback, *args, context=context)


def run(main: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run(main)`` on a :class:`CountingEventLoop` (the same clean-up: async
    generators and the default executor shut down, the loop closed)."""
    with asyncio.Runner(loop_factory=CountingEventLoop) as runner:
        return runner.run(main)
