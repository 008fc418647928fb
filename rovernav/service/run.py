"""``rovernav run --config FILE``: start the service until SIGINT/SIGTERM."""

from __future__ import annotations

import asyncio
import signal

from rovernav.service.config import load_config
from rovernav.service.navigator import Navigator
from rovernav.service.notify import Notifier


async def _main(cfg_path: str, goal: tuple[float, float] | None = None) -> int:
    cfg = load_config(cfg_path)
    notifier = Notifier()
    nav = Navigator(cfg, notify=notifier)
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
    return 0


def main(cfg_path: str, goal=None) -> int:
    return asyncio.run(_main(cfg_path, goal))
