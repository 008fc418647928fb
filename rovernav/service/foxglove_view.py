"""Foxglove live view and MCAP recording of the navigation state (foxglove-sdk, optional).

One adapter for ``rovernav run``, ``rovernav sim`` and ``rovernav demo``: the same channels go
to a Foxglove WebSocket server (``--foxglove [HOST:]PORT``, loopback by default) and/or an MCAP
file (``--record FILE.mcap``). Channels (docs/foxglove.md):

- ``/map`` Grid: the working map (0 free, 100 loaded-map obstacle, 60 sensed), 1 Hz and on change;
- ``/path`` SceneUpdate: the global path, on every plan;
- ``/tf`` FrameTransform ``map`` -> ``base_link``: the rover's pose;
- ``/tracks`` SceneUpdate: confirmed tracks as discs, and their predicted discs 1, 2 and 3 s on;
- ``/dwa`` SceneUpdate: the chosen DWA trajectory and the end points of the admissible samples;
- ``/scan`` LaserScan (``base_link``, from the sensor's mount) when a scan comes in;
- ``/status`` Log: every state transition with its reason;
- ``/gps`` LocationFix: the pose through the EKF origin, when one is known;
- recording also: ``/mavlink/setpoint`` (every velocity setpoint sent), ``/inputs/pose``,
  ``/inputs/detections``, ``/inputs/scan``, ``/inputs/goal`` (JSON, as received).

Log times are vehicle time (the autopilot's boot clock; simulation time in ``rovernav sim``).
"""

from __future__ import annotations

import math

import numpy as np

FREE, SENSED, OCCUPIED = 0, 60, 100


def parse_hostport(text: str) -> tuple[str, int]:
    """``PORT`` or ``HOST:PORT`` (loopback when no host is given)."""
    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"expected [HOST:]PORT, got {text!r}") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"port out of range: {p}")
    return (host or "127.0.0.1"), p


def _ns(t: float) -> int:
    return max(int(round(t * 1e9)), 0)


