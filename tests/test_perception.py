"""Perception from range sensors (rovernav.perception): the scan message, the pipeline's steps,
the tracker deciding what moves, raytrace clearing and memory, the proximity messages, and the
SITL's ray caster that feeds it all in the simulations."""

import math

import numpy as np
import pytest

from rovernav.core import CoreConfig, NavCore
from rovernav.control import RobotLimits
from rovernav.maps import OccupancyGrid
from rovernav.perception import (PerceptionConfig, Scan, ScanPerception, scan_from_distance_sensor,
                                 scan_from_message, scan_from_obstacle_distance, to_map)
from sitl.lidar import cast, sectors


def _room(size=12.0, res=0.1):
    n = int(round(size / res))
    occ = np.zeros((n, n), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    return OccupancyGrid(occ, res)


def _scan(grid, t, pose, discs=(), boxes=(), beams=720, noise=0.0, rng=None):
    """What a 360-degree lidar at ``pose`` sees (the SITL's ray caster), as a base_link Scan."""
    x, y, yaw = pose
    body = -math.pi + 2 * math.pi / beams * np.arange(beams)
    r = cast(grid.occupied, grid.origin[0], grid.origin[1], grid.resolution, x, y, body + yaw, 8.0,
             np.array(discs, float).reshape(-1, 3), np.array(boxes, float).reshape(-1, 4))
    if noise:
        hit = np.isfinite(r)
        r[hit] += rng.normal(0, noise, int(hit.sum()))
    return Scan(t, body, r, 0.05, 8.0)


def test_scan_message_parsing_and_its_errors():
    s = scan_from_message({"stamp": 1.5, "frame": "base_link", "angle_min": -1.0, "angle_increment": 0.5,
                           "range_min": 0.1, "range_max": 10.0, "ranges": [1.0, None, 0.0, 12.0, 0.05]})
    assert s.stamp == 1.5 and np.allclose(s.angles, [-1.0, -0.5, 0.0, 0.5, 1.0])
    assert s.ranges[0] == 1.0 and np.isposinf(s.ranges[1]) and np.isposinf(s.ranges[3])   # no return within range
    assert np.isnan(s.ranges[2]) and np.isnan(s.ranges[4])                                 # no answer: no information
    good = {"stamp": 0.0, "angle_min": 0.0, "angle_increment": 0.1, "range_max": 5.0, "ranges": [1.0]}
    for bad, why in (({**good, "frame": "odom"}, "frame"), ({k: v for k, v in good.items() if k != "ranges"}, "ranges"),
                     ({**good, "angle_increment": 0.0}, "angle_increment"), ({**good, "ranges": ["x"]}, "ranges"),
                     ({**good, "ranges": [1.0] * 9000}, "ranges"), ({**good, "stamp": float("nan")}, "finite"),
                     ({**good, "angle_increment": 0.01, "ranges": [1.0] * 700}, "full turn")):
        with pytest.raises(ValueError, match=why):
            scan_from_message(bad)


def test_to_map_applies_pose_and_mount():
    s = Scan(0.0, np.array([0.0, math.pi / 2]), np.array([2.0, 1.0]), 0.05, 8.0)
    (ox, oy), ang, r = to_map(s, (1.0, 1.0, math.pi / 2), (0.5, 0.2, 0.0))
    # mount 0.5 m forward and 0.2 m left of a rover facing +y: the sensor is at (0.8, 1.5)
    assert (ox, oy) == pytest.approx((0.8, 1.5))
    assert ox + r[0] * math.cos(ang[0]) == pytest.approx(0.8) and oy + r[0] * math.sin(ang[0]) == pytest.approx(3.5)
    assert ox + r[1] * math.cos(ang[1]) == pytest.approx(-0.2)


def test_ray_caster_is_exact_on_cells_discs_and_boxes():
    g = _room(10.0, 0.1)
    far = np.zeros((0, 3))
    r = cast(g.occupied, 0.0, 0.0, 0.1, 5.0, 5.0, np.array([0.0, math.pi / 2]), 8.0, far, np.zeros((0, 4)))
    assert r == pytest.approx([4.9, 4.9], abs=1e-9)            # the wall cells' faces at x, y = 9.9
    r = cast(g.occupied, 0.0, 0.0, 0.1, 5.0, 5.0, np.array([0.0, math.pi]), 8.0, np.array([[7.0, 5.0, 0.5]]),
             np.array([[2.0, 4.0, 3.0, 6.0]]))
    assert r == pytest.approx([1.5, 2.0])
    r = cast(g.occupied, 0.0, 0.0, 0.1, 5.0, 5.0, np.array([0.0]), 3.0, far, np.zeros((0, 4)))
    assert np.isposinf(r[0])                                    # nothing within range


def test_map_explains_walls_and_clusters_give_centre_and_radius():
    g = _room()
    sp = ScanPerception(g)
    f = sp.process(_scan(g, 0.0, (3.0, 3.0, 0.3), discs=[(6.0, 3.0, 0.3), (3.0, 7.0, 0.5)]), (3.0, 3.0, 0.3))
    assert len(f.clusters) == 2 and not any(c.structure for c in f.clusters)
    got = sorted((c.centre, c.radius) for c in f.clusters)
    assert got[0][0] == pytest.approx((3.0, 7.0), abs=0.12) and got[0][1] == pytest.approx(0.5, abs=0.12)
    assert got[1][0] == pytest.approx((6.0, 3.0), abs=0.08) and got[1][1] == pytest.approx(0.3, abs=0.08)
    assert f.explained.sum() > 0.9 * len(f.points) - 2 * 60        # the room's walls are the map's
    assert len(f.detections) == 2                                  # no older scans yet: both to the tracker


def _core(grid, **pc):
    lim = RobotLimits(v_min=-0.3, v_max=1.0, w_max=1.5, acc_v=1.0, dec_v=1.5, acc_w=3.0, dec_w=3.0, radius=0.3)
    return NavCore(grid, CoreConfig(limits=lim, perception=PerceptionConfig(**pc)))


def _feed(core, grid, t0, t1, pose, movers, boxes=(), noise=0.02, seed=0):
    """Scans at 10 Hz from t0 to t1 of a world whose movers are functions t -> (x, y, r)."""
    rng = np.random.default_rng(seed)
    t = t0
    while t < t1 - 1e-9:
        core.note_pose(t, *pose)
        discs = [m(t) for m in movers]
        assert core.observe_scan(_scan(grid, t, pose, discs, boxes, noise=noise, rng=rng), t) is not None
        t = round(t + 0.1, 6)
    return t


def test_the_tracker_decides_what_moves_and_standing_things_go_to_the_map():
    """A walker is tracked with its velocity; an unmapped box is not tracked but marked in the
    map; nobody labels either."""
    g = _room()
    core = _core(g)
    walker = lambda t: (2.0 + 0.8 * t, 8.0, 0.3)            # noqa: E731
    _feed(core, g, 0.0, 4.0, (6.0, 4.0, 0.0), [walker], boxes=[(8.0, 2.0, 9.0, 3.0)])
    trk = core.tracker.predict(4.0)
    moving = [(p, v) for p, v in zip(trk.pos, trk.vel) if np.hypot(*v) > 0.3]
    assert len(moving) == 1
    p, v = moving[0]
    assert p == pytest.approx((2.0 + 0.8 * 4.0, 8.0), abs=0.35) and v == pytest.approx((0.8, 0.0), abs=0.25)
    sensed = core.nav.sensed
    box_cells = sensed[int(2.0 / 0.1) - 1:int(3.0 / 0.1) + 1, int(8.0 / 0.1) - 1:int(9.0 / 0.1) + 1]
    assert box_cells.sum() >= 15                                 # its visible faces are in the map
    ys, xs = np.nonzero(sensed)
    assert ((xs * 0.1 > 7.7) & (xs * 0.1 < 9.3) & (ys * 0.1 > 1.7) & (ys * 0.1 < 3.3)).all()   # and nothing else
    assert core.nav.local_grid.occupied.sum() > g.refined(0.05).occupied.sum()   # the planner's grids have it


def test_a_pedestrian_who_stood_and_walked_off_leaves_no_mark():
    """Raytrace clearing: a person stands 4 s (into the map), then walks away; 2 s later
    nothing of it is left in the map."""
    g = _room()
    core = _core(g)
    person = lambda t: (6.0, 8.0, 0.3) if t < 4.0 else (6.0 + 0.9 * (t - 4.0), 8.0, 0.3)   # noqa: E731
    t = _feed(core, g, 0.0, 4.0, (6.0, 4.0, 0.0), [person])
    near = core.nav.sensed[75:86, 55:66]
    assert near.any(), "a person standing 4 s is in the map"
    _feed(core, g, t, 6.0, (6.0, 4.0, 0.0), [person])
    x_now = 6.0 + 0.9 * 2.0
    ys, xs = np.nonzero(core.nav.sensed)
    left = np.hypot(xs * 0.1 + 0.05 - x_now, ys * 0.1 + 0.05 - 8.0) > 0.3 + 0.2
    assert not left.any(), list(zip(xs[left] * 0.1, ys[left] * 0.1))


def test_memory_forgets_what_it_cannot_see_again():
    """A box seen, then out of the sensor's range (the rover drove off): no ray can clear it,
    and it is forgotten after memory_s (it could have left meanwhile)."""
    g = _room()
    core = _core(g, memory_s=1.0)
    box = [(8.0, 2.0, 9.0, 3.0)]
    t = _feed(core, g, 0.0, 2.0, (6.0, 4.0, 0.0), [], boxes=box)
    p = core.perception
    seen = (p.evidence >= 3) & (p._last_hit >= t - 0.15)            # seen in the last scan
    assert seen.sum() >= 15
    t = _feed(core, g, t, t + 0.8, (1.0, 11.0, 0.0), [], boxes=box)     # 11 m away: beyond the 8 m range
    assert (p.evidence[seen] >= 3).all()                               # not cleared: nothing saw it go
    _feed(core, g, t, t + 0.5, (1.0, 11.0, 0.0), [], boxes=box)
    assert not core.nav.sensed.any()


def test_a_scan_without_a_pose_at_its_stamp_is_refused():
    g = _room()
    core = _core(g)
    core.note_pose(10.0, 6.0, 4.0, 0.0)
    assert core.observe_scan(_scan(g, 5.0, (6.0, 4.0, 0.0)), 10.0) is None
    assert core.scan_rejected == {"no_pose_at_stamp": 1}
    core.note_pose(10.2, 6.2, 4.0, 0.2)
    assert core.pose_at(10.1) == pytest.approx((6.1, 4.0, 0.1))


def test_obstacle_distance_and_distance_sensor_as_ardupilot_sends_them():
    d = [65535] * 72
    d[0], d[18], d[36] = 250, 120, 801                       # front 2.5 m, right 1.2 m, back: nothing
    s = scan_from_obstacle_distance(3.0, d, 5.0, 0.0, 20, 800)
    assert s.angles[18] == pytest.approx(-math.pi / 2)         # 90 degrees clockwise = right = -y in FLU
    assert s.ranges[0] == 2.5 and s.ranges[18] == 1.2 and np.isposinf(s.ranges[36]) and np.isnan(s.ranges[1])
    ds = scan_from_distance_sensor(3.0, 150, 20, 800, 2, math.radians(45))   # MAV_SENSOR_ROTATION_YAW_90
    assert ds.angles.mean() == pytest.approx(-math.pi / 2) and np.ptp(ds.angles) == pytest.approx(math.radians(45))
    assert (ds.ranges == 1.5).all()
    assert scan_from_distance_sensor(3.0, 150, 20, 800, 25) is None          # PITCH_270: downward
    # the stub's sectors: clockwise from the front, the nearest return in each
    body = np.array([0.0, -math.pi / 2, -math.pi / 2 + 0.01, math.pi / 2])
    sec = sectors(body, np.array([3.0, 2.0, 1.5, 4.0]), 72)
    assert sec[0] == 3.0 and sec[18] == 1.5 and sec[54] == 4.0 and np.isposinf(sec[1])
