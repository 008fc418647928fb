"""Zenoh adapter: one session from config, JSON publishers, subscribers and queryables.

Keys (``rovernav/<vehicle>/...``, schemas in docs/messages.md): publishes ``pose``, ``path``,
``tracks``, ``cmd``, ``status``; subscribes ``obstacles/detections``, ``scan``, ``goal`` and ``command``; declares the
liveliness token ``alive``; answers queryables ``status`` and ``config``. Callbacks run on Zenoh's
threads: the service passes functions that post into its event loop.
"""

from __future__ import annotations

import json
import math

import zenoh

from rovernav.service.config import ZenohConfig

TOPICS_OUT = ("pose", "path", "tracks", "cmd", "status")


def _finite(o):
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def to_json(o) -> str:
    """JSON text of ``o`` with every non-finite float as null (JSON has no NaN or infinity).
    Nearly every message is finite throughout: it is encoded as it is, and only one that is
    not is walked and cleaned (the same text either way)."""
    try:
        return json.dumps(o, allow_nan=False)
    except ValueError:
        return json.dumps(_finite(o))


def make_config(zc: ZenohConfig) -> zenoh.Config:
    if zc.config_file:
        return zenoh.Config.from_file(zc.config_file)
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(zc.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(zc.multicast_scouting)))
    conf.insert_json5("connect/endpoints", json.dumps(list(zc.connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(zc.listen)))
    return conf


class ZenohLink:
    def __init__(self, zc: ZenohConfig, vehicle: str, *, on_detections, on_goal, status_fn, config_fn,
                 on_scan=None, on_command=None) -> None:
        self.prefix = f"rovernav/{vehicle}"
        self.session = zenoh.open(make_config(zc))
        self.pubs = {t: self.session.declare_publisher(f"{self.prefix}/{t}") for t in TOPICS_OUT}
        self.subs = [
            self.session.declare_subscriber(f"{self.prefix}/obstacles/detections",
                                            lambda s: on_detections(bytes(s.payload.to_bytes()))),
            self.session.declare_subscriber(f"{self.prefix}/goal", lambda s: on_goal(bytes(s.payload.to_bytes()))),
        ]
        if on_command is not None:
            self.subs.append(self.session.declare_subscriber(f"{self.prefix}/command",
                                                             lambda s: on_command(bytes(s.payload.to_bytes()))))
        if on_scan is not None:
            self.subs.append(self.session.declare_subscriber(f"{self.prefix}/scan",
                                                             lambda s: on_scan(bytes(s.payload.to_bytes()))))
        self.queryables = [
            self.session.declare_queryable(f"{self.prefix}/status",
                                           lambda q: q.reply(q.key_expr, to_json(status_fn()))),
            self.session.declare_queryable(f"{self.prefix}/config",
                                           lambda q: q.reply(q.key_expr, to_json(config_fn()))),
        ]
        self.token = self.session.liveliness().declare_token(f"{self.prefix}/alive")

    def publish(self, topic: str, obj: dict) -> None:
        try:
            self.pubs[topic].put(to_json(obj))
        except Exception:          # a closed session during shutdown: nothing to publish to
            pass

    def close(self) -> None:
        for x in self.subs + self.queryables:
            try:
                x.undeclare()
            except Exception:
                pass
        try:
            self.token.undeclare()
        except Exception:
            pass
        self.session.close()