class FoxgloveView:
    def __init__(self, serve: str | None = None, record: str | None = None) -> None:
        try:
            import foxglove
            from foxglove import channels as ch
            from foxglove import messages as fm
        except ImportError:
            raise ValueError("--foxglove and --record need foxglove-sdk (pip install 'rovernav[foxglove]')") from None
        self.fm = fm
        self.ctx = foxglove.Context()
        self.server = None
        self.mcap = None
        if serve is not None:
            host, port = parse_hostport(serve)
            self.server = foxglove.start_server(name="rovernav", host=host, port=port, context=self.ctx)
        if record is not None:
            self.mcap = foxglove.open_mcap(record, allow_overwrite=True, context=self.ctx)
        c = self.ctx
        self.ch = {"map": ch.GridChannel("/map", context=c), "path": ch.SceneUpdateChannel("/path", context=c),
                   "tf": ch.FrameTransformChannel("/tf", context=c),
                   "tracks": ch.SceneUpdateChannel("/tracks", context=c),
                   "dwa": ch.SceneUpdateChannel("/dwa", context=c), "scan": ch.LaserScanChannel("/scan", context=c),
                   "status": ch.LogChannel("/status", context=c), "gps": ch.LocationFixChannel("/gps", context=c)}
        self.raw = {k: foxglove.Channel(k, message_encoding="json", context=c)
                    for k in ("/mavlink/setpoint", "/inputs/pose", "/inputs/detections", "/inputs/scan", "/inputs/goal")}
        self._grid_key = None
        self._grid_t = -math.inf
        self._n_paths = 0

    @property
    def port(self) -> int | None:
        return self.server.port if self.server is not None else None

    # -- the navigation state ---------------------------------------------------------------
    def update(self, t: float, core, pose, control=None) -> None:
        """Pose, tracks, DWA, and the map and path when they changed. ``pose``: (x, y, yaw)."""
        fm = self.fm
        x, y, yaw = pose
        ts = fm.Timestamp(sec=int(t), nsec=int((t - int(t)) * 1e9))
        self.ch["tf"].log(fm.FrameTransform(timestamp=ts, parent_frame_id="map", child_frame_id="base_link",
                                            translation=fm.Vector3(x=x, y=y, z=0.0), rotation=_quat(fm, yaw)),
                          log_time=_ns(t))
        key = (id(core.nav), core.nav.version)
        if key != self._grid_key or t - self._grid_t >= 1.0 - 1e-6:     # (0.1 s ticks add up to 0.9999...)
            self._grid_key, self._grid_t = key, t
            self.ch["map"].log(self._grid(core, ts), log_time=_ns(t))
        if len(core.paths) != self._n_paths and core.path is not None:
            self._n_paths = len(core.paths)
            pts = [fm.Point3(x=float(a), y=float(b), z=0.05) for a, b in core.path]
            ent = fm.SceneEntity(timestamp=ts, frame_id="map", id="path", lines=[fm.LinePrimitive(
                type=fm.LinePrimitiveLineType.LineStrip, thickness=0.08, points=pts,
                color=fm.Color(r=1.0, g=0.6, b=0.0, a=1.0))])
            self.ch["path"].log(fm.SceneUpdate(entities=[ent]), log_time=_ns(t))
        trk = core.tracker.predict(t)
        cyl = []
        for (px, py), (vx, vy), r in zip(trk.pos, trk.vel, trk.radius):
            for k, alpha in ((0, 0.7), (1, 0.25), (2, 0.15), (3, 0.1)):
                cyl.append(fm.CylinderPrimitive(
                    pose=fm.Pose(position=fm.Vector3(x=float(px + vx * k), y=float(py + vy * k), z=0.25),
                                 orientation=_quat(fm, 0.0)),
                    size=fm.Vector3(x=2 * float(r), y=2 * float(r), z=0.5 if k == 0 else 0.02),
                    color=fm.Color(r=0.9, g=0.1, b=0.1, a=alpha)))
        self.ch["tracks"].log(fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=ts, frame_id="map", id="tracks",
                                                                      cylinders=cyl)]), log_time=_ns(t))
        dwa = getattr(control, "dwa", None) if control is not None else None
        if dwa is not None and len(dwa.trajectory) > 1:
            lines = [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=0.05,
                                      points=[fm.Point3(x=float(a), y=float(b), z=0.1) for a, b, _ in dwa.trajectory],
                                      color=fm.Color(r=0.0, g=0.8, b=0.2, a=1.0))]
            ends = dwa.ends[dwa.admissible_mask, :2] if dwa.ends is not None else None
            if ends is not None and len(ends):
                seg = []
                for ex, ey in ends:
                    seg += [fm.Point3(x=x, y=y, z=0.05), fm.Point3(x=float(ex), y=float(ey), z=0.05)]
                lines.append(fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineList, thickness=0.01, points=seg,
                                              color=fm.Color(r=0.3, g=0.5, b=1.0, a=0.3)))
            self.ch["dwa"].log(fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=ts, frame_id="map", id="dwa",
                                                                       lines=lines)]), log_time=_ns(t))

    def _grid(self, core, ts):
        fm = self.fm
        g = core.nav.base
        data = np.where(g.occupied, OCCUPIED, np.where(core.nav.sensed | core.nav.points_marked, SENSED, FREE))
        return fm.Grid(timestamp=ts, frame_id="map",
                       pose=fm.Pose(position=fm.Vector3(x=g.origin[0], y=g.origin[1], z=0.0), orientation=_quat(fm, 0.0)),
                       column_count=g.width, cell_size=fm.Vector2(x=g.resolution, y=g.resolution),
                       row_stride=g.width, cell_stride=1,
                       fields=[fm.PackedElementField(name="occupancy", offset=0,
                                                     type=fm.PackedElementFieldNumericType.Uint8)],
                       data=data.astype(np.uint8).tobytes())

    def scan(self, t: float, scan, mount=(0.0, 0.0, 0.0)) -> None:
        fm = self.fm
        ts = fm.Timestamp(sec=int(t), nsec=int((t - int(t)) * 1e9))
        r = np.where(np.isfinite(scan.ranges), scan.ranges, 0.0)
        frame = "base_link" if scan.frame == "base_link" else "map"
        self.ch["scan"].log(fm.LaserScan(timestamp=ts, frame_id=frame,
                                         pose=fm.Pose(position=fm.Vector3(x=mount[0], y=mount[1], z=0.2),
                                                      orientation=_quat(fm, mount[2])),
                                         start_angle=float(scan.angles[0]), end_angle=float(scan.angles[-1]),
                                         ranges=[float(v) for v in r]), log_time=_ns(t))

    def status(self, t: float, state: str, reason: str) -> None:
        fm = self.fm
        level = fm.LogLevel.Error if state == "fault" else fm.LogLevel.Warning if state == "holding" else fm.LogLevel.Info
        self.ch["status"].log(fm.Log(timestamp=fm.Timestamp(sec=int(t), nsec=int((t - int(t)) * 1e9)), level=level,
                                     message=f"{state}: {reason}", name="rovernav"), log_time=_ns(t))

    def gps(self, t: float, lat: float, lon: float, alt: float, yaw_enu: float) -> None:
        fm = self.fm
        self.ch["gps"].log(fm.LocationFix(timestamp=fm.Timestamp(sec=int(t), nsec=int((t - int(t)) * 1e9)),
                                          frame_id="base_link", latitude=lat, longitude=lon, altitude=alt,
                                          heading=(math.pi / 2 - yaw_enu) % (2 * math.pi)), log_time=_ns(t))

    def raw_in(self, topic: str, t: float, obj) -> None:
        """A JSON record on one of the raw channels (``/mavlink/setpoint``, ``/inputs/...``)."""
        self.raw[topic].log(obj, log_time=_ns(t))

    def close(self) -> None:
        if self.mcap is not None:
            self.mcap.close()
            self.mcap = None
        if self.server is not None:
            self.server.stop()
            self.server = None


def _quat(fm, yaw: float):
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
