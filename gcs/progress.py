"""How far a long job is (a replay, a sweep): a tqdm bar on a terminal, else a line every
LINE_EVERY_S.

Both say what is done, how far (bytes of a tlog, events of a ULog, cases of a sweep), a note
(e.g. how many failed) and the time left; on stderr, so that stdout keeps the command's one
result line.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

from tqdm import tqdm

__all__ = ["LINE_EVERY_S", "Progress"]

LINE_EVERY_S = 5.0  # wall seconds between two progress lines when stderr is not a terminal


class Progress:
    """Progress through ``total`` units (``unit``: "B" scales to kB, MB) of ``what``, its
    lines headed ``-- COMMAND:``; :meth:`update` with how far, :meth:`close` at the end
    (also on errors)."""

    def __init__(self, what: str, total: int, unit: str, stream: TextIO = sys.stderr,
                 command: str = "replay") -> None:  # fmt: skip
        self.what, self.total, self.unit, self.stream = what, total, unit, stream
        self.command = command
        self.scale = unit == "B"
        self.start = time.monotonic()
        self.done = 0
        self._next_line = self.start + LINE_EVERY_S
        self.bar = (
            tqdm(
                desc=what,
                total=total,
                unit=unit,
                unit_scale=self.scale,
                file=stream,
                mininterval=0.2,
                leave=True,
            )
            if stream.isatty()
            else None
        )

    def update(self, done: int, note: str = "", force_line: bool = False) -> None:
        """``done`` units of the total are done; ``note`` follows the figures; a line is
        printed now with ``force_line`` (off a terminal)."""
        if self.bar is not None:
            if note:
                self.bar.set_postfix_str(note, refresh=False)
            self.bar.update(done - self.done)
        else:
            now = time.monotonic()
            if now >= self._next_line or force_line:
                self._next_line = now + LINE_EVERY_S
                line = tqdm.format_meter(
                    done,
                    self.total,
                    now - self.start,
                    ncols=0,
                    prefix=self.what,
                    unit=self.unit,
                    unit_scale=self.scale,
                )
                note = f", {note}" if note else ""
                print(f"-- {self.command}: {line}{note}", file=self.stream, flush=True)
        self.done = done

    def close(self) -> None:
        """End the bar (a terminal's) where it is."""
        if self.bar is not None:
            self.bar.close()
