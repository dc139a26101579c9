"""PX4's failsafe state machine, for the two conditions this vehicle meets: the GCS connection
lost and the offboard setpoints lost.

Read from PX4-Autopilot main (2026-03): src/modules/commander/failsafe/framework.cpp
(``FailsafeBase::update``, ``getSelectedAction``, ``checkFailsafe``, ``notifyUser``,
``modeFromAction``), failsafe.cpp (``checkStateAndMode``, ``checkModeFallback``,
``fromNavDllOrRclActParam``, ``fromOffboardLossActParam``), failsafe.h (the parameters'
values) and commander_params.c (NAV_DLL_ACT, NAV_RCL_ACT, COM_OBL_RC_ACT, COM_FAIL_ACT_T).

- GCS connection lost (NAV_DLL_ACT not 0, not while the user's mode is Land): the action stays
  after the link returns until the next mode change or disarming (ClearCondition
  OnModeChangeOrDisarm). An RTL or Land waits COM_FAIL_ACT_T in Hold first ("Failsafe
  activated: entering Hold for 5 seconds"); Hold itself is taken at once.
- Offboard signal lost while the user's mode is OFFBOARD: a mode fallback (no delay), which
  ends when setpoints arrive again (the vehicle goes back to OFFBOARD). COM_OBL_RC_ACT's
  Position, Altitude and Stabilized fallbacks need manual control, which this vehicle never
  has (PX4 SITL: COM_RC_IN_MODE 1 and no MANUAL_CONTROL), so NAV_RCL_ACT's action is taken
  instead, as ``checkModeFallback`` does when manual control is lost: Return by default.

The worst action wins (``Action``'s order); "Failsafe activated" is announced when the action
gets worse. Not modelled: user takeover (a mode change while the condition still holds: no GCS
can send one then), the fallback chain for a Hold or Return that cannot run (the position
estimate never fails here) and failsafe deferring.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from protocol.px4_modes import Px4Mode

__all__ = [
    "Action",
    "Failsafe",
    "Selection",
    "action_mode",
    "gcs_loss_action",
    "offboard_loss_action",
]

DELAY_MIN_S = 0.1  # COM_FAIL_ACT_T at or below this: no Hold before the action (checkFailsafe)


class Action(enum.IntEnum):
    """``FailsafeBase::Action``: a later one takes precedence."""

    NONE = 0
    WARN = 1
    FALLBACK_POSCTRL = 2
    FALLBACK_ALTCTRL = 3
    FALLBACK_STAB = 4
    HOLD = 5
    RTL = 6
    LAND = 7
    DESCEND = 8
    DISARM = 9
    TERMINATE = 10


_LINK_LOSS = {0: Action.NONE, 1: Action.HOLD, 2: Action.RTL, 3: Action.LAND,
              5: Action.TERMINATE, 6: Action.DISARM}  # fmt: skip
_OFFBOARD_LOSS = {0: Action.FALLBACK_POSCTRL, 1: Action.FALLBACK_ALTCTRL,
                  2: Action.FALLBACK_STAB, 3: Action.RTL, 4: Action.LAND, 5: Action.HOLD,
                  6: Action.TERMINATE, 7: Action.DISARM}  # fmt: skip
_FALLBACKS = (Action.FALLBACK_POSCTRL, Action.FALLBACK_ALTCTRL, Action.FALLBACK_STAB)
_MODES = {Action.HOLD: Px4Mode.AUTO_LOITER, Action.RTL: Px4Mode.AUTO_RTL,
          Action.LAND: Px4Mode.AUTO_LAND, Action.DESCEND: Px4Mode.AUTO_LAND}  # fmt: skip
_NOT_DELAYED = (Action.NONE, Action.WARN, Action.HOLD, Action.DISARM, Action.TERMINATE)
_RETURNING = (Px4Mode.AUTO_LAND, Px4Mode.AUTO_RTL)  # a Return is no failsafe for these


def gcs_loss_action(value: float) -> Action:
    """NAV_DLL_ACT's (or NAV_RCL_ACT's) action: 0 none, 1 Hold, 2 Return, 3 Land, 5 Terminate,
    6 Disarm (``fromNavDllOrRclActParam``; anything else none)."""
    return _LINK_LOSS.get(int(value), Action.NONE)


def offboard_loss_action(com_obl_rc_act: float, nav_rcl_act: float) -> Action:
    """COM_OBL_RC_ACT's action with no manual control (``checkModeFallback``): 0 Position,
    1 Altitude and 2 Stabilized become NAV_RCL_ACT's; 3 Return, 4 Land, 5 Hold, 6 Terminate,
    7 Disarm; anything else is Position's."""
    action = _OFFBOARD_LOSS.get(int(com_obl_rc_act), Action.FALLBACK_POSCTRL)
    return gcs_loss_action(nav_rcl_act) if action in _FALLBACKS else action


