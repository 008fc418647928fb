"""What the vehicle really does with a (speed, yaw rate) command (pure: time is an argument).

:class:`TurnResponse` compares the commands sent with the motion measured afterwards:

- **Yaw-rate gain (cars).** ArduPilot Rover's turn-rate loop for a car is dominated by its
  feed-forward (ATC_STR_RAT_FF), and its motor library scales the steering only above
  MOT_SPD_SCA_BASE (1 m/s), so below that the achieved yaw rate falls short of the demand: on
  the real firmware, 0.21 rad/s for 0.4 at 0.5 m/s (``python -m sitl.probe``). A DWA that plans
  arcs the car does not drive ends up beside its path, slows down, and the shortfall grows with
  the lower speed. The monitor estimates achieved / sent per speed band (the sent rate seen
  through the response lag, only while the steering is not at full lock) and :meth:`command` scales the
  yaw rate sent so that the arc planned is the arc driven (at most ``max_boost`` times, never beyond w_max, never below the plan).
  Below ``SCALE_BASE`` (1 m/s) the steering is proportional to the demand and the yaw rate to
  the speed times the steering, so there the gain is proportional to the speed: it is learned
  per band as gain / speed, and the band's value times the speed is the gain at that speed
  (one band spans 4x in speed, 0.05-0.2 m/s: a band-wide gain boosted a creeping car's demand
  by its band's mean, and in a passage just wider than the car it drifted into the wall).
- **Stopping (every vehicle).** :class:`StopResponse` measures how far the vehicle rolls after
  a stop command, beyond what its deceleration limit gives (the firmware's car: 0.36 s x v
  beyond v^2 / 2 at 1 m/s^2; the stub with the firmware's fitted response against a navigator's
  dec_v = 1.5: 0.6-0.75 s), and how far it drives beyond a falling demand on every slow-down
  (:class:`SlowdownLag`; the firmware's skid frame, which the DWA never stops from speed: 0.24-0.26
  s). Unmodelled, the DWA, which re-decides every period on the arcs it
  predicts, came to rest about 0.3 m later than it planned and met crossing movers. The
  configured stop lag (``limits.stop_lag_s``) is modelled by the DWA's rollouts (every slow-down
  lags its demand by it) and the goal approach; a measured lag above both it (by 0.1 s) and
  ``STOP_REF_S`` is reported (:meth:`StopResponse.warnings`) with the value to configure, and
  counts in the separation rule (the core), in the rollouts only with ``adopt_stop_lag``.
- **Kinematics mismatch.** A turn in place that never turns means a car configured as skid;
  turning tighter than the configured turning radius means a skid-steer vehicle configured as
  a car. Both are reported by :meth:`warnings` (the service puts them on its status and log).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rovernav.control.dwa import RobotLimits, ramp_step, stoppable_speed

BANDS = (0.05, 0.2, 0.4, 0.7, 1.0, math.inf)     # |v| band edges, m/s
# s: a measured stop lag up to this is not warned about, nor counted in the separation rule (the
# stub's generic rover, lag_s 0.1 s, reads 0.05-0.08 s on its slow-downs). It was
# 0.4, which left the firmware's skid (0.23 s) unwarned, and untold it drove into a walker's way
STOP_REF_S = 0.15
SCALE_BASE = 1.0     # m/s: ArduPilot's MOT_SPD_SCA_BASE default; below it the gain goes with the speed


def _mid(b: int) -> float:
    return 0.5 * (BANDS[b] + BANDS[b + 1]) if math.isfinite(BANDS[b + 1]) else BANDS[b]


@dataclass
class _Held:
    v: float = 0.0
    w: float = 0.0
    since: float = -math.inf


class TurnResponse:
    def __init__(self, limits: RobotLimits, *, compensate: bool = True, settle_s: float = 0.6,
                 alpha: float = 0.03, max_boost: float = 10.0, mismatch_s: float = 1.5,
                 min_samples: int = 20, pool: bool = False) -> None:
        self.limits = limits
        self.pool = pool
        self.compensate = compensate and limits.is_car
        self.settle_s = settle_s
        self.alpha = alpha
        self.max_boost = max_boost
        self.mismatch_s = mismatch_s
        self.min_samples = min_samples
        self.gain = [1.0] * (len(BANDS) - 1)
        self.samples = [0] * (len(BANDS) - 1)
        self._held = _Held()
        self._lag_w = 0.0                 # the sent yaw rate through the vehicle's response lag
        self.demand = 0.0                 # the autopilot's own yaw-rate demand (ramped; :meth:`rollout_w`)
        self._last_t: float | None = None
        self._no_turn_since: float | None = None
        self._tight_since: float | None = None
        self.mismatch = ""

    @staticmethod
    def _band(v: float) -> int:
        a = abs(v)
        for i, edge in enumerate(BANDS[1:]):
            if a < edge:
                return i
        return len(BANDS) - 2

    def command(self, v: float, w: float) -> float:
        """The yaw rate to send for the planned (v, w). With ``pool``, a band not learned yet below
        ``SCALE_BASE`` takes the gain per m/s of the bands that are (weighted by their samples):
        there the gain per m/s is one quantity across the bands (the motor library's scaling;
        the firmware's car: 0.96-1.19 1/m over 0.12-0.7 m/s), and a car that had learned only
        its slow turns asked for -0.4 rad/s at 0.5 m/s and got -0.18 (narrow seed 3 with the
        firmware's response: it ran wide in a bend toward the wall). Off by default
        (``CoreConfig.yaw_rate_pool``): not proven on the firmware."""
        if not self.compensate or abs(v) < BANDS[0] or w == 0.0:
            return w
        g = self._learned_gain(v, self.pool)
        if g is None:
            return w
        return max(min(w / g, self.limits.w_max), -self.limits.w_max)

    def _learned_gain(self, v: float, pooled: bool) -> float | None:
        """The gain at speed v, within [1 / max_boost, 1]: its band's where learned, else with
        ``pooled`` (below SCALE_BASE) the learned bands' gain per m/s weighted by their
        samples; None where neither is."""
        b = self._band(v)
        if self.samples[b] >= self.min_samples:
            g = self._gain_at(b, abs(v))
        elif pooled and BANDS[b + 1] <= SCALE_BASE:
            pool = [i for i in range(len(self.gain)) if BANDS[i + 1] <= SCALE_BASE and self.samples[i] >= self.min_samples]
            if not pool:
                return None
            n = sum(self.samples[i] for i in pool)
            g = sum(self.gain[i] * self.samples[i] for i in pool) / n * abs(v)
        else:
            return None
        return min(max(g, 1.0 / self.max_boost), 1.0)

    def _gain_at(self, b: int, speed: float) -> float:
        """The learned gain of band ``b`` at ``speed`` (below SCALE_BASE it goes with the speed)."""
        return self.gain[b] * speed if BANDS[b + 1] <= SCALE_BASE else self.gain[b]

    def observe(self, t: float, sent_v: float, sent_w: float, meas_v: float, meas_w: float) -> None:
        """One pose: ``sent_*`` is the command in effect (as sent), ``meas_*`` the measured motion."""
        h = self._held
        if abs(sent_v - h.v) > 0.05 + 0.1 * abs(h.v) or abs(sent_w - h.w) > 0.05 + 0.15 * abs(h.w):
            self._held = h = _Held(sent_v, sent_w, t)
        steady = t - h.since >= self.settle_s
        lim = self.limits
        dt = 0.0 if self._last_t is None else min(max(t - self._last_t, 0.0), 0.5)
        self._last_t = t
        # ArduPilot ramps its turn-rate demand toward the one sent at ATC_STR_ACC_MAX (the
        # navigator's acc_w / dec_w, read at link-up)
        _, self.demand = ramp_step(0.0, self.demand, 0.0, sent_w, lim, dt)
        self._lag_w += (sent_w - self._lag_w) * (1.0 - math.exp(-dt / self.settle_s * 2.0))
        # the gain: measured yaw rate against the sent one seen through the response lag, where
        # the car moves, turns one way, and its steering is not at full lock (there the
        # shortfall is the turning radius, not the loop's gain)
        lw = self._lag_w
        if self.limits.is_car and abs(meas_v) >= BANDS[0] and abs(lw) >= 0.08 and lw * sent_w > 0 \
                and abs(meas_w) < 0.85 * abs(meas_v) / lim.min_turn_radius:
            r = min(max(meas_w / lw, 0.0), 1.5)
            b = self._band(meas_v)
            if BANDS[b + 1] <= SCALE_BASE:
                r /= abs(meas_v)                   # gain per m/s (see the module doc)
            if self.samples[b]:
                self.gain[b] += self.alpha * (r - self.gain[b])
            else:
                self.gain[b] = r
            self.samples[b] += 1
        # a turn in place asked for and not happening: a car
        if steady and abs(sent_v) < 0.02 and abs(sent_w) >= 0.3 and abs(meas_w) < 0.05 and abs(meas_v) < 0.05:
            self._no_turn_since = h.since if self._no_turn_since is None else self._no_turn_since
            if t - self._no_turn_since >= self.mismatch_s and not lim.is_car:
                self.mismatch = ("a commanded turn in place did not turn the vehicle: it looks like a car "
                                 "(set vehicle.steering = \"car\" and vehicle.min_turn_radius_m)")
        else:
            self._no_turn_since = None
        # turning tighter than a car's radius: skid-steer
        if lim.is_car and abs(meas_w) > 1.5 * abs(meas_v) / lim.min_turn_radius + 0.15:
            self._tight_since = t if self._tight_since is None else self._tight_since
            if t - self._tight_since >= self.mismatch_s:
                self.mismatch = (f"the vehicle turns at {abs(meas_w):.2f} rad/s at {abs(meas_v):.2f} m/s, tighter "
                                 f"than min_turn_radius_m = {lim.min_turn_radius}: it looks skid-steer")
        else:
            self._tight_since = None

    def rollout_w(self, v: float, w: float) -> float | None:
        """The yaw rate a car's rollouts start their ramp from, where it is not the measured
        ``w`` (None otherwise): a car at full lock whose autopilot demand is beyond the lock
        (near the limit the demand sent saturates at w_max, see ``LocalController._steer``)
        keeps the lock until its demand, ramped at dec_w, has come back down to the lock, so a
        rollout that straightens starts from the measured rate plus that headroom. The lock's
        demand is the lock's yaw rate over the gain (learned, or the pooled gain per m/s below
        SCALE_BASE; 1 where nothing is learned). The real firmware's car, stopped from full
        lock at 1.0 / 0.6 m/s with 1.5 rad/s demanded, turned on by 0.49-0.51 / 0.29 rad; rolled
        out from this, 0.40 / 0.29 rad, from the measured rate 0.20 / 0.07 rad
        (tests/test_firmware.py). The stub with the firmware's response, stopped so in noreverse
        seed 143 0.3 m from a wall by a stop predicted clear, coasted into it."""
        lim = self.limits
        if not lim.is_car or abs(v) < BANDS[0] or w * self.demand <= 0.0:
            return None
        lock = abs(v) / lim.min_turn_radius
        if abs(w) < 0.9 * lock:
            return None
        g = self._learned_gain(v, True) or 1.0
        headroom = abs(self.demand) - min(lock / g, lim.w_max)
        if headroom <= 0.0:
            return None
        return math.copysign(abs(w) + headroom, w)

    def warnings(self) -> list[str]:
        return [self.mismatch] if self.mismatch else []

    def status(self) -> dict:
        return {"steering": self.limits.steering,
                "min_turn_radius_m": self.limits.min_turn_radius if self.limits.is_car else None,
                # achieved / sent at each band's middle speed
                "yaw_rate_gain": {f"{BANDS[i]:g}-{BANDS[i + 1]:g}": round(self._gain_at(i, _mid(i)), 3)
                                  for i in range(len(self.gain)) if self.samples[i]},
                "compensating": self.compensate}


@dataclass
class SlowdownLag:
    """The speed loop's lag, measured on every slow-down, not only on full stops.

    A speed that follows its demand with a first-order lag tau (tau v' = v_d - v) satisfies, over
    any stretch of time, exactly: the integral of (v - v_d) = tau (v(t0) - v(t1)). So each
    slow-down (the demand falling while the vehicle moves at ``min_speed`` or more) measures
    tau as the distance it drove beyond its demand divided by the speed it lost, whatever the
    demand's profile. The demand here is what was sent, ramped down at ``limits.dec_v`` (what
    the autopilot does with a step, and what the rollouts already predict); a pure delay reads
    about the same. A slow-down ends when the speed has caught up with the demand (within
    ``tol``), when the demand rises again, or after ``max_s``; it counts when the vehicle lost
    ``min_drop`` m/s or more. (ArduPilot's skid frame brakes with the DWA's demand, ramped a
    period at a time, and never sends a stop from speed, so :class:`StopResponse`'s stops never
    measured it.)"""

    limits: RobotLimits
    min_speed: float = 0.25
    min_drop: float = 0.15
    tol: float = 0.03
    max_s: float = 4.0
    max_gap_s: float = 0.5
    _prev: tuple[float, float, float] | None = field(default=None, init=False)   # t, demand (ramped), speed
    _ep: list | None = field(default=None, init=False)     # [sign, t0, v0, excess] while a slow-down is measured

    def observe(self, t: float, sent_v: float, meas_v: float) -> tuple[float, float, float] | None:
        """One pose; (v0, speed lost, lag) when a slow-down was measured now, else None."""
        prev = self._prev
        if prev is None or not (t - prev[0] <= self.max_gap_s) or t <= prev[0]:
            self._prev, self._ep = (t, sent_v, meas_v), None
            return None
        t0, d0, v0 = prev
        dt = t - t0
        sgn = 1.0 if d0 >= 0.0 else -1.0
        # the demand the autopilot follows: the one sent, ramped down at dec_v
        d = sent_v if sgn * sent_v >= sgn * d0 else sgn * max(sgn * sent_v, sgn * d0 - self.limits.dec_v * dt)
        self._prev = (t, d, meas_v)
        ep = self._ep
        if ep is None:
            if sgn * d < sgn * d0 - 1e-4 and sgn * v0 >= self.min_speed and sgn * sent_v >= 0.0:
                self._ep = ep = [sgn, t0, v0, 0.0]
            else:
                return None
        s = ep[0]
        # (the demand in effect since the last pose was sent then: it ramped from d0 to d over
        # the interval, and the speed went from v0 to meas_v)
        ep[3] += s * 0.5 * (v0 + meas_v - d0 - d) * dt
        rising = s * d > s * d0 + 1e-4
        if abs(meas_v - d) > self.tol and not rising and t - ep[1] < self.max_s:
            return None
        self._ep = None
        lost = s * (ep[2] - meas_v)
        if lost < self.min_drop:
            return None
        return ep[2], lost, max(0.0, ep[3] / lost)


MAX_LAG_S = 5.0        # the largest stop lag a record may hold (limits.stop_lag_s's own bound)
# a stop lag that the vehicle's other measurements do not bear out (StopResponse.lone_stop)
LONE_MIN_OTHERS = 3
LONE_RATIO = 2.0
LONE_GAP_S = 0.2


class StopResponse:
    """The vehicle's stop lag, measured two ways.

    - **Stops:** after each stop command sent from ``min_speed`` or more, the distance rolled
      until it stands; (distance - v0^2 / (2 dec_v)) / v0 is that stop's lag. A stop that is not
      held (a new command before the vehicle stands) is not counted.
    - **Slow-downs** (with the pose's time, :class:`SlowdownLag`): the distance driven beyond a
      falling demand per m/s lost. The DWA brakes a period at a time and rarely sends a stop from
      speed: ArduPilot's skid frame, whose 0.23 s lag put it into a walker's way, never made one.

    :attr:`stop_lag_s` is the larger of the largest of the last ``keep`` stops (a vehicle that
    stops late once may do it again) and the median of the last ``keep`` slow-downs, once
    ``min_slowdowns`` were measured (each reads the loop's noise and the autopilot's overshoot);
    None before any."""

    def __init__(self, limits: RobotLimits, *, min_speed: float = 0.3, stand_speed: float = 0.03,
                 keep: int = 5, warn_margin_s: float = 0.1, min_slowdowns: int = 3) -> None:
        self.slowdown = SlowdownLag(limits)
        self.limits = limits
        self.min_speed = min_speed
        self.stand_speed = stand_speed
        self.keep = keep
        self.warn_margin_s = warn_margin_s
        self.min_slowdowns = min_slowdowns
        self.lags: list[float] = []
        self.slow_lags: list[float] = []
        self.stops = 0
        self.slowdowns = 0
        self.last: tuple[float, float, float] | None = None   # (v0, distance, lag) of the last stop
        self.last_slowdown: tuple[float, float, float] | None = None   # (v0, m/s lost, lag)
        self._stop: list | None = None    # [v0, x, y, distance] while a stop is measured
        self._prev_sent = 0.0

    @property
    def limits(self) -> RobotLimits:
        return self._limits

    @limits.setter
    def limits(self, limits: RobotLimits) -> None:
        self._limits = limits
        self.slowdown.limits = limits

    @property
    def stop_lag_s(self) -> float | None:
        return self._lag(self.lags)

    def _lag(self, stops: list[float]) -> float | None:
        lags = [max(stops)] if stops else []
        if len(self.slow_lags) >= self.min_slowdowns:
            lags.append(sorted(self.slow_lags)[len(self.slow_lags) // 2])
        return max(lags) if lags else None

    @property
    def lone_stop(self) -> tuple[float, float] | None:
        """(lag, median of the others) when the largest stop stands alone: at least
        ``LONE_MIN_OTHERS`` other measurements (stops and slow-downs), whose median it exceeds
        ``LONE_RATIO`` times and by ``LONE_GAP_S`` or more (a slip, a push, a stop on a slope).
        It is kept and counts where it can only slow the rover down (the separation rule); what
        a drive's rollouts adopt leaves it out (:attr:`adoptable_lag_s`). None otherwise."""
        if not self.lags:
            return None
        top = max(self.lags)
        rest = sorted(self.lags)[:-1] + list(self.slow_lags)
        if len(rest) < LONE_MIN_OTHERS:
            return None
        rest.sort()
        k = len(rest)
        med = rest[k // 2] if k % 2 else 0.5 * (rest[k // 2 - 1] + rest[k // 2])
        return (top, med) if top > max(LONE_RATIO * med, med + LONE_GAP_S) else None

    @property
    def adoptable_lag_s(self) -> float | None:
        """:attr:`stop_lag_s` without a :attr:`lone_stop`: the lag the rollouts may adopt."""
        if self.lone_stop is None:
            return self.stop_lag_s
        return self._lag(sorted(self.lags)[:-1])

    def observe(self, sent_v: float, meas_v: float, x: float, y: float, t: float | None = None) -> bool:
        """One pose (``sent_v``: the speed in effect; ``t``: the pose's time, for the slow-downs).
        True when a stop or a slow-down was measured now."""
        slowed = False
        if t is not None and (r := self.slowdown.observe(t, sent_v, meas_v)) is not None:
            self.slow_lags = (self.slow_lags + [r[2]])[-self.keep:]
            self.slowdowns += 1
            self.last_slowdown = r
            slowed = len(self.slow_lags) >= self.min_slowdowns
        return self._observe_stop(sent_v, meas_v, x, y) or slowed

    def _observe_stop(self, sent_v: float, meas_v: float, x: float, y: float) -> bool:
        st, prev = self._stop, self._prev_sent
        self._prev_sent = sent_v
        if st is not None:
            if sent_v != 0.0:
                self._stop = None                         # not held: says nothing
                return False
            st[3] += math.hypot(x - st[1], y - st[2])
            st[1], st[2] = x, y
            if abs(meas_v) > self.stand_speed:
                return False
            v0, d = st[0], st[3]
            lag = max(0.0, (d - v0 * v0 / (2 * self.limits.dec_v)) / v0)
            self.lags = (self.lags + [lag])[-self.keep:]
            self.stops += 1
            self.last = (v0, d, lag)
            self._stop = None
            return True
        if sent_v == 0.0 and prev != 0.0 and abs(meas_v) >= self.min_speed:
            self._stop = [abs(meas_v), x, y, 0.0]
        return False

    def warnings(self) -> list[str]:
        lim = self.limits
        lag = self.stop_lag_s
        if lag is None or lag <= max(lim.stop_lag_s + self.warn_margin_s, STOP_REF_S) + 1e-9:
            return []
        fix = (f"limits.stop_lag_s = {math.ceil(lag * 20) / 20:.2f} makes the local planner predict it (the "
               f"rollouts, and the dynamic window from the demand sent)")
        if self.lags and max(self.lags) >= lag:
            v0, d, _ = self.last
            return [f"the vehicle stops late: {d:.2f} m from {v0:.2f} m/s (dec_v {lim.dec_v:g} gives "
                    f"{v0 * v0 / (2 * lim.dec_v):.2f} m), a stop lag of {lag:.2f} s against limits.stop_lag_s "
                    f"{lim.stop_lag_s:g}: tune the autopilot's speed loop (ATC_SPEED_P/I); {fix}"]
        skid = "" if lim.is_car else " (ArduPilot's skid frame: 0.25; untold, it drove into a walker's way)"
        return [f"the vehicle slows down late: {lag:.2f} s behind its speed demand (median of its last "
                f"{len(self.slow_lags)} slow-downs) against limits.stop_lag_s {lim.stop_lag_s:g}: {fix}{skid}"]

    def record(self) -> dict:
        """What was measured, to keep across restarts (:meth:`restore`): the last ``keep`` stop
        and slow-down lags and the counts."""
        return {"stop_lags_s": [round(x, 4) for x in self.lags], "slowdown_lags_s": [round(x, 4) for x in self.slow_lags],
                "stops": self.stops, "slowdowns": self.slowdowns,
                "last_stop": None if self.last is None else [round(x, 4) for x in self.last],
                "last_slowdown": None if self.last_slowdown is None else [round(x, 4) for x in self.last_slowdown]}

    def restore(self, rec: dict) -> None:
        """Go on from a :meth:`record` of an earlier run on the same vehicle: its lags count as
        this run's (the next ``keep`` measurements replace them). A record that is not one
        raises ValueError and changes nothing."""
        def nums(key, val, what, hi=math.inf, n=None):
            """``val`` as floats in [0, hi] (``n`` of them, when given), else ValueError."""
            if not isinstance(val, list) or (n is not None and len(val) != n) or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and 0.0 <= x <= hi
                    for x in val):
                raise ValueError(f"{key}: not {what}: {val!r}"[:200])
            return [float(x) for x in val]
        lag_text = f"a list of lags in [0, {MAX_LAG_S:g}] s"
        stop = nums("stop_lags_s", rec.get("stop_lags_s", []), lag_text, MAX_LAG_S)[-self.keep:]
        slow = nums("slowdown_lags_s", rec.get("slowdown_lags_s", []), lag_text, MAX_LAG_S)[-self.keep:]
        counts = [rec.get(k, 0) for k in ("stops", "slowdowns")]
        if not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in counts):
            raise ValueError(f"stops / slowdowns: not counts: {counts!r}"[:200])

        def last(key, needed):
            val = rec.get(key)
            return None if val is None and not needed else \
                tuple(nums(key, val, "(from m/s, m or m/s, lag s)", n=3))
        last_stop, last_slow = last("last_stop", bool(stop)), last("last_slowdown", bool(slow))
        self.lags, self.slow_lags = stop, slow
        self.stops, self.slowdowns = max(counts[0], len(stop)), max(counts[1], len(slow))
        self.last, self.last_slowdown = last_stop, last_slow

    def status(self) -> dict:
        lag = self.stop_lag_s
        sd = self.last_slowdown
        return {"stop_lag_s": None if lag is None else round(lag, 3), "stops_measured": self.stops,
                "last_stop": None if self.last is None else
                {"from_mps": round(self.last[0], 3), "distance_m": round(self.last[1], 3), "lag_s": round(self.last[2], 3)},
                "slowdowns_measured": self.slowdowns,
                "last_slowdown": None if sd is None else
                {"from_mps": round(sd[0], 3), "lost_mps": round(sd[1], 3), "lag_s": round(sd[2], 3)}}


# ArduPilot Rover's own limits on what it does with a speed and yaw-rate demand (AR_AttitudeControl)
AUTOPILOT_PARAMS = ("ATC_ACCEL_MAX", "ATC_DECEL_MAX", "ATC_STR_RAT_MAX", "ATC_STR_ACC_MAX", "ATC_STOP_SPEED")
# ... and its speed loop (the speed PID and the brake, AR_AttitudeControl): a stop lag measured on
# the vehicle belongs to that tuning, and is measured again once it changes (the service's state.file)
SPEED_LOOP_PARAMS = ("ATC_SPEED_P", "ATC_SPEED_I", "ATC_SPEED_D", "ATC_SPEED_FF", "ATC_BRAKE")


def autopilot_limits(limits: RobotLimits, params: dict, horizon_s: float) -> tuple[RobotLimits, list[str]]:
    """The configured limits, lowered to what the autopilot itself enforces (ArduPilot Rover:
    ATC_ACCEL_MAX ramps its speed demand, m/s^2, up and down alike unless ATC_DECEL_MAX > 0 sets
    the way down; ATC_STR_RAT_MAX caps the turn rate, deg/s; ATC_STR_ACC_MAX ramps the turn-rate
    demand, deg/s^2, up and down alike (120 by default: 2.09 rad/s^2, below the 3 a navigator
    assumes, so its evasions would turn later than planned); 0: no limit; ATC_STOP_SPEED, m/s,
    raises a car's ``min_speed``: below it the speed loop does not hold a demand). A vehicle whose
    autopilot ramps its speed demand down at 1 m/s^2 cannot stop at the 1.5 m/s^2 a navigator
    assumes: its every stop is half as long again as planned. Only lowered, never raised (the
    vehicle may brake worse than its autopilot allows, not better). A speed that the lowered
    deceleration cannot stop within ``horizon_s`` (the local planner's horizon) is lowered with
    it. ``params``: name -> value, None (or absent) when not known. Returns the limits and a
    note per change (empty: nothing changed)."""
    def val(name):
        v = params.get(name)
        return float(v) if v is not None and math.isfinite(float(v)) and float(v) > 0 else None
    acc, dec, rate = val("ATC_ACCEL_MAX"), val("ATC_DECEL_MAX"), val("ATC_STR_RAT_MAX")
    str_acc = val("ATC_STR_ACC_MAX")
    dec_src = "ATC_DECEL_MAX"
    if dec is None and params.get("ATC_DECEL_MAX") is not None:
        dec, dec_src = acc, "ATC_ACCEL_MAX (ATC_DECEL_MAX 0: the same ramp)"
    new, notes = {}, []
    if acc is not None and acc < limits.acc_v - 1e-9:
        new["acc_v"] = acc
        notes.append(f"acc_v {limits.acc_v:g} -> {acc:g} m/s^2: the autopilot ramps its speed demand up at "
                     f"ATC_ACCEL_MAX {acc:g} m/s^2")
    if dec is not None and dec < limits.dec_v - 1e-9:
        new["dec_v"] = dec
        notes.append(f"dec_v {limits.dec_v:g} -> {dec:g} m/s^2: the autopilot ramps its speed demand down at "
                     f"{dec_src} {dec:g} m/s^2, so the vehicle cannot stop sooner")
    if rate is not None and math.radians(rate) < limits.w_max - 1e-9:
        new["w_max"] = math.radians(rate)
        notes.append(f"w_max {limits.w_max:g} -> {math.radians(rate):.3f} rad/s: ATC_STR_RAT_MAX {rate:g} deg/s")
    if str_acc is not None:
        for key in ("acc_w", "dec_w"):
            if math.radians(str_acc) < getattr(limits, key) - 1e-9:
                new[key] = math.radians(str_acc)
                notes.append(f"{key} {getattr(limits, key):g} -> {math.radians(str_acc):.3f} rad/s^2: the autopilot ramps "
                             f"its turn-rate demand at ATC_STR_ACC_MAX {str_acc:g} deg/s^2")
    stop = val("ATC_STOP_SPEED")
    # (cars only: told +-0.01 m/s in turn, ArduPilot's car crept 0.19 m in 20 s, its skid 0.07 m;
    # and a skid's slow turning arcs, all below 0.1 m/s, became stop-and-go there)
    if stop is not None and limits.is_car and stop > limits.min_speed + 1e-9 and stop < limits.v_max:
        new["min_speed"] = stop
        notes.append(f"min_speed {limits.min_speed:g} -> {stop:g} m/s: the autopilot does not hold a speed demand "
                     f"below ATC_STOP_SPEED {stop:g} m/s (a slower one is sent as a stop)")
    d = new.get("dec_v", limits.dec_v)
    top = stoppable_speed(d, horizon_s) * 0.95     # dwa_step's rule, with a margin
    if "dec_v" in new and limits.v_max > top:
        new["v_max"] = top
        notes.append(f"v_max {limits.v_max:g} -> {top:.2f} m/s: dec_v {d:g} m/s^2 must stop it within the "
                     f"local planner's {horizon_s:g} s horizon")
    if "dec_v" in new and -limits.v_min > top:
        new["v_min"] = -top
        notes.append(f"v_min {limits.v_min:g} -> {-top:.2f} m/s: the same, reversing")
    if not new:
        return limits, []
    from dataclasses import replace
    return replace(limits, **new), notes
