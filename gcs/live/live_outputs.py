"""The mission's live outputs beside its files: the zenoh bus and the Rerun stream.

Both hang on the mission as listeners (gcs/mission.py); :func:`open_live_outputs` opens them
before any vehicle is started, so a taken port or a viewer that will not start is a clear
error and nothing flies.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs.live.rerun_output import RerunMode, resolve_mode

if TYPE_CHECKING:
    import zenoh

    from gcs.live.bus_publisher import BusPublisher

__all__ = ["LiveOutputs", "open_live_outputs"]


@dataclass
class LiveOutputs:
    """Listeners to give the mission, and what to close after it."""

    listeners: list[Callable[[str, dict[str, Any]], None]] = field(default_factory=list)
    rrd_path: Path | None = None
    bus: BusPublisher | None = None  # when the bus is on
    _closers: list[Callable[[], None]] = field(default_factory=list)

    def close(self) -> None:
        """Close everything (the Rerun file is complete afterwards)."""
        for closer in reversed(self._closers):
            with contextlib.suppress(Exception):
                closer()
        self._closers.clear()


def open_live_outputs(
    rerun: RerunMode,
    zenoh_spec: str,
    fleet: str,
    out_dir: Path,
    state_rate_hz: float = 10.0,
    bus_session: zenoh.Session | None = None,
) -> LiveOutputs:
    """Open the bus (``zenoh_spec``: off, tcp/HOST:PORT or a config file; or publish on
    ``bus_session``, opened for it already and closed with the outputs) and the Rerun
    logger (``rerun``); raises gcs.live.zenoh_session.BusError or RerunModeError."""
    outputs = LiveOutputs()
    try:
        if zenoh_spec != "off":
            from gcs.live.bus_publisher import BusPublisher
            from gcs.live.zenoh_session import open_session

            session = bus_session or open_session(zenoh_spec, "listen")
            bus = outputs.bus = BusPublisher(session, fleet, state_rate_hz)
            outputs.listeners.append(bus.listener)
            outputs._closers.append(bus.close)
        if rerun.kind != "off":
            from gcs.live.rerun_process import RerunProcess

            out_dir.mkdir(parents=True, exist_ok=True)
            outputs.rrd_path = out_dir / "recording.rrd"
            recording_id = f"{fleet} {time.strftime('%Y-%m-%d %H:%M:%S')}"
            logger = RerunProcess(resolve_mode(rerun), outputs.rrd_path, recording_id)
            outputs.listeners.append(logger.listener)
            outputs._closers.append(logger.close)
    except BaseException:
        outputs.close()
        if bus_session is not None and outputs.bus is None:  # no publisher took it over
            bus_session.close()
        raise
    return outputs