def action_mode(action: Action) -> Px4Mode | None:
    """The mode an action flies (``modeFromAction``; Descend shows as AUTO.LAND), or None:
    the user's mode stays."""
    return _MODES.get(action)


@dataclass(frozen=True, slots=True)
class Selection:
    """One update's outcome: the action in force and the STATUSTEXTs (CRITICAL) to send."""

    action: Action
    texts: tuple[str, ...] = ()


class Failsafe:
    """The action in force while armed, updated once per commander tick (:meth:`update`)."""

    def __init__(self) -> None:
        self.selected = Action.NONE
        self._link_action = Action.NONE  # the GCS connection loss's, kept as PX4 keeps it
        self._link_lost = False  # its condition holds now
        self._delay_s = 0.0  # Hold left before a delayed action, s (PX4's _current_delay)
        self._last_s: float | None = None

    def reset(self) -> None:
        """Arming or disarming: every action goes (the conditions cannot hold then here:
        PX4 refuses to arm without the GCS when NAV_DLL_ACT is set)."""
        self.selected = self._link_action = Action.NONE
        self._link_lost = False
        self._delay_s = 0.0
        self._last_s = None

    def mode_change_requested(self) -> None:
        """The user asked for a mode: a kept link-loss action whose condition cleared goes."""
        if not self._link_lost:
            self._link_action = Action.NONE

    def update(
        self, now_s: float, user_mode: int, link_loss: Action, offboard_loss: Action,
        hold_delay_s: float,
    ) -> Selection:  # fmt: skip
        """The action at sim time ``now_s`` (armed).

        Parameters
        ----------
        user_mode : the custom_mode the user asked for (PX4's user intention).
        link_loss : the GCS connection loss's action while the link is lost (NONE: heard, or
            NAV_DLL_ACT 0, or ignored because the user's mode is Land).
        offboard_loss : the offboard loss's action while the user's mode is OFFBOARD and no
            setpoint came within COM_OF_LOSS_T (NONE otherwise).
        hold_delay_s : COM_FAIL_ACT_T.
        """
        if self._last_s is not None:
            self._delay_s = max(0.0, self._delay_s - (now_s - self._last_s))
        self._last_s = now_s
        self._link_lost = link_loss is not Action.NONE
        if self._link_lost:
            if self._link_action is Action.NONE and hold_delay_s > DELAY_MIN_S:
                self._delay_s = self._delay_s or hold_delay_s
            self._link_action = link_loss
        if self.selected > Action.HOLD:  # already acting: no Hold first (clearDelayIfNeeded)
            self._delay_s = 0.0
        action = max(self._link_action, offboard_loss)
        delayed = action if self._delay_s > 0.0 and action not in _NOT_DELAYED else Action.NONE
        if delayed is not Action.NONE:
            action = Action.HOLD
        if user_mode in _RETURNING and Action.RTL in (action, delayed):
            action, delayed = Action.WARN, Action.NONE  # landing or returning already
        texts: tuple[str, ...] = ()
        if action > self.selected and action is not Action.WARN:
            if delayed is Action.NONE:
                texts = ("Failsafe activated\t",)
            else:
                texts = (f"Failsafe activated: entering Hold for {int(self._delay_s + 0.5)} "
                         "seconds\t",)  # fmt: skip
        self.selected = action
        return Selection(action, texts)
