"""Flight modes: mode changes, the time-driven failsafes, and the one command the
dynamics fly in each mode."""

from __future__ import annotations

import math

from fcfca_uav.mavlink.codec import mav
from fcfca_uav.mavlink.modes import FlightMode
from sitl_harness import dynamics as dyn
from sitl_harness.base import AutopilotBase, GuidedOverrides, _Rejected, log



class FlightModeMixin(AutopilotBase):
    """Mode changes, failsafes, the flight command per mode."""

    def _set_mode(self, mode: FlightMode, reason: str = "") -> None:
        if mode is self.mode:
            return
        old = self.mode
        self.mode = mode
        self._hold_target = None
        if mode is FlightMode.OFFBOARD and self.profile.offboard_entry_clears_setpoint:
            # entering GUIDED starts from "hold here": old targets do not carry over
            self._setpoint = None
            self._guided = GuidedOverrides()
        if mode is FlightMode.RTL:
            self._rtl_landing = False
        log.info("vehicle %d: mode %s -> %s%s", self.sysid, old.value, mode.value,
                 f" ({reason})" if reason else "")
        self._heartbeat_pending = True  # sent after the COMMAND_ACK, see _flush_heartbeat

    def _on_ground(self) -> bool:
        return self.state.on_ground

    def _alt_m(self) -> float:
        return -float(self.state.pos_ned_m[2])

    def _update_before_step(self) -> None:
        """Failsafes that depend on time: offboard loss."""
        t = self.state.t_s
        if self.mode is FlightMode.OFFBOARD and self._setpoint is not None:
            if self.profile.offboard_loss_leaves_mode:
                timeout = self.param("COM_OF_LOSS_T")
                if t - self._setpoint.t_s > timeout:
                    action = int(self.param("COM_OBL_RC_ACT"))
                    target = {4: FlightMode.LAND, 3: FlightMode.RTL}.get(action, FlightMode.HOLD)
                    if self._on_ground() and target is not FlightMode.HOLD:
                        target = FlightMode.HOLD
                    self.stats["failsafe_offboard_loss"] += 1
                    self._statustext(mav.MAV_SEVERITY_WARNING,
                                     f"Failsafe: offboard lost, {target.value.lower()}")
                    self._setpoint = None
                    self._set_mode(target, "offboard setpoints lost")
            elif self._setpoint.vel_ned_mps is not None and self._setpoint.pos_ned_m is None:
                timeout = self._guided_timeout_s()
                if t - self._setpoint.t_s > timeout:
                    self.stats["failsafe_guided_velocity_timeout"] += 1
                    self._statustext(mav.MAV_SEVERITY_WARNING, "Guided velocity timeout: stopping")
                    self._setpoint = None  # GUIDED without a target holds position

    def _guided_timeout_s(self) -> float:
        if "GUID_TIMEOUT" in self._param_index:
            return self.param("GUID_TIMEOUT")
        return 3.0

    def _takeoff_tolerance_m(self, target: float) -> float:
        # the takeoff ends (and HOLD anchors its altitude) this close to the target
        return 0.2

    def _update_after_step(self) -> None:
        t = self.state.t_s
        on_ground = self._on_ground()
        if not on_ground:
            self._took_off = True
            self._landed_since_s = None
        # takeoff complete
        if self.mode is FlightMode.TAKEOFF and self.armed and self._takeoff_alt_m is not None:
            if not on_ground and self._alt_m() >= self._takeoff_alt_m - self._takeoff_tolerance_m(
                self._takeoff_alt_m
            ):
                after = self.airframe.mode_after_takeoff or self.profile.mode_after_takeoff
                self._setpoint = None
                self._set_mode(after, "takeoff complete")
        # RTL: multirotors land once over home
        if self.mode is FlightMode.RTL and not on_ground and self.airframe.rtl_lands_over_home:
            p = self.state.pos_ned_m
            if math.hypot(p[0], p[1]) < 1.0 and math.hypot(self.state.vel_ned_mps[0], self.state.vel_ned_mps[1]) < 0.5:
                self._rtl_landing = True
        # auto-disarm
        if self.armed and on_ground:
            if self._landed_since_s is None:
                self._landed_since_s = t
            delay = self._disarm_delay_s()
            if delay is not None and t - self._landed_since_s >= delay:
                self.armed = False
                self._armed_since_s = None
                self.stats["auto_disarms"] += 1
                self._statustext(mav.MAV_SEVERITY_INFO, "Disarmed by auto-disarm")
                self._heartbeat_pending = True  # the mode stays what it was

    def _disarm_delay_s(self) -> float | None:
        return self.profile.disarm_delay_s(self._param_opt, self.mode, self._took_off)

    def _flight_command(self) -> dyn.Command:
        """The one command the dynamics fly now: by mode, from :data:`_FLY` (a mode
        without an entry holds)."""
        if not self.armed:
            return dyn.Command.idle()
        return _FLY.get(self.mode, FlightModeMixin._fly_hold)(self, self._on_ground())

    def _fly_takeoff(self, on_ground: bool) -> dyn.Command:
        if self._takeoff_alt_m is None:
            self._takeoff_alt_m = self._default_takeoff_alt_m()
        if on_ground or self._alt_m() < self._takeoff_alt_m:
            return dyn.Command.takeoff(self._takeoff_alt_m)
        return dyn.Command.hold()

    def _fly_land(self, on_ground: bool) -> dyn.Command:
        return dyn.Command.idle() if on_ground else dyn.Command.land()

    def _fly_rtl(self, on_ground: bool) -> dyn.Command:
        if on_ground:
            return dyn.Command.idle()
        if self._rtl_landing:
            return dyn.Command.land()
        alt = max(self._alt_m(), self._rtl_alt_m())
        return dyn.Command.goto(pos_ned_m=(0.0, 0.0, -alt))

    def _fly_offboard(self, on_ground: bool) -> dyn.Command:
        sp = self._setpoint
        if sp is None and not on_ground and self._guided.heading_rad is not None:
            return self._fly_heading(self._guided, None)   # ArduPlane: a heading, no target
        if sp is None:
            return dyn.Command.idle() if on_ground else dyn.Command.hold()
        if on_ground and self.profile.offboard_targets_wait_for_takeoff:
            return dyn.Command.idle()  # ArduPilot ignores targets until it has taken off
        if on_ground and sp.pos_ned_m is not None and sp.pos_ned_m[2] >= -0.1 and sp.vel_ned_mps is None:
            return dyn.Command.idle()
        return self._fly_setpoint(sp)

    def _fly_hold(self, on_ground: bool) -> dyn.Command:
        # HOLD, BRAKE and anything else
        if on_ground:
            return dyn.Command.idle()
        if self.mode is FlightMode.HOLD and self._hold_target is not None:
            return dyn.Command.goto(pos_ned_m=self._hold_target)
        return dyn.Command.hold()

    def _default_takeoff_alt_m(self) -> float:
        return self.profile.default_takeoff_alt_m(self._param_opt)

    def _rtl_alt_m(self) -> float:
        return self.profile.rtl_alt_m(self._param_opt)

    def _request_mode(self, mode: FlightMode) -> int:
        if mode is self.mode or (
            mode is self.profile.announced_mode(self.vclass, self.mode)
            and mode is FlightMode.OFFBOARD
            and self.mode is FlightMode.TAKEOFF
        ):
            return mav.MAV_RESULT_ACCEPTED  # retry, or ArduCopter GUIDED while taking off
        if mode not in self.profile.implemented(self.vclass):
            self._reject("mode_unsupported", f"mode {mode.value} is not simulated")
            return mav.MAV_RESULT_UNSUPPORTED
        on_ground = self._on_ground()
        if mode is FlightMode.OFFBOARD and self.profile.offboard_needs_stream:
            sp = self._setpoint
            if sp is None or self.state.t_s - sp.t_s > self.param("COM_OF_LOSS_T"):
                raise _Rejected("OFFBOARD needs a recent setpoint stream")
        if mode is FlightMode.RTL and on_ground:
            raise _Rejected("RTL on the ground")
        if mode is FlightMode.TAKEOFF:
            if not on_ground:
                raise _Rejected("TAKEOFF mode while flying")
            self._takeoff_alt_m = self._default_takeoff_alt_m()
        if mode is FlightMode.LAND and not self.airframe.lands_from_ground and on_ground:
            raise _Rejected("fixed-wing on the ground")
        self._set_mode(mode, "mode command")
        return mav.MAV_RESULT_ACCEPTED


#: the flight command of each mode (the rest hold)
_FLY = {
    FlightMode.TAKEOFF: FlightModeMixin._fly_takeoff,
    FlightMode.LAND: FlightModeMixin._fly_land,
    FlightMode.RTL: FlightModeMixin._fly_rtl,
    FlightMode.OFFBOARD: FlightModeMixin._fly_offboard,
}
