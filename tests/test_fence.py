"""The autopilot's geofence as map obstacles (rovernav.fence), and the stub serving it with the
mission protocol to the service, end to end."""

import json
from pathlib import Path

import numpy as np
import pytest

from rovernav.fence import CIRCLE_EX, POLY_EX, POLY_IN, RETURN_POINT, FenceItem, fence_mask, inside_polygon, regions
from rovernav.geometry import latlon_to_ned, ned_to_latlon
from rovernav.maps import OccupancyGrid

ORIGIN = (47.397742, 8.545594, 488.0)


def _ll(x, y):
    """map (east, north) -> lat, lon at ORIGIN."""
    return ned_to_latlon(y, x, ORIGIN)


def _to_map(lat, lon):
    n, e = latlon_to_ned(lat, lon, ORIGIN)
    return e, n


def test_regions_and_mask_follow_ardupilot_semantics():
    square = [(1.0, 1.0), (9.0, 1.0), (9.0, 9.0), (1.0, 9.0)]
    hole = [(4.0, 4.0), (6.0, 4.0), (6.0, 6.0), (4.0, 6.0)]
    items = [FenceItem(RETURN_POINT, 0, *_ll(2, 2))] + [FenceItem(POLY_IN, 4, *_ll(*p)) for p in square] \
        + [FenceItem(POLY_EX, 4, *_ll(*p)) for p in hole] + [FenceItem(CIRCLE_EX, 1.0, *_ll(8.0, 2.0))]
    regs, ret = regions(items, _to_map)
    assert ret == pytest.approx((2.0, 2.0), abs=1e-6) and len(regs) == 3
    assert regs[0].inclusion and regs[0].polygon == pytest.approx(np.array(square), abs=1e-6)
    g = OccupancyGrid(np.zeros((100, 100), bool), 0.1)
    bad = fence_mask(g, regs)
    cell = lambda x, y: bad[int(y / 0.1), int(x / 0.1)]   # noqa: E731
    assert cell(0.5, 5.0) and cell(9.5, 5.0)             # outside the inclusion polygon
    assert cell(5.0, 5.0) and cell(8.0, 2.0)             # inside the exclusion polygon and circle
    assert not cell(2.5, 5.0) and not cell(7.0, 7.0)     # allowed
    for bad_items, why in (([FenceItem(POLY_IN, 4, *_ll(0, 0))] * 3, "does not fit"),
                           ([FenceItem(POLY_IN, 3, *_ll(0, 0))] * 2 + [FenceItem(POLY_EX, 3, *_ll(1, 1))], "disagree"),
                           ([FenceItem(16, 0, *_ll(0, 0))], "not a fence item"),
                           ([FenceItem(CIRCLE_EX, 0.0, *_ll(0, 0))], "radius")):
        with pytest.raises(ValueError, match=why):
            regions(bad_items, _to_map)


def test_inside_polygon_even_odd_on_a_concave_shape():
    u = np.array([(0, 0), (3, 0), (3, 3), (2, 3), (2, 1), (1, 1), (1, 3), (0, 3)], float)
    px = np.array([0.5, 1.5, 2.5, 1.5, 4.0])
    py = np.array([2.0, 2.0, 2.0, 0.5, 1.0])
    assert inside_polygon(px, py, u).tolist() == [True, False, True, True, False]


def test_the_stub_serves_its_fence_and_the_service_drives_around_it(tmp_path):
    from rovernav.demo import run_demo
    rep = run_demo(Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "fence.toml",
                   speedup=4.0, progress=None, workdir=tmp_path)
    assert rep["service_state"] == "arrived" and rep["success"], rep
    rows = [json.loads(x) for x in (tmp_path / "truth.jsonl").read_text().splitlines()]
    xy = np.array([(r["x"], r["y"]) for r in rows])
    assert not inside_polygon(xy[:, 0], xy[:, 1], np.array([[6, 5], [14, 5], [14, 11], [6, 11]], float)).any()
    assert (np.hypot(xy[:, 0] - 22.0, xy[:, 1] - 17.0) > 1.5).all()
    assert "fence: 3 regions (1 inclusion, 2 exclusion)" in (tmp_path / "service.log").read_text()


def test_the_fence_alone_gives_the_map(tmp_path):
    """``[map] file = ""``: the service waits for the autopilot's fence (goals refused with the
    reason), makes its map of the fence's inclusion region, and drives around the exclusion
    zones. The stub's world is an open field here, so the fence is all there is to know."""
    from rovernav.demo import run_demo
    n = 120
    rows = ["#" * n] + ["#" + "." * (n - 2) + "#" for _ in range(n - 2)] + ["#" * n]
    (tmp_path / "open.txt").write_text("; open field\n; resolution = 0.25\n; origin = 0.0, 0.0\n" + "\n".join(rows) + "\n")
    src = (Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "fence.toml").read_text()
    (tmp_path / "fence_open.toml").write_text(src.replace('file = "../maps/field30.txt"', 'file = "open.txt"'))
    rep = run_demo(tmp_path / "fence_open.toml", speedup=4.0, progress=None, workdir=tmp_path / "run", service_map="")
    assert rep["service_state"] == "arrived" and rep["success"], rep
    log = (tmp_path / "run" / "service.log").read_text()
    assert "map: " in log and "from the fence's inclusion regions" in log
    truth = [json.loads(x) for x in (tmp_path / "run" / "truth.jsonl").read_text().splitlines()]
    xy = np.array([(r["x"], r["y"]) for r in truth])
    assert not inside_polygon(xy[:, 0], xy[:, 1], np.array([[6, 5], [14, 5], [14, 11], [6, 11]], float)).any()
    assert (np.hypot(xy[:, 0] - 22.0, xy[:, 1] - 17.0) > 1.5).all()
