"""Retried and duplicated commands of the non-idempotent kind are run once (issue 11 item 4).

A GCS that hears no COMMAND_ACK sends the command again with ``confirmation`` counting up
(the MAVLink command protocol); a radio may also deliver one datagram twice. Most of our
commands are idempotent, so a second copy does no harm and is run again (its answer then
tells the present truth): arming an armed vehicle, a mode it is already in, a stream
interval, DO_REPOSITION to a global point, LAND or RTL again, REQUEST_MESSAGE (whose reply
may have been lost with the ACK). Four are not, and ArduCopter has no guard for them:

- NAV_TAKEOFF: a second copy after lift-off is refused ("already flying", ArduCopter's
  do_user_takeoff), so the GCS would read its own successful take-off as a failure;
- CONDITION_YAW relative (param4 = 1): each copy turns by the angle again;
- MISSION_START: each copy restarts the mission at its first item;
- DO_SET_MISSION_CURRENT: each copy restarts the current item (a loiter's timer).

For these a copy of a command that was ACCEPTED is answered with that same result and not
run again. A copy is one from the same sender (system, component) with the same command id
and the same seven parameters within ``WINDOW_S`` sim seconds of the first, which is either
a retry (a ``confirmation`` not seen yet above 0) or the same datagram again (a
``confirmation`` and MAVLink sequence number already seen). A new command with the same
parameters comes with ``confirmation`` 0 and a new sequence number and is run.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from protocol.mavlink import mavlink as mav

__all__ = ["NOT_IDEMPOTENT", "WINDOW_S", "CommandRepeats"]

NOT_IDEMPOTENT = frozenset({
    mav.MAV_CMD_NAV_TAKEOFF,
    mav.MAV_CMD_CONDITION_YAW,
    mav.MAV_CMD_MISSION_START,
    mav.MAV_CMD_DO_SET_MISSION_CURRENT,
})  # fmt: skip
WINDOW_S = 30.0  # sim s: longer than a GCS's retries of one command (1 wall s apart, a few)


@dataclass
class _Accepted:
    """One accepted command: its parameters, when it ran (sim s) and the copies seen."""

    params: tuple[str, ...]
    t_s: float
    confirmations: set[int] = field(default_factory=set)
    copies: set[tuple[int, int]] = field(default_factory=set)  # (confirmation, sequence)


def _key(msg) -> tuple[int, int, int]:
    return msg.get_srcSystem(), msg.get_srcComponent(), msg.command


def _params(msg) -> tuple[str, ...]:
    """The seven parameters (and a COMMAND_INT's frame) as text: NaN equals NaN."""
    if msg.get_type() == "COMMAND_INT":
        values = (msg.frame, msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
    else:
        values = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7)  # fmt: skip
    return tuple(repr(float(x)) for x in values)


def _confirmation(msg) -> int:
    return getattr(msg, "confirmation", 0)  # COMMAND_INT has none: only exact copies match


class CommandRepeats:
    """The last accepted non-idempotent command of each sender and command id."""

    def __init__(self) -> None:
        self._accepted: dict[tuple[int, int, int], _Accepted] = {}

    def repeat(self, msg, now_s: float) -> bool:
        """True when ``msg`` (COMMAND_LONG or COMMAND_INT) is a copy of an accepted
        non-idempotent command (see the module's docstring): answer ACCEPTED, do not run it."""
        if msg.command not in NOT_IDEMPOTENT:
            return False
        last = self._accepted.get(_key(msg))
        if last is None or last.params != _params(msg) or now_s - last.t_s > WINDOW_S:
            return False
        conf, copy = _confirmation(msg), (_confirmation(msg), msg.get_seq())
        if copy in last.copies or (conf > 0 and conf not in last.confirmations):
            last.confirmations.add(conf)
            last.copies.add(copy)
            return True
        return False

    def ran(self, msg, result: int, now_s: float) -> None:
        """Record that ``msg`` was run with ``result`` (only ACCEPTED ones are kept: a refused
        command did nothing, so its retry may run)."""
        if msg.command not in NOT_IDEMPOTENT:
            return
        if result != mav.MAV_RESULT_ACCEPTED:
            self._accepted.pop(_key(msg), None)
            return
        conf = _confirmation(msg)
        self._accepted[_key(msg)] = _Accepted(_params(msg), now_s, {conf}, {(conf, msg.get_seq())})
