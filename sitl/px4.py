"""The PX4 flavour of the SITL vehicle (``--autopilot px4``).

Differences from ArduPilot Rover that matter to an offboard controller:
- HEARTBEAT with ``MAV_AUTOPILOT_PX4`` and PX4's custom mode layout (main mode in bits 16-23,
  sub mode in bits 24-31; e.g. OFFBOARD = main 6, AUTO.LOITER = main 4 / sub 3);
- DO_SET_MODE carries the main and sub mode in param2 / param3;
- OFFBOARD is entered only while setpoints already stream faster than 2 Hz (otherwise the
  command is denied), and when they stop for ``COM_OF_LOSS_T`` (1 s) the vehicle falls back to
  hold (AUTO.LOITER) and reports it;
- velocity setpoints in LOCAL_NED / BODY_NED: a rover drives toward the velocity vector at its
  length; the yaw rate field is ignored there (as PX4's rover modules do).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl.vehicle import ArduRover, GuidedTarget, _wrap

MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6, "STABILIZED": 7}
AUTO_LOITER = 3
HOLD = (MAIN["AUTO"], AUTO_LOITER)
OFFBOARD = (MAIN["OFFBOARD"], 0)
VALID = {(MAIN["MANUAL"], 0), (MAIN["POSCTL"], 0), (MAIN["ACRO"], 0), (MAIN["STABILIZED"], 0), OFFBOARD,
         HOLD, (MAIN["AUTO"], 4), (MAIN["AUTO"], 5)}

PX4_PARAMS = {"COM_OF_LOSS_T": (1.0, mav.MAV_PARAM_TYPE_REAL32), "COM_OBL_RC_ACT": (5.0, mav.MAV_PARAM_TYPE_INT32),
              "GND_SPEED_MAX": (2.0, mav.MAV_PARAM_TYPE_REAL32), "MAV_SYS_ID": (1.0, mav.MAV_PARAM_TYPE_INT32)}


def custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


class Px4Rover(ArduRover):
    def __init__(self, rover, **kw) -> None:
        super().__init__(rover, **kw)
        self.params = {k: v for k, (v, _) in PX4_PARAMS.items()}
        self.px4_mode = HOLD
        self._sp_times: list[float] = []      # arrival times of recent setpoints (simulation time)

    @property
    def mode_number(self) -> int:
        return custom_mode(*self.px4_mode)

    def _param_msg(self, name: str):
        names = list(self.params)
        return mav.MAVLink_param_value_message(name.encode(), float(self.params[name]), PX4_PARAMS[name][1],
                                               len(names), names.index(name))

    def _on_param_set(self, msg, t):
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        if name in self.params and math.isfinite(msg.param_value) and msg.param_value >= 0:
            self.params[name] = float(msg.param_value)
        return [self._param_msg(name)] if name in self.params else []

    def heartbeat(self):
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        state = mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GROUND_ROVER, mav.MAV_AUTOPILOT_PX4, base,
                                             self.mode_number, state, 3)

    def _streaming(self, t: float) -> bool:
        """Setpoints arrive at more than 2 Hz right now (PX4's offboard precondition): the last one
        is less than 0.5 s old. (MAVSDK sends one setpoint, then the mode command, then streams:
        requiring two before the switch would refuse that real, PX4-accepted sequence whenever
        the second setpoint is late.)"""
        sp = self._sp_times
        return bool(sp) and t - sp[-1] < 0.5

    def _try_mode(self, main: int, sub: int, t: float) -> int:
        want = (main, sub if main == MAIN["AUTO"] else 0)
        if want not in VALID:
            return mav.MAV_RESULT_DENIED
        if want == OFFBOARD and not self._streaming(t):
            return mav.MAV_RESULT_DENIED          # PX4: "offboard control signal lost / not ready"
        if want != self.px4_mode:
            self.target = None if want != OFFBOARD else self.target
        self.px4_mode = want
        return mav.MAV_RESULT_ACCEPTED

    def _on_set_mode(self, msg, t):
        cm = int(msg.custom_mode)
        r = self._try_mode((cm >> 16) & 0xFF, (cm >> 24) & 0xFF, t)
        return [self._ack(mav.MAV_CMD_DO_SET_MODE, r)]

    def _command(self, cmd: int, p: list, t: float) -> list:
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or not all(map(math.isfinite, p[1:3])):
                return [self._ack(cmd, mav.MAV_RESULT_DENIED)]
            return [self._ack(cmd, self._try_mode(int(p[1]), int(p[2]), t))]
        return super()._command(cmd, p, t)

    def _set_mode(self, custom: int) -> bool:      # not used by PX4 (modes come as main/sub)
        return False

    def _on_set_position_target_local_ned(self, msg, t):
        frame = msg.coordinate_frame
        if frame not in (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_NED):
            return []
        if not all(math.isfinite(v) for v in (msg.vx, msg.vy)):
            return []
        self._sp_times = [s for s in self._sp_times if t - s <= 1.0] + [t]
        if msg.type_mask & mav.POSITION_TARGET_TYPEMASK_VX_IGNORE:
            return []                               # only velocity setpoints are modelled
        _, _, yaw_now, _, _, _ = self.ned()
        speed = min(math.hypot(msg.vx, msg.vy), self.params["GND_SPEED_MAX"], self.v_max)
        ang = math.atan2(msg.vy, msg.vx)
        if frame == mav.MAV_FRAME_BODY_NED:
            # forward / backward along the body x axis when the setpoint is (nearly) straight
            if msg.vx < 0 and abs(msg.vy) < 1e-6:
                self.target = GuidedTarget("heading", speed=-speed, yaw_ned=yaw_now, t=t)
                return []
            ang += yaw_now
        self.target = GuidedTarget("heading", speed=speed, yaw_ned=_wrap(ang), t=t)
        return []

    def control(self, t: float):
        msgs = []
        if self.px4_mode == OFFBOARD and (not self._sp_times or t - self._sp_times[-1] > self.params["COM_OF_LOSS_T"]):
            self.px4_mode = HOLD
            self.target = None
            msgs += self._text("Offboard lost, switching to Hold", mav.MAV_SEVERITY_WARNING)
        if not self.armed or self.px4_mode != OFFBOARD or self.target is None:
            return (0.0, 0.0), msgs
        _, _, yaw_now, _, _, _ = self.ned()
        tg = self.target
        err = _wrap(tg.yaw_ned - yaw_now)
        w_ned = max(-self.w_max, min(self.w_max, 2.0 * err))
        return (tg.speed * max(0.0, math.cos(err)), -w_ned), msgs
