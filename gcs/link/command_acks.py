"""Which COMMAND_ACK answers which command (issue 11 item 4).

MAVLink's COMMAND_ACK names only the command id (no sequence number, no copy of the
``confirmation`` counter), so a GCS that sends a command again for want of an ACK may later
hear the ACK of an earlier copy, and can take it for the answer to its next command with
the same id: a stream request answered "accepted" that the vehicle refused. MAVSDK
(mavlink_command_sender.cpp) matches by command id, the ACK's sender and its target fields
only, so it has the same hole. The rules here, per vehicle:

1. An ACK from a component other than the one commanded (1, the autopilot), or addressed
   (``target_system``/``target_component``, when not 0) to another system or component than
   this GCS's, answers nothing (MAVSDK's rule): on a shared link it answers another GCS.
2. A chain (one command and its retries) that ends having sent more copies than it heard ACKs
   may still hear those: the next that many ACKs of that command id arriving within
   ACK_TIMEOUT_WALL_S of its end are taken as its late answers (counted ``stale``) and
   answer nothing else. ACKs of one command come back in the order of their copies (one
   vehicle answers each copy as it arrives), so a late one comes right behind the answer.
   An ACK cannot tell a late copy's answer from a lost one's; a genuine answer taken for a
   stale one costs its chain a retry, after which the window has passed (a retry waits
   ACK_TIMEOUT_WALL_S), never a wrong answer.
3. Otherwise the ACK answers the chain waiting for that command id; one that arrives with
   no chain waiting is counted ``unmatched``.

Times are the clock's ``wall()`` (wall seconds free-running, sim seconds in lockstep).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["ACK_TIMEOUT_WALL_S", "AUTOPILOT_COMPONENT", "CommandAcks"]

ACK_TIMEOUT_WALL_S = 1.0  # a copy unanswered this long is sent again
AUTOPILOT_COMPONENT = 1  # commands go to the vehicle's autopilot (MAV_COMP_ID_AUTOPILOT1)


@dataclass
class _Chain:
    future: asyncio.Future
    copies: int = 0  # copies sent
    acks: int = 0  # ACKs of this command id heard while it waited (stale ones included)


class CommandAcks:
    """The ACK bookkeeping of one vehicle; ``own`` is this GCS's (system, component) and
    ``wall`` the clock's wall time (s)."""

    def __init__(self, own: tuple[int, int], wall: Callable[[], float]) -> None:
        self.own = own
        self.wall = wall
        self._chains: dict[int, _Chain] = {}
        self._late: dict[int, tuple[int, float]] = {}  # command: (ACKs still owed, until)
        self.stale = 0  # ACKs taken as an ended chain's late answers
        self.foreign = 0  # ACKs from another component or for another GCS
        self.unmatched = 0  # ACKs no chain waited for

    def begin(self, command: int) -> asyncio.Future:
        """Start a chain for ``command``; its future gets the answering ACK's MAV_RESULT."""
        chain = self._chains[command] = _Chain(asyncio.get_running_loop().create_future())
        return chain.future

    def sent(self, command: int) -> None:
        """One more copy of ``command``'s chain went out."""
        self._chains[command].copies += 1

    def end(self, command: int, future: asyncio.Future) -> None:
        """The chain of ``command`` that :meth:`begin` gave ``future`` is over (answered or
        given up): what it still owes is expected for ACK_TIMEOUT_WALL_S (rule 2)."""
        chain = self._chains.get(command)
        if chain is None or chain.future is not future:
            return  # a newer chain for the same command took its place
        del self._chains[command]
        owed = chain.copies - chain.acks
        if owed > 0:
            self._late[command] = (self._owed(command) + owed, self.wall() + ACK_TIMEOUT_WALL_S)

    def receive(self, ack: Any) -> None:
        """Match one COMMAND_ACK from this vehicle (rules 1-3)."""
        system, component = self.own
        if (ack.get_srcComponent() != AUTOPILOT_COMPONENT
                or ack.target_system not in (0, system)
                or ack.target_component not in (0, component)):  # fmt: skip
            self.foreign += 1
            return
        chain = self._chains.get(ack.command)
        if chain is not None:
            chain.acks += 1
        owed = self._owed(ack.command)
        if owed:
            self._late[ack.command] = (owed - 1, self._late[ack.command][1])
            self.stale += 1
        elif chain is not None and not chain.future.done():
            chain.future.set_result(ack.result)
        else:
            self.unmatched += 1

    def _owed(self, command: int) -> int:
        owed, until = self._late.get(command, (0, 0.0))
        return owed if self.wall() <= until else 0

    def to_json(self) -> dict[str, int]:
        """The counts for summary.json."""
        return {"stale": self.stale, "foreign": self.foreign, "unmatched": self.unmatched}
