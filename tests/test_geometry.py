import math

import numpy as np
import pytest

from rovernav.geometry import enu_to_ned, ned_to_enu, wrap_angle, yaw_enu_to_ned, yaw_ned_to_enu


def test_wrap_angle_scalar_and_array():
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)
    assert np.allclose(wrap_angle(np.array([0.0, 2 * math.pi + 0.1, -0.1])), [0.0, 0.1, -0.1])


def test_frames_round_trip_and_headings():
    assert ned_to_enu(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)
    assert enu_to_ned(*ned_to_enu(1.0, 2.0, 3.0)) == (1.0, 2.0, 3.0)
    assert yaw_ned_to_enu(0.0) == pytest.approx(math.pi / 2)          # north
    assert yaw_ned_to_enu(math.pi / 2) == pytest.approx(0.0)          # east
    for a in np.linspace(-3, 3, 13):
        assert wrap_angle(yaw_enu_to_ned(yaw_ned_to_enu(a)) - a) == pytest.approx(0.0, abs=1e-12)


def test_local_ned_to_map():
    import math

    from rovernav.geometry import local_ned_to_map
    # 3 m north, 4 m east, facing north: map x = east, y = north, yaw pi/2 (ENU)
    x, y, yaw = local_ned_to_map(3.0, 4.0, 0.0)
    assert (round(x, 9), round(y, 9), round(yaw, 9)) == (4.0, 3.0, round(math.pi / 2, 9))
    # map origin at (north 1, east 2), map rotated 90 degrees CCW from east
    x, y, yaw = local_ned_to_map(1.0, 3.0, math.pi / 2, 1.0, 2.0, math.pi / 2)
    assert abs(x) < 1e-12 and abs(y - 1.0) < 1e-12 and abs(yaw - math.pi / 2) < 1e-12
