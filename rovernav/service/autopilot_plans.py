"""The autopilot's own plans, as the service uses them: its geofence laid over the map, and its
mission driven waypoint by waypoint. Both come over the mission protocol (the MAVLink link
downloads them); this keeps what the navigator does with them in one place.

- **Fence**: items to forbidden map cells (:mod:`rovernav.fence`) through the EKF origin,
  handed to the core (a path it now blocks is replanned). A fence that arrives before the EKF
  origin is kept until the origin is known; the same fence again changes nothing.
- **Mission**: item 0 is home (as ArduPilot stores it); each ``NAV_WAYPOINT`` after it becomes
  the goal in turn. Progress goes to the ground station as ArduPilot reports it
  (``MISSION_ITEM_REACHED``, ``MISSION_CURRENT``) and to ``status``. An operator's goal ends it.
"""

from __future__ import annotations

import logging

from rovernav.fence import FenceItem, fence_grid, fence_mask, regions
from rovernav.geometry import latlon_to_ned

log = logging.getLogger("rovernav.service")
NAV_WAYPOINT = 16


class AutopilotPlans:
    def __init__(self, nav) -> None:
        self.nav = nav                          # the Navigator: link, core, grid, counters, goals
        self.fence_pending = None
        self.fence_key = None
        self.fence_regions = 0
        self.mission: list[tuple[int, float, float]] = []   # waypoints still to drive: (seq, x, y)
        self.mission_total = 0
        self.mission_reached: list[int] = []

    def _to_map(self, lat: float, lon: float, origin) -> tuple[float, float]:
        n, e = latlon_to_ned(lat, lon, origin)
        x, y, _ = self.nav.link.ned_to_map(n, e, 0.0)
        return x, y

    # -- fence ------------------------------------------------------------------------------
    def on_fence(self, items, error) -> None:
        nav = self.nav
        if error is not None:
            nav.counters["fence_errors"] += 1
            log.warning("fence: %s", error, extra={"key": ("fence_error",)})
            return
        origin = nav.link.state.ekf_origin
        if origin is None:
            self.fence_pending = items
            return
        self.fence_pending = None
        fi = [FenceItem(int(m.command), float(m.param1), m.x / 1e7, m.y / 1e7) for m in items]
        key = tuple((f.command, f.param1, f.lat, f.lon) for f in fi)
        if key == self.fence_key:
            return
        self.fence_key = key
        try:
            regs, _ret = regions(fi, lambda lat, lon: self._to_map(lat, lon, origin))
        except ValueError as e:
            nav.rejected["fence_malformed"] += 1
            log.warning("fence refused: %s", e, extra={"key": ("fence_bad",)})
            return
        if not nav.map_ready:
            grid = fence_grid(regs, nav.cfg.map.resolution_m, nav.cfg.map.fence_margin_m)
            if grid is None:
                log.warning("fence: no inclusion region, so no map can be made of it (map.file is empty)",
                            extra={"key": ("fence_nomap",)})
                return
            nav._install_map(grid)
            nav._warm_up()
            nav.map_ready = True
            log.info("map: %d x %d cells of %.2f m from the fence's inclusion regions", grid.width, grid.height,
                     grid.resolution, extra={"key": ("fence_map",)})
        mask = fence_mask(nav.grid, regs) & ~nav.grid.occupied
        nav.core.set_fence(mask)
        nav.counters["fence_updates"] += 1
        self.fence_regions = len(regs)
        log.info("fence: %d regions (%d inclusion, %d exclusion), %d map cells forbidden", len(regs),
                 sum(r.inclusion for r in regs), sum(not r.inclusion for r in regs), int(mask.sum()),
                 extra={"key": ("fence", key), "fields": {"event": "fence", "regions": len(regs),
                                                          "cells": int(mask.sum())}})

    def retry_pending(self) -> None:
        """A fence kept for want of the EKF origin, once the origin is known."""
        if self.fence_pending is not None and self.nav.link.state.ekf_origin is not None:
            self.on_fence(self.fence_pending, None)

    # -- mission ----------------------------------------------------------------------------
    def follow_mission(self) -> None:
        """Download the autopilot's mission and drive its waypoints in order."""
        if not hasattr(self.nav.link, "request_mission"):
            log.warning("mission following needs the ArduPilot link", extra={"key": ("mission_px4",)})
            return
        log.info("mission: downloading from the autopilot", extra={"key": ("mission_dl",)})
        self.nav.link.request_mission()

    def on_mission(self, items, error) -> None:
        nav = self.nav
        if error is not None:
            log.warning("mission: %s", error, extra={"key": ("mission_error",)})
            return
        origin = nav.link.state.ekf_origin
        if origin is None:
            log.warning("mission: the EKF origin is not known yet: asked again in 2 s", extra={"key": ("mission_origin",)})
            if nav._loop is not None:
                nav._loop.call_later(2.0, self.follow_mission)
            return
        wps = []
        for m in items[1:]:                       # item 0 is home, as ArduPilot stores it
            if int(m.command) != NAV_WAYPOINT:
                nav.counters["mission_items_skipped"] += 1
                continue
            wps.append((int(m.seq), *self._to_map(m.x / 1e7, m.y / 1e7, origin)))
        self.mission = wps
        self.mission_total = len(items)
        log.info("mission: %d waypoints (of %d items)", len(wps), len(items),
                 extra={"key": ("mission", len(items)), "fields": {"event": "mission", "waypoints": len(wps)}})
        self.next(None)

    def next(self, reached: int | None) -> None:
        """Report the waypoint reached, and drive to the next one (or end the mission)."""
        if reached is not None:
            self.mission = self.mission[1:]
            self.mission_reached.append(reached)
        current = self.mission[0][0] if self.mission else self.mission_total
        self.nav.link.send_mission_progress(current, self.mission_total, reached)
        if reached is not None:
            log.info("mission: waypoint %d reached", reached, extra={"key": ("wp", reached)})
        if not self.mission:
            if reached is not None:
                log.info("mission complete", extra={"key": ("mission_done",)})
            return
        seq, x, y = self.mission[0]
        if not self.nav._set_goal(x, y, f"mission waypoint {seq}"):
            self.mission = []

    def arrived(self) -> None:
        """The rover reached its goal: if it was a mission waypoint, the next one."""
        if self.mission:
            self.next(self.mission[0][0])

    def stop(self) -> None:
        if self.mission:
            log.info("mission stopped: an operator's goal replaces it", extra={"key": ("mission_stop",)})
            self.mission = []

    def status(self) -> dict | None:
        if not self.mission_total:
            return None
        return {"current": self.mission[0][0] if self.mission else None, "total": self.mission_total,
                "reached": list(self.mission_reached)}
