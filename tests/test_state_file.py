"""The service's state file: the goal and the vehicle's measured response, kept across restarts
(service/state_file.py), and the core going on from a kept stop response."""
import json
import math

import numpy as np
import pytest

from rovernav.control import RobotLimits
from rovernav.control.kinematics import StopResponse
from rovernav.service.state_file import StateFile, basis_changes

BASIS = {"autopilot": "ardupilot", "steering": "skid", "dec_v": 1.0,
         "speed_loop": {"ATC_SPEED_P": 0.1, "ATC_SPEED_I": 0.2, "ATC_SPEED_D": 0.0, "ATC_SPEED_FF": 0.0, "ATC_BRAKE": 1.0}}


def _measured() -> StopResponse:
    mon = StopResponse(RobotLimits(dec_v=1.0))
    mon.slow_lags, mon.slowdowns = [0.24, 0.26, 0.25, 0.25], 9
    mon.lags, mon.stops = [0.1], 1
    mon.last, mon.last_slowdown = (0.8, 0.4, 0.1), (0.9, 0.6, 0.25)
    return mon


def test_a_stop_response_goes_on_from_its_record():
    mon = _measured()
    again = StopResponse(RobotLimits(dec_v=1.0))
    again.restore(json.loads(json.dumps(mon.record())))
    assert again.stop_lag_s == mon.stop_lag_s == 0.25
    assert (again.stops, again.slowdowns) == (1, 9) and again.warnings() == mon.warnings() and again.warnings()
    assert again.status() == mon.status()
    # the next measurements push the kept ones out (keep = 5)
    for lag in (0.1, 0.1, 0.1, 0.1, 0.1):
        again.slow_lags = (again.slow_lags + [lag])[-again.keep:]
    assert again.stop_lag_s == 0.1


@pytest.mark.parametrize("bad", [{"slowdown_lags_s": [0.2, "x"]}, {"slowdown_lags_s": [0.2, math.inf]},
                                 {"stop_lags_s": [-0.1]}, {"stop_lags_s": [9.0]}, {"slowdown_lags_s": 0.3},
                                 {"stops": -1}, {"slowdowns": True}, {"stop_lags_s": [True]},
                                 {"last_stop": None}, {"last_slowdown": [0.9, 0.6]}, {"last_stop": [0.8, "a", 0.1]}])
def test_a_record_that_is_not_one_is_refused_and_changes_nothing(bad):
    mon = _measured()
    before = mon.record()
    with pytest.raises(ValueError):
        mon.restore(before | bad)
    assert mon.record() == before


def test_the_goal_and_the_vehicle_response_live_side_by_side(tmp_path):
    now = [1000.0]
    sf = StateFile(tmp_path / "state.json", clock=lambda: now[0])
    assert sf.problem == "" and sf.goal(600.0) is None and sf.vehicle(BASIS)[0] is None
    sf.set_goal((3.0, 4.0))
    now[0] += 100.0
    sf.set_vehicle(BASIS, _measured().record())
    # the vehicle's record does not make an old goal new: the goal keeps its own time
    again = StateFile(tmp_path / "state.json", clock=lambda: now[0] + 550.0)
    assert again.goal(600.0) is None and StateFile(tmp_path / "state.json", clock=lambda: now[0]).goal(600.0) == (3.0, 4.0)
    rec, said = again.vehicle(json.loads(json.dumps(BASIS)))
    assert rec == _measured().record() and str(tmp_path / "state.json") in said
    again.set_goal(None)                        # arrived: the vehicle's record stays
    assert StateFile(tmp_path / "state.json").vehicle(BASIS)[0] == rec


def test_a_retuned_speed_loop_is_measured_again(tmp_path):
    sf = StateFile(tmp_path / "state.json")
    sf.set_vehicle(BASIS, _measured().record())
    retuned = json.loads(json.dumps(BASIS))
    retuned["speed_loop"]["ATC_SPEED_P"] = 0.25
    rec, said = StateFile(tmp_path / "state.json").vehicle(retuned)
    assert rec is None and "speed_loop.ATC_SPEED_P 0.1 -> 0.25" in said
    assert basis_changes(BASIS, BASIS | {"steering": "car"}) == ["steering skid -> car"]
    assert basis_changes(BASIS, BASIS | {"dec_v": 1.0 + 1e-9}) == []          # float32 parameters
    assert basis_changes(BASIS, BASIS | {"speed_loop": None})[0].startswith("speed_loop ")


