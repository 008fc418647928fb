"""``rovernav run --config FILE``: start the service until SIGINT/SIGTERM."""

from __future__ import annotations

import asyncio
import logging
import signal

from rovernav.service import logs
from rovernav.service.config import load_config
from rovernav.service.navigator import Navigator
from rovernav.service.notify import Notifier


log = logging.getLogger("rovernav.service")


async def _main(cfg_path: str, goal: tuple[float, float] | None = None, foxglove: str | None = None,
                record: str | None = None) -> int:
    cfg = load_config(cfg_path)
    from rovernav import __version__
    v, p = cfg.vehicle, cfg.perception
    log.info("rovernav %s starting: vehicle %s (%s, %s steering), MAVLink %s, map %s, planner %s, DWA %s, "
             "perception: detections, %s%s", __version__, v.name, v.autopilot, v.steering, v.mavlink, cfg.map.file,
             cfg.planner.planner, cfg.dwa.mode, "scan" if p.scan else "no scan",
             f", proximity {p.proximity}" if p.proximity != "off" else "")
    notifier = Notifier()
    view = None
    if foxglove is not None or record is not None:
        from rovernav.service.foxglove_view import FoxgloveView
        view = FoxgloveView(foxglove, record)
        if view.port is not None:
            log.info("Foxglove live view on ws://%s:%d (docs/foxglove.md)", foxglove.rpartition(":")[0] or "127.0.0.1",
                     view.port)
        if record:
            log.info("recording to %s", record)
    nav = Navigator(cfg, notify=notifier, view=view)
    log.info("ready: kernels loaded, waiting for the vehicle")
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    if goal is not None:
        import json
        loop.call_later(0.0, nav._on_goal, json.dumps({"x": goal[0], "y": goal[1]}).encode())
    try:
        await nav.run(stop)
    finally:
        notifier.stopping()
        if view is not None:
            view.close()
        log.info("stopped (state %s: %s)", nav.state, nav.reason)
    return 0


def main(cfg_path: str, goal=None, log_level: str = "INFO", log_format: str = "text", foxglove: str | None = None,
         record: str | None = None) -> int:
    logs.setup(log_level, log_format)
    return asyncio.run(_main(cfg_path, goal, foxglove, record))
