"""The service's state file (``state.file``): what a restart must not lose.

- **The active goal**, so that a service restarted after a crash (systemd's
  ``Restart=on-failure``) drives on to it without an operator (``state.resume_max_age_s``).
- **The vehicle's measured response**: the stop lags measured on its stops and slow-downs
  (:class:`rovernav.control.kinematics.StopResponse`). Without it every run starts untold,
  and the lag is known only after a few slow-downs, about 12 s into a drive on ArduPilot's skid
  frame: after the walker who came at 10 s. The record is kept with what it was measured
  against (its *basis*: the autopilot, the steering, the deceleration the lag is read against
  and the autopilot's speed-loop tuning, ``SPEED_LOOP_PARAMS``): a vehicle whose speed loop was
  retuned, as the stop lag warning advises, is measured again rather than handed its old lag.

One JSON object, written atomically (a temporary file, then ``os.replace``)::

    {"goal": [x, y] | null, "wall_time": <when the goal was written>,
     "vehicle": {"basis": {...}, "stop_response": {...}, "wall_time": <when measured>}}

A file that cannot be read is moved aside (``<file>.unreadable``) before the first write, so
nothing in it is lost, and said in the log.
"""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path


class StateFile:
    def __init__(self, path: str | os.PathLike, *, clock=time.time) -> None:
        self.path = Path(path)
        self.clock = clock
        self.problem = ""                 # why the file as found could not be used ("" when fine)
        self._doc = self._read()

    def _read(self) -> dict:
        try:
            doc = json.loads(self.path.read_text(encoding="utf-8"))
            if not isinstance(doc, dict):
                raise ValueError(f"not a JSON object but {type(doc).__name__}")
            return doc
        except FileNotFoundError:
            return {}
        except (OSError, ValueError, UnicodeDecodeError) as e:
            self.problem = f"{self.path}: unreadable ({e}); moved aside to {self.path.name}.unreadable"
            try:
                os.replace(self.path, self.path.with_name(self.path.name + ".unreadable"))
            except OSError as e2:
                self.problem += f" (could not be: {e2})"
            return {}

    # -- the goal ---------------------------------------------------------------------------
    def goal(self, max_age_s: float) -> tuple[float, float] | None:
        """The goal written within ``max_age_s`` of wall time, or None."""
        try:
            g, t = self._doc.get("goal"), float(self._doc["wall_time"])
            if g is None or not (0.0 <= self.clock() - t <= max_age_s):
                return None
            x, y = float(g[0]), float(g[1])
            return (x, y) if math.isfinite(x) and math.isfinite(y) else None
        except (ValueError, KeyError, TypeError, IndexError):
            return None

    def set_goal(self, goal: tuple[float, float] | None) -> None:
        self._doc["goal"] = list(goal) if goal else None
        self._doc["wall_time"] = self.clock()
        self.write()

    # -- the vehicle's measured response ----------------------------------------------------
    def vehicle(self, basis: dict) -> tuple[dict | None, str]:
        """(the stop response record measured against ``basis``, what was found): the record
        is None when there is none, or when it was measured against another basis (the text
        names what changed), or is not one."""
        rec = self._doc.get("vehicle")
        if rec is None:
            return None, "no vehicle response kept yet"
        if not isinstance(rec, dict) or not isinstance(rec.get("basis"), dict) \
                or not isinstance(rec.get("stop_response"), dict):
            return None, "the vehicle response kept is not one (ignored)"
        changed = basis_changes(rec["basis"], basis)
        if changed:
            return None, f"kept for another vehicle set-up ({'; '.join(changed)})"
        when = rec.get("wall_time")
        age = ""
        if isinstance(when, (int, float)) and math.isfinite(when):
            age = time.strftime(", %Y-%m-%d %H:%M UTC", time.gmtime(when))
        return rec["stop_response"], f"{self.path}{age}"

    def set_vehicle(self, basis: dict, stop_response: dict) -> None:
        self._doc["vehicle"] = {"basis": basis, "stop_response": stop_response, "wall_time": self.clock()}
        self.write()

    def write(self) -> None:
        """Raises OSError (the caller counts and reports it)."""
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(self._doc, f)
        os.replace(tmp, self.path)


def basis_changes(was: dict, now: dict) -> list[str]:
    """What differs between two bases, one text per key ("ATC_SPEED_P 0.1 -> 0.2"); numbers
    within 1e-6 are equal (the autopilot's float32 parameters)."""
    out = []
    for key in sorted(set(was) | set(now)):
        a, b = was.get(key), now.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += [f"{key}.{c}" for c in basis_changes(a, b)]
        elif not _same(a, b):
            out.append(f"{key} {_show(a)} -> {_show(b)}")
    return out


def _same(a, b) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool) and not isinstance(b, bool):
        return abs(float(a) - float(b)) <= 1e-6 * max(1.0, abs(float(a)))
    return a == b


def _show(v) -> str:
    return "unset" if v is None else (f"{v:g}" if isinstance(v, float) else str(v))
