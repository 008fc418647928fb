"""Bad input to the service's handlers: property-based payloads for detections and goals.

The handlers are driven in-process (no sockets): no crash, nothing applied from bad data, every
rejection counted by reason, memory bounded under a flood.
"""

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from rovernav.service.config import parse_config
from rovernav.service.navigator import Navigator

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def nav():
    cfg = parse_config({"map": {"file": str(ROOT / "configs" / "maps" / "field30.txt")}}, "t", ROOT)
    return Navigator(cfg)


scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12), st.text(max_size=8),
                    st.floats(allow_nan=True, allow_infinity=True))
det = st.one_of(scalars, st.dictionaries(st.sampled_from(["x", "y", "vx", "vy", "radius", "cov", "id", "junk"]),
                                         st.one_of(scalars, st.lists(st.lists(scalars, max_size=3), max_size=3)),
                                         max_size=7))
payload = st.one_of(
    st.binary(max_size=200),
    st.builds(lambda d: json.dumps(d, allow_nan=True).encode(),
              st.dictionaries(st.sampled_from(["stamp", "frame", "detections", "static_points", "x", "y", "lat", "lon"]),
                              st.one_of(scalars, st.lists(det, max_size=20),
                                        st.lists(st.lists(scalars, max_size=3), max_size=20)),
                              max_size=6)))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(payload)
def test_detections_never_crash_and_bad_ones_are_counted(nav, data):
    before_tracks = len(nav.tracker)
    before = sum(nav.rejected.values())
    nav._on_detections(data, 0.0)
    assert len(nav.tracker) <= nav.tracker.cfg.max_tracks
    try:
        msg = json.loads(data)
        good = isinstance(msg, dict) and msg.get("frame") == "map" and isinstance(msg.get("detections"), list) \
            and isinstance(msg.get("stamp"), (int, float)) and math.isfinite(msg["stamp"])
    except (ValueError, UnicodeDecodeError):
        good = False
    if not good:
        assert sum(nav.rejected.values()) == before + 1       # dropped as a whole, counted once
        assert len(nav.tracker) == before_tracks


scan_payload = st.one_of(
    st.binary(max_size=200),
    st.builds(lambda d: json.dumps(d, allow_nan=True).encode(),
              st.dictionaries(st.sampled_from(["stamp", "frame", "angle_min", "angle_increment", "range_min",
                                               "range_max", "ranges", "intensities"]),
                              st.one_of(scalars, st.sampled_from(["base_link", "map", "laser"]),
                                        st.lists(scalars, max_size=40)),
                              max_size=8)))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(scan_payload)
def test_scans_never_crash_and_bad_ones_are_counted(nav, data):
    """A scan is taken whole or counted and dropped whole; none reaches the map without a pose
    at its stamp (this navigator has none yet: every well-formed one is counted as such)."""
    before, tracks = sum(nav.rejected.values()), len(nav.tracker)
    nav._on_scan(data)
    assert sum(nav.rejected.values()) == before + 1
    assert nav.core.perception is None or not nav.core.nav.sensed.any()
    assert len(nav.tracker) == tracks


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(payload)
def test_goals_never_crash_and_only_valid_ones_are_taken(nav, data):
    nav.core.goal = None
    nav._on_goal(data)
    if nav.goal is not None:
        x, y = nav.goal
        assert math.isfinite(x) and math.isfinite(y)
        assert not nav.nav.pmap.blocked[nav.nav.grid.world_to_cell(x, y)]
        nav.core.goal = None


def test_flood_of_detections_is_bounded(nav):
    """1 kHz of well-formed scans with 100 fresh false objects each: tracks stay capped, memory flat."""
    import tracemalloc
    rng = np.random.default_rng(0)
    tracemalloc.start()
    t = 1000.0
    peak0 = None
    for k in range(1200):
        t += 0.001
        dets = [{"x": float(a), "y": float(b)} for a, b in rng.uniform(1, 29, (100, 2))]
        nav._on_detections(json.dumps({"stamp": t, "frame": "map", "detections": dets}).encode(), 0.0)
        if k == 300:
            peak0 = tracemalloc.get_traced_memory()[0]
    cur = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    assert len(nav.tracker) <= nav.tracker.cfg.max_tracks
    assert cur - peak0 < 5_000_000                              # no growth after warm-up


def test_huge_and_stale_payloads_are_rejected_by_reason(nav):
    n0 = dict(nav.rejected)
    nav._on_detections(b"{" + b" " * (300 * 1024) + b"}", 0.0)
    assert nav.rejected["detections_too_large"] == n0.get("detections_too_large", 0) + 1
    nav._on_detections(json.dumps({"stamp": 1e9, "frame": "map", "detections": [{"x": 5, "y": 5}]}).encode(), 0.0)
    nav._on_detections(json.dumps({"stamp": 1.0, "frame": "map", "detections": [{"x": 5, "y": 5}]}).encode(), 0.0)
    assert nav.rejected["detection_stale"] >= n0.get("detection_stale", 0) + 1
    nav._on_detections(json.dumps({"stamp": 2e9, "frame": "odom", "detections": []}).encode(), 0.0)
    assert nav.rejected["detections_malformed"] >= n0.get("detections_malformed", 0) + 1
    nav._on_goal(json.dumps({"x": 1e9, "y": 3}).encode())
    assert "goal refused" in nav.reason