@pytest.mark.parametrize("text", ["{not json", "[1, 2]", "\xff\xfe"])
def test_an_unreadable_state_file_is_moved_aside_not_lost(tmp_path, text):
    p = tmp_path / "state.json"
    p.write_bytes(text.encode("latin-1"))
    sf = StateFile(p)
    assert "unreadable" in sf.problem and (tmp_path / "state.json.unreadable").read_bytes() == text.encode("latin-1")
    assert sf.goal(600.0) is None
    sf.set_goal((1.0, 2.0))
    assert StateFile(p).goal(600.0) == (1.0, 2.0)


def test_the_core_counts_a_kept_stop_lag_from_the_start():
    """A stop lag measured in an earlier run counts in the separation rule before this run
    measured anything (and, adopted, in the rollouts too, kept there when the
    autopilot's limits arrive later); one below what the rule covers changes nothing."""
    from rovernav.core import CoreConfig, NavCore
    from rovernav.maps.grid import OccupancyGrid
    grid = OccupancyGrid(np.zeros((40, 40), bool), 0.25, (0.0, 0.0))
    lim = RobotLimits(dec_v=1.0)
    core = NavCore(grid, CoreConfig(limits=lim))
    ev = core.restore_stop_response(0.0, _measured().record(), "measured in an earlier run: state.json")
    assert core.separation_lag_s == 0.25         # (the local planner gets it at the next step)
    assert len(ev) == 1 and "earlier run: state.json" in ev[0][2]
    assert core.limits.stop_lag_s == 0.0
    adopt = NavCore(grid, CoreConfig(limits=lim))         # (limits.adopt_kept_stop_lag)
    adopt.restore_stop_response(0.0, _measured().record(), "state.json", adopt=True)
    assert adopt.limits.stop_lag_s == 0.25
    adopt.set_limits(RobotLimits(dec_v=1.0, acc_v=0.8))       # the autopilot's, read at link-up
    assert adopt.limits.stop_lag_s == 0.25 and adopt.limits.acc_v == 0.8
    quiet = NavCore(grid, CoreConfig(limits=lim))
    low = _measured().record() | {"slowdown_lags_s": [0.06, 0.07, 0.05], "stop_lags_s": [], "last_stop": None}
    assert quiet.restore_stop_response(0.0, low, "state.json") == [] and quiet.separation_lag_s == 0.0
    assert quiet.stops.stop_lag_s == 0.06


def test_a_lone_late_stop_is_not_adopted_but_still_kept_from_tracks():
    """One stop far later than everything else the vehicle measured (a slip, a push) would have
    the rollouts crawl through the next drives: what is adopted leaves it out, the separation
    rule still counts it. A late stop that nothing contradicts, or a vehicle late every time,
    is adopted whole."""
    from rovernav.core import CoreConfig, NavCore
    from rovernav.maps.grid import OccupancyGrid
    grid = OccupancyGrid(np.zeros((40, 40), bool), 0.25, (0.0, 0.0))
    lim = RobotLimits(dec_v=1.0)
    rec = _measured().record() | {"stop_lags_s": [0.27, 1.9, 0.22], "stops": 3, "last_stop": [0.9, 2.1, 1.9]}
    mon = StopResponse(lim)
    mon.restore(rec)
    assert mon.stop_lag_s == 1.9 and mon.lone_stop == (1.9, 0.25) and mon.adoptable_lag_s == 0.27
    core = NavCore(grid, CoreConfig(limits=lim))
    ev = core.restore_stop_response(0.0, rec, "state.json", adopt=True)
    assert core.limits.stop_lag_s == 0.27 and core.separation_lag_s == 1.9
    text = " ".join(e[2] for e in ev)
    assert "1.90 s stands alone" in text and "median 0.25 s" in text and "adopted" in text, text
    for stops, slow in (([1.9], []), ([0.5, 0.6, 0.55], [0.5, 0.6, 0.5])):
        whole = NavCore(grid, CoreConfig(limits=lim))
        r = rec | {"stop_lags_s": stops, "slowdown_lags_s": slow, "last_slowdown": None if not slow else rec["last_slowdown"]}
        assert whole.stops.lone_stop is None
        whole.restore_stop_response(0.0, r, "state.json", adopt=True)
        assert whole.stops.lone_stop is None and whole.limits.stop_lag_s == max(stops)
