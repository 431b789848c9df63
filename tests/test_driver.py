import numpy as np

from drive_irl.config import DriverStyle
from drive_irl.world.driver import drive
from drive_irl.world.generators import make


def test_urban_driver_stops_at_red_and_yields_at_crosswalk():
    sc = make("urban", 1, with_demo=False)
    od = drive(sc, DriverStyle(), seed=1).odometry
    line = sc.stop_lines[0]
    mid = line.points.mean(axis=0)
    yaw = line.approach_yaw
    along = (od.x - mid[0]) * np.cos(yaw) + (od.y - mid[1]) * np.sin(yaw)
    red = np.array([line.is_red(t) for t in od.t])
    assert not np.any(red & (along > 0.5)), "crossed the stop line while it was red"
    assert np.any(red & (od.v < 0.05) & (along > -6) & (along < 0)), "never stopped at the red line"
    cw = sc.conflict_areas[0].polygon.mean(axis=0)
    near = np.hypot(od.x - cw[0], od.y - cw[1]) < 3.0
    assert od.v[near].max() < 0.6 * od.v.max()


def test_styles_differ():
    sc = make("curvy", 2, with_demo=False)
    calm = drive(sc, DriverStyle(name="calm", speed_factor=0.8, lat_accel_pref_mps2=1.5), seed=0).odometry
    sporty = drive(sc, DriverStyle(name="sporty", speed_factor=1.0, lat_accel_pref_mps2=2.8), seed=0).odometry
    assert sporty.v.mean() > calm.v.mean() + 0.5
    assert np.all(calm.v >= 0)
