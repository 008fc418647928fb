"""The service's log: the standard :mod:`logging` module, one line per event with its reason.

- Text (default): ``LEVEL logger: message``. Under systemd (``JOURNAL_STREAM`` or
  ``INVOCATION_ID`` in the environment) every line starts with its syslog priority as
  sd-daemon(3) defines the prefixes (``<3>`` error, ``<4>`` warning, ``<6>`` info, ``<7>``
  debug), so ``journalctl -p warning -u rovernav`` shows what matters; journald adds the time.
- ``--log-format json``: one JSON object per line (``t``, ``level``, ``logger``, ``msg`` and
  the record's ``fields``), for machines.
- Repeats are rate-limited: a record with the same ``key`` (default: its logger, level and
  message template) is let through at most once per ``interval_s``; the next one that passes
  says how many were suppressed. No per-cycle spam, and nothing is lost silently.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time

PRIORITY = {logging.CRITICAL: 2, logging.ERROR: 3, logging.WARNING: 4, logging.INFO: 6, logging.DEBUG: 7}


def under_systemd(env=os.environ) -> bool:
    return "JOURNAL_STREAM" in env or "INVOCATION_ID" in env


class TextFormatter(logging.Formatter):
    def __init__(self, journal: bool, with_time: bool) -> None:
        super().__init__()
        self.journal, self.with_time = journal, with_time

    def format(self, record: logging.LogRecord) -> str:
        msg = f"{record.levelname} {record.name}: {record.getMessage()}"
        if getattr(record, "suppressed", 0):
            msg += f" ({record.suppressed} similar suppressed)"
        if record.exc_info:
            msg += " | " + self.formatException(record.exc_info).replace("\n", " | ")
        if self.with_time:
            msg = f"{self.formatTime(record, '%Y-%m-%dT%H:%M:%S')} {msg}"
        if self.journal:
            msg = f"<{PRIORITY.get(record.levelno, 6)}>{msg}"
        return msg


class JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        out = {"t": round(record.created, 3), "level": record.levelname.lower(), "logger": record.name,
               "msg": record.getMessage()}
        fields = getattr(record, "fields", None)
        if isinstance(fields, dict):
            out.update(fields)
        if getattr(record, "suppressed", 0):
            out["suppressed"] = record.suppressed
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str)


class RateLimit(logging.Filter):
    """At most one record per key and ``interval_s``; counts the ones held back."""

    def __init__(self, interval_s: float = 5.0, clock=time.monotonic) -> None:
        super().__init__()
        self.interval = interval_s
        self.clock = clock
        self._last: dict = {}
        self._held: dict = {}

    def filter(self, record: logging.LogRecord) -> bool:
        key = getattr(record, "key", None) or (record.name, record.levelno, record.msg)
        now = self.clock()
        last = self._last.get(key)
        if last is not None and now - last < self.interval:
            self._held[key] = self._held.get(key, 0) + 1
            return False
        self._last[key] = now
        record.suppressed = self._held.pop(key, 0)
        if len(self._last) > 4096:            # bounded: forget the oldest keys
            for k in sorted(self._last, key=self._last.get)[:2048]:
                self._last.pop(k, None)
                self._held.pop(k, None)
        return True


def setup(level: str = "INFO", fmt: str = "text", stream=None, interval_s: float = 5.0) -> logging.Handler:
    """Configure the ``rovernav`` loggers (idempotent: replaces the handler it installed before)."""
    root = logging.getLogger("rovernav")
    for h in list(root.handlers):
        if getattr(h, "_rovernav", False):
            root.removeHandler(h)
    h = logging.StreamHandler(stream or sys.stderr)
    h._rovernav = True
    journal = under_systemd()
    h.setFormatter(JsonFormatter() if fmt == "json" else TextFormatter(journal, with_time=not journal))
    h.addFilter(RateLimit(interval_s))
    root.addHandler(h)
    root.setLevel(level.upper())
    root.propagate = False
    return h
