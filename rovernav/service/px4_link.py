"""PX4 adapter: MAVSDK (native ``mavsdk`` 4.x binding, asyncio API) with the offboard plugin.

Same interface as :class:`~rovernav.service.mavlink_link.MavlinkLink` for the navigator. PX4's
rules are kept here: OFFBOARD needs a setpoint stream above 2 Hz *before* the switch, so while
the navigator is not driving the adapter streams zero body velocity at 10 Hz (only when the
config lets the service change the mode); PX4 rovers ignore the yaw rate of velocity setpoints,
so a turn rate w is expressed as the direction of the body velocity (the rover steers toward its
velocity vector): angle = -w * ``steer_lookahead_s`` (NED, clockwise). MAVSDK's telemetry carries
no vehicle timestamps, so poses are stamped with the local clock: SITL speed-up is not honoured
on this path (run the PX4 flavour at real time).
"""

from __future__ import annotations

import asyncio
import math
import time

from rovernav.geometry import local_ned_to_map, wrap_angle
from rovernav.service.mavlink_link import Pose, VehicleState

OFFBOARD_MAIN = 6


class Px4Link:
    def __init__(self, url: str, *, ned_origin=(0.0, 0.0), map_yaw: float = 0.0, on_pose=None,
                 clock=time.monotonic, steer_lookahead_s: float = 0.5, allow_mode_change: bool = False,
                 allow_arm: bool = False, heartbeat_timeout_s: float = 3.0) -> None:
        self.url = url if "://" in url else "tcpout://" + url.split(":", 1)[1] if url.startswith("tcp:") else url
        self.n0, self.e0 = ned_origin
        self.map_yaw = map_yaw
        self.on_pose = on_pose
        self.clock = clock
        self.tau = steer_lookahead_s
        self.heartbeat_timeout = heartbeat_timeout_s
        self.allow_mode_change, self.allow_arm = allow_mode_change, allow_arm
        self.state = VehicleState()
        self._yaw_ned = None
        self._tasks: list[asyncio.Task] = []
        self._mavsdk = None
        self._system = None
        self._offboard = None
        self._action = None
        self._want = (0.0, 0.0)
        self._offboard_active = False
        self._yaw_rate = 0.0

    def ned_to_map(self, north: float, east: float, yaw_ned: float) -> tuple[float, float, float]:
        return local_ned_to_map(north, east, yaw_ned, self.n0, self.e0, self.map_yaw)

    @property
    def motion_allowed(self) -> bool:
        return self.state.connected and self.state.armed and self.state.mode == OFFBOARD_MAIN

    # -- lifecycle (async: MAVSDK's asyncio API) ----------------------------------------------
    def start(self) -> None:
        self._tasks.append(asyncio.ensure_future(self._run()))

    def stop(self) -> None:
        for t in self._tasks:
            t.cancel()

    async def _run(self) -> None:
        from mavsdk import ComponentType, Configuration
        from mavsdk.asyncio import Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(cfg) as m:
            self._mavsdk = m
            await m.add_any_connection(self.url)
            while self._system is None:
                self._system = await m.first_autopilot(timeout_s=5.0)
            tel = TelemetryAsync(self._system)
            self._action = ActionAsync(self._system)
            self._offboard = OffboardAsync(self._system)
            self.state.connected = True
            self.state.last_heartbeat = self.clock()
            self._tasks += [asyncio.ensure_future(self._heading(tel)), asyncio.ensure_future(self._armed(tel)),
                            asyncio.ensure_future(self._mode(tel)), asyncio.ensure_future(self._stream())]
            async for pv in tel.subscribe_position_velocity_ned():
                self.state.last_heartbeat = self.clock()
                if self._yaw_ned is None:
                    continue
                p, v = pv.position, pv.velocity
                vals = (p.north_m, p.east_m, v.north_m_s, v.east_m_s)
                if not all(map(math.isfinite, vals)):
                    self.state.counters["insane"] += 1
                    continue
                x, y, yaw = self.ned_to_map(p.north_m, p.east_m, self._yaw_ned)
                fwd = v.north_m_s * math.cos(self._yaw_ned) + v.east_m_s * math.sin(self._yaw_ned)
                now = self.clock()
                if self.on_pose:
                    self.on_pose(Pose(x, y, yaw, fwd, self._yaw_rate, now, now))

    async def _heading(self, tel) -> None:
        last = None
        async for h in tel.subscribe_heading():
            if math.isfinite(h.heading_deg):
                now = self.clock()
                y = math.radians(h.heading_deg)
                if last is not None and now > last[1]:
                    self._yaw_rate = -wrap_angle(y - last[0]) / (now - last[1])    # ENU: CCW
                else:
                    self._yaw_rate = 0.0
                last = (y, now)
                self._yaw_ned = y

    async def _armed(self, tel) -> None:
        async for a in tel.subscribe_armed():
            self.state.armed = bool(a)

    async def _mode(self, tel) -> None:
        from mavsdk.plugins.telemetry import FlightMode
        async for fm in tel.subscribe_flight_mode():
            self.state.mode = OFFBOARD_MAIN if fm == FlightMode.OFFBOARD else int(fm)
            self._offboard_active = fm == FlightMode.OFFBOARD

    def _body(self, v: float, w: float):
        from mavsdk.asyncio.plugins.offboard import VelocityBodyYawspeed
        ang = -w * self.tau                                       # NED, clockwise
        if v < 0 and abs(w) <= 1e-3:
            return VelocityBodyYawspeed(v, 0.0, 0.0, 0.0)          # straight back
        s = max(abs(v), 0.05) if abs(w) > 1e-3 else abs(v)
        return VelocityBodyYawspeed(s * math.cos(ang), s * math.sin(ang), 0.0, 0.0)

    async def _stream(self) -> None:
        """Keep a setpoint stream at 10 Hz (PX4 drops OFFBOARD without one)."""
        while True:
            if self.clock() - self.state.last_heartbeat > self.heartbeat_timeout:
                self.state.connected = False
            try:
                await self._offboard.set_velocity_body(self._body(*self._want))
                if not self._offboard_active and self.allow_mode_change:
                    if self.allow_arm and not self.state.armed:
                        await self._action.arm()
                    await self._offboard.start()
            except Exception:
                self.state.counters["offboard_errors"] = self.state.counters.get("offboard_errors", 0) + 1
            await asyncio.sleep(0.1)

    # -- the navigator's interface --------------------------------------------------------------
    def send_velocity(self, v: float, w: float) -> bool:
        if not (math.isfinite(v) and math.isfinite(w)):
            v, w = 0.0, 0.0
        self._want = (v, w)
        if self._offboard is None:
            return False
        asyncio.ensure_future(self._offboard.set_velocity_body(self._body(v, w)))
        return True

    def set_mode(self, mode: int) -> bool:
        return False              # the stream task starts OFFBOARD when allowed

    def arm(self) -> bool:
        return False
