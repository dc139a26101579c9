"""The vehicle's autopilot logic: modes, arming, take-off, targets, failsafes, battery.

No MAVLink here: :mod:`sitl.commands` turns messages into these calls and the vehicle turns
``announce`` into STATUSTEXT. Every refusal returns the reason a pilot would be told. The
modes see this class through :class:`~sitl.autopilot.mode_host.ModeHost`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

from protocol.modes import CopterMode
from sitl.autopilot.auto_mode import Auto
from sitl.autopilot.failsafe import FailsafeAction, gcs_failsafe_response, mode_plan
from sitl.autopilot.modes import MODES, FlightMode, Guided, Land, Rtl
from sitl.autopilot.parameters import ParamStore
from sitl.control import ControllerGains, Setpoint
from sitl.simulation import Simulation

__all__ = ["MAX_TARGET_DISTANCE_M", "Autopilot", "NotReady", "Refusal", "absurd_target"]

MODE_TICK_S = 0.02  # mode logic at 50 Hz of sim time
LAND_DISARM_S = 1.0
IDLE_DISARM_S = 10.0  # ArduCopter DISARM_DELAY
MAX_TARGET_DISTANCE_M = 10_000.0
BATTERY_FULL_V, BATTERY_EMPTY_V = 16.8, 13.2
ESC_EFFICIENCY, AVIONICS_W = 0.7, 5.0


class Refusal(Exception):
    """A command was refused; ``str()`` is the reason, sent as a STATUSTEXT of MAV_SEVERITY
    ``severity`` (WARNING unless the autopilot imitated says it louder: PX4's are CRITICAL)."""

    def __init__(self, reason: str, severity: int = 4) -> None:
        super().__init__(reason)
        self.severity = severity


class NotReady(Refusal):
    """Arming refused only because the position estimate is not ready yet (worth a retry)."""


class Autopilot:
    """One vehicle's flight logic around its :class:`~sitl.simulation.Simulation`, with
    ArduCopter's rules (:class:`~sitl.autopilot.px4_autopilot.Px4Autopilot` has PX4's).

    Parameters
    ----------
    sim : the plant and flight controller.
    params : the parameter store (gains are applied live on every change).
    announce : called with (MAV_SEVERITY, text) for every event worth a STATUSTEXT.
    position_ready_s : sim time at which the position estimate (EKF origin, then home) becomes
        ready; arming is refused before it, as ArduCopter refuses it before its EKF has a fix.
    """

    announces_modes = True  # a STATUSTEXT "Mode NAME" on every switch

    def __init__(
        self,
        sim: Simulation,
        params: ParamStore,
        announce: Callable[[int, str], None],
        position_ready_s: float = 3.0,
    ) -> None:
        self.sim = sim
        self.params = params
        self.announce = announce
        self.armed = False
        self.taking_off = False
        self.position_ready_s = position_ready_s
        self.home_ned = tuple(sim.plant.state[:3])
        self.home_set = False  # ArduCopter: home is unset until the position estimate is ready
        self.home_updates = 0  # counts every time home is (re)set, so telemetry can announce it
        self.modes = {number: cls() for number, cls in (MODES | {Auto.number: Auto}).items()}
        self.mission_mode: Auto = self.modes[CopterMode.AUTO]  # flies the stored mission
        self.mode: FlightMode = self.modes[CopterMode.STABILIZE]
        self.mah_used = 0.0
        self.last_gcs_heartbeat_s: float | None = None
        self.failsafe: set[str] = set()
        self._setpoint: Setpoint | None = None
        self._next_tick_s = 0.0
        self._landed_since_s: float | None = 0.0
        self._base_gains = params.controller_gains()
        self._applied_speeds: tuple[float, float] | None = None  # None: must be (re)applied
        self.apply_params()

    # -- state ------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.sim.time_s

    @property
    def position_ned(self) -> tuple[float, float, float]:
        s = self.sim.plant.state
        return s[0], s[1], s[2]

    @property
    def velocity_ned(self) -> tuple[float, float, float]:
        s = self.sim.plant.state
        return s[3], s[4], s[5]

    @property
    def yaw(self) -> float:
        return self.sim.plant.state[8]

    @property
    def gains(self) -> ControllerGains:
        """The flight controller's settings from the parameters (before LAND's slow descent)."""
        return self._base_gains

    @property
    def landed(self) -> bool:
        return self.sim.plant.on_ground

    @property
    def position_ready(self) -> bool:
        """The position estimate (and with it the EKF origin) is ready."""
        return self.time_s >= self.position_ready_s

    @property
    def flying(self) -> bool:
        return self.armed and not self.landed

    @property
    def setpoint(self) -> Setpoint | None:
        """The set point being flown (None when the motors idle or are stopped)."""
        return self._setpoint

    def stopping_point(self) -> tuple[float, float, float]:
        """Where the vehicle would stop braking at its tilt limit from its current speed."""
        s = self.sim.plant.state
        decel = 9.81 * math.tan(self._base_gains.tilt_max_rad) * 0.5
        speed = math.hypot(s[3], s[4])
        lead = speed / (2.0 * decel)
        return s[0] + s[3] * lead, s[1] + s[4] * lead, s[2]

    @property
    def battery_remaining_pct(self) -> float:
        return max(0.0, 100.0 * (1.0 - self.mah_used / self.params["BATT_CAPACITY"]))

    @property
    def battery_voltage(self) -> float:
        frac = self.battery_remaining_pct / 100.0
        return BATTERY_EMPTY_V + (BATTERY_FULL_V - BATTERY_EMPTY_V) * frac

    @property
    def battery_current_a(self) -> float:
        """Current drawn now: rotor shaft power d Omega^3 through the ESCs, plus avionics."""
        d = self.sim.params.drag_factor
        shaft = sum(d * w * w * w for w in self.sim.plant.rotor_speeds)
        return (shaft / ESC_EFFICIENCY + AVIONICS_W) / self.battery_voltage

    def apply_params(self) -> None:
        """Pick up parameter changes (gains take effect at once)."""
        self._base_gains = self.params.controller_gains()
        self._applied_speeds = None

    # -- commands ---------------------------------------------------------------------------
    def arming_failure(self) -> Refusal | None:
        """Why arming would be refused now (ArduCopter's "Arm: ..." text), or None.

        The one set of checks behind both :meth:`arm` and SYS_STATUS's PREARM_CHECK bit, so a
        client that sees the bit healthy and arms at once is accepted."""
        if not self.mode.allows_arming:
            return Refusal("Arm: Mode not armable")
        if "gcs" in self.failsafe:
            return Refusal("Arm: GCS failsafe on")  # AP_Arming_Copter::gcs_failsafe_check
        if not self.landed:
            return Refusal("Arm: vehicle is not on the ground")
        if not self.position_ready:
            return NotReady("Arm: Need Position Estimate")
        if self.params["BATT_CRT_MAH"] >= self.params["BATT_CAPACITY"] - self.mah_used:
            return Refusal("Arm: Battery 1 below minimum arming capacity")
        if self._fence_breach(self.position_ned):
            return Refusal("Arm: Fence: vehicle outside fence")
        return None

    def arm(self, force: bool = False) -> None:
        """Arm, or raise the :class:`Refusal` of :meth:`arming_failure` (unless ``force``)."""
        if self.armed:
            return
        failure = None if force else self.arming_failure()
        if failure is not None:
            raise failure
        if self.params["FS_GCS_ENABLE"] == 2:  # ArduCopter warns (parameter_checks), arms
            self.announce(2, "Arm: FS_GCS_ENABLE=2 removed, see FS_OPTIONS")
        self.armed = True
        if self.position_ready:  # ArduCopter moves an unlocked home to where it arms; a
            self._set_home()  # forced arming without a position estimate leaves it unset
        self._landed_since_s = self.time_s
        self.failsafe &= {"gcs"}  # the GCS failsafe ends only when the GCS is heard again
        self.announce(6, "Arming motors")

    def disarm(self, reason: str = "Disarming motors", force: bool = False) -> None:
        """Disarm; refused while flying unless ``force`` (an emergency stop)."""
        if not self.armed:
            return
        if self.flying and not force:
            raise Refusal("Disarm: vehicle is flying (use force to stop the motors)")
        self.armed = False
        self.taking_off = False
        self.announce(6, reason)

    def set_mode(self, number: int) -> None:
        """Switch flight mode, or raise :class:`Refusal`."""
        try:
            mode = self.modes[CopterMode(number)]
        except (ValueError, KeyError):
            raise Refusal(f"Mode change to {number} refused: unsupported mode") from None
        reason = self._mode_refusal(mode)
        if reason:
            raise Refusal(f"Mode change to {mode.name} refused: {reason}")
        if mode is not self.mode:
            self._switch(mode)

    def _mode_refusal(self, mode: FlightMode) -> str | None:
        """Why ``mode`` cannot be entered now (None: it can, or it is the mode already).
        ArduCopter's Copter::set_mode: a mode that needs a position estimate is refused while
        armed without one ("requires position"); disarmed, any mode may be entered."""
        if mode is self.mode:
            return None
        if mode.needs_flying and not self.flying:
            return "not flying"
        if self.flying and mode.number in (CopterMode.STABILIZE, CopterMode.ALT_HOLD):
            return "no RC input"
        if mode.requires_position and self.armed and not self.position_ready:
            return "requires position"
        return mode.entry_refusal(self)

    def _switch(self, mode: FlightMode) -> None:
        self.mode.exit(self)
        self.mode = mode
        mode.enter(self)
        self._next_tick_s = self.time_s  # run the new mode at once
        if self.announces_modes:
            self.announce(6, f"Mode {mode.name}")

    def takeoff(self, altitude_m: float) -> None:
        """GUIDED take-off to ``altitude_m`` above home, or raise :class:`Refusal`."""
        if not math.isfinite(altitude_m) or altitude_m <= 0.0:
            raise Refusal("Takeoff: altitude must be positive")
        if not isinstance(self.mode, Guided):
            raise Refusal(f"Takeoff: mode {self.mode.name} cannot take off (use GUIDED)")
        if not self.armed:
            raise Refusal("Takeoff: vehicle is not armed")
        if not self.landed:
            raise Refusal("Takeoff: already flying")
        if altitude_m > self.params["FENCE_ALT_MAX"] and self.params["FENCE_ENABLE"]:
            raise Refusal("Takeoff: altitude above FENCE_ALT_MAX")
        n, e, _ = self.position_ned
        self.mode.set_target(self, Setpoint.hold((n, e, self.home_ned[2] - altitude_m), self.yaw))
        self.taking_off = True
        self.announce(6, f"Takeoff to {altitude_m:.1f} m")

    def land(self) -> None:
        if not self.flying:
            raise Refusal("Land: not flying")
        if not isinstance(self.mode, Land):
            self._switch(self.modes[CopterMode.LAND])

    def return_to_launch(self) -> None:
        if not self.flying:
            raise Refusal("RTL: not flying")
        if not isinstance(self.mode, Rtl):
            self._switch(self.modes[CopterMode.RTL])

    def set_guided_target(self, target: Setpoint) -> None:
        """A GUIDED target from the GCS, or :class:`Refusal` (the last good target stays)."""
        if not isinstance(self.mode, Guided):
            raise Refusal(f"Target ignored: mode {self.mode.name} is not GUIDED")
        if not self.armed or (self.landed and not self.taking_off):
            raise Refusal("Target ignored: not flying")
        absurd = absurd_target(target)
        if absurd:
            raise Refusal(absurd)
        if target.position_ned is not None:
            if target.position_ned[2] > self.home_ned[2]:
                raise Refusal("Target refused: below home altitude")
            if self._fence_breach(target.position_ned):
                raise Refusal("Target refused: outside the fence")
        self.taking_off = False
        self.mode.set_target(self, target)

    def gcs_heartbeat(self) -> None:
        """A heartbeat from the GCS (SYSID_MYGCS) arrived: the GCS failsafe, if on, ends; the
        vehicle stays in the mode the failsafe chose (ArduCopter's failsafe_gcs_off_event
        only announces it), so a braking vehicle holds until the GCS puts it back in GUIDED."""
        self.last_gcs_heartbeat_s = self.time_s
        if "gcs" in self.failsafe:
            self.failsafe.discard("gcs")
            self.announce(4, "GCS failsafe cleared")

    # -- the clock --------------------------------------------------------------------------
    def step(self) -> None:
        """One physics step; the mode logic and checks run every ``MODE_TICK_S``."""
        self.advance(1)

    def advance(self, steps: int) -> None:
        """``steps`` physics steps, exactly as that many :meth:`step` calls (the mode logic
        and checks every ``MODE_TICK_S`` of sim time): the steps between two ticks go to
        :meth:`Simulation.advance` as one batch (compiled, sitl/_flight.c, where it can)."""
        sim = self.sim
        plant = sim.plant
        idle_speed = sim.params.rotor_speed_min_armed
        while steps > 0:
            if plant.time_s >= self._next_tick_s - 1e-9:
                self._next_tick_s = plant.time_s + MODE_TICK_S
                self._tick()
            until_s = self._next_tick_s - 1e-9  # the steps up to the next tick, in one batch
            if self.armed:
                steps -= sim.advance(steps, self._setpoint, idle_speed, until_s)
            else:
                steps -= sim.advance(steps, None, 0.0, until_s)

    def _set_home(self) -> None:
        self.home_ned = self.position_ned
        self.home_set = True
        self.home_updates += 1

    def _tick(self) -> None:
        self.mah_used += self.battery_current_a * MODE_TICK_S * 1000.0 / 3600.0
        if not self.home_set and self.position_ready:
            self._announce_position_estimate()
            self._set_home()  # the first position estimate sets home
        self._check_gcs_failsafe()
        if self.armed:
            self._check_failsafes()
            self._check_landed()
        self._setpoint = self.mode.run(self) if self.armed else None
        self._apply_vertical_speeds()

    def _announce_position_estimate(self) -> None:
        """What the estimator says when it first has a position (ArduCopter SITL's two EKF3
        lanes)."""
        for lane in (0, 1):
            self.announce(6, f"EKF3 IMU{lane} origin set")
        for lane in (0, 1):
            self.announce(6, f"EKF3 IMU{lane} is using GPS")

    def _vertical_speeds(self) -> tuple[float, float]:
        """(down, up) speed limits now, m/s: the gains', but LAND_SPEED in a landing's last
        10 m."""
        down = self._base_gains.speed_down_max
        if self.mode.landing and self.position_ned[2] > self.home_ned[2] - 10.0:
            down = self.params["LAND_SPEED"] / 100.0
        return down, self._base_gains.speed_up_max

    def _apply_vertical_speeds(self) -> None:
        speeds = self._vertical_speeds()
        if speeds != self._applied_speeds:
            down, up = speeds
            self.sim.controller.gains = dataclasses.replace(
                self._base_gains, speed_down_max=down, speed_up_max=up
            )
            self._applied_speeds = speeds

    def _check_landed(self) -> None:
        if not self.landed:
            self._landed_since_s = None
            if self.taking_off and self.position_ned[2] < self.home_ned[2] - 0.5:
                self.taking_off = False
            return
        if self._landed_since_s is None:
            self._landed_since_s = self.time_s
        on_ground_s = self.time_s - self._landed_since_s
        if self.mode.landing and on_ground_s >= LAND_DISARM_S:
            self.disarm("Land complete, disarming")
        elif not self.taking_off and on_ground_s >= IDLE_DISARM_S:
            self.disarm("Disarming: landed and idle")

    def _check_gcs_failsafe(self) -> None:
        """ArduCopter's failsafe_gcs_check: with FS_GCS_ENABLE not 0 and a GCS heard once,
        FS_GCS_TIMEOUT without its heartbeat starts the failsafe (once, armed or not; it ends
        in :meth:`gcs_heartbeat`), in any mode, and FS_OPTIONS says where it only reports."""
        p = self.params
        last = self.last_gcs_heartbeat_s
        if (
            not p["FS_GCS_ENABLE"]
            or "gcs" in self.failsafe
            or last is None
            or self.time_s - last <= p["FS_GCS_TIMEOUT"]
        ):
            return
        self.failsafe.add("gcs")
        auto = self.mode if isinstance(self.mode, Auto) else None
        on_ground = self.landed and not self.taking_off
        response = gcs_failsafe_response(
            int(p["FS_GCS_ENABLE"]),
            int(p["FS_OPTIONS"]),
            armed=self.armed,
            should_disarm=self.armed and on_ground and (auto is None or not auto.auto_armed),
            landing=self.mode.landing,
            battery_failsafe="battery" in self.failsafe,
            in_auto=auto is not None,
            autopilot_mode=self.mode.is_autopilot,
        )
        if response.disarm:
            self.disarm("GCS failsafe: disarming")
        elif response.action is FailsafeAction.NONE:
            self.announce(2, f"GCS failsafe: {response.note}" if response.note else "GCS failsafe")
        else:
            if response.note:
                self.announce(2, f"GCS failsafe: {response.note}")
            self._failsafe_action("GCS failsafe", response.action)

    def _check_failsafes(self) -> None:
        if not self.flying:
            return
        p = self.params
        if (
            p["FENCE_ENABLE"]
            and "fence" not in self.failsafe
            and self._fence_breach(self.position_ned)
        ):
            self.failsafe.add("fence")
            action = FailsafeAction.RTL if p["FENCE_ACTION"] == 1 else FailsafeAction.LAND
            self._failsafe_action("Fence breach", action)
        if "battery" not in self.failsafe and (
            p["BATT_CAPACITY"] - self.mah_used <= p["BATT_CRT_MAH"]
        ):
            self.failsafe.add("battery")
            self._failsafe_action("Battery critical", FailsafeAction.LAND)

    def _failsafe_action(self, what: str, action: FailsafeAction) -> None:
        """ArduCopter's do_failsafe_action: the first mode of the action's fallback chain
        that can be entered (each refusal and fallback announced), then "WHAT: MODE"."""
        for attempt in mode_plan(action):
            for text in attempt.texts:
                self.announce(4, text)
            mode = self.modes[attempt.mode]
            reason = self._mode_refusal(mode)
            if reason:
                self.announce(4, f"Mode change to {mode.name} refused: {reason}")
                continue
            self.announce(2, f"{what}: {mode.name}")
            if mode is not self.mode:
                self._switch(mode)
            return

    def _fence_breach(self, p: tuple[float, float, float]) -> bool:
        if not self.params["FENCE_ENABLE"]:
            return False
        hn, he, hd = self.home_ned
        too_far = math.hypot(p[0] - hn, p[1] - he) > self.params["FENCE_RADIUS"]
        too_high = hd - p[2] > self.params["FENCE_ALT_MAX"]
        return too_far or too_high


def absurd_target(target: Setpoint) -> str | None:
    """Why a target from the GCS is absurd (a position farther than MAX_TARGET_DISTANCE_M
    from the origin on any axis, a speed above 50 m/s), or None."""
    pos = target.position_ned
    if pos is not None and max(abs(x) for x in pos) > MAX_TARGET_DISTANCE_M:
        return "Target refused: absurd position"
    if target.velocity_ned is not None and math.hypot(*target.velocity_ned) > 50.0:
        return "Target refused: absurd velocity"
    return None
