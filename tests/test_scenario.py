import json

import numpy as np
import pytest

from drive_irl.errors import InputError
from drive_irl.world.generators import make
from drive_irl.world.scenario import read_scenario, scenario_to_dict, write_scenario


@pytest.mark.parametrize("kind", ["straight", "curvy", "urban"])
def test_generators_are_deterministic_and_long_enough(kind):
    a = make(kind, 3)
    b = make(kind, 3)
    assert json.dumps(scenario_to_dict(a)) == json.dumps(scenario_to_dict(b))
    assert json.dumps(scenario_to_dict(a)) != json.dumps(scenario_to_dict(make(kind, 4)))
    od = a.demonstrations[0].odometry
    # at least 300 planning cycles of 0.2 s plus the 4 s horizon
    assert od.duration_s >= 300 * 0.2 + 4.0


def test_curvy_reaches_tight_urban_curvature():
    from drive_irl.world.maps import lane_curvature

    sc = make("curvy", 1, with_demo=False)
    k = np.abs(lane_curvature(sc.lanes[0].centerline, 2.0))
    assert k.max() > 1 / 45 and k.max() < 1 / 15


def test_roundtrip(tmp_path):
    sc = make("urban", 2)
    write_scenario(sc, tmp_path / "u.json")
    back = read_scenario(tmp_path / "u.json")
    assert back.id == sc.id and len(back.lanes) == 2 and len(back.stop_lines) == 1
    assert back.stop_lines[0].red == sc.stop_lines[0].red
    np.testing.assert_allclose(back.demonstrations[0].odometry.x, sc.demonstrations[0].odometry.x, atol=1e-4)


def minimal(**over):
    d = {
        "format": "drive-irl-scenario",
        "version": 1,
        "id": "m",
        "lanes": [{"id": "a", "centerline": [[0, 0], [50, 0]], "width_m": 3.5, "speed_limit_mps": 10}],
    }
    d.update(over)
    return d


def test_hand_written_scenario_with_boundaries_and_csv(tmp_path):
    (tmp_path / "d.csv").write_text("t,x,y,yaw,v\n0,1,0,0,5\n1,6,0,0,5\n2,11,0,0,5\n")
    d = minimal(
        lanes=[{"id": "a", "left": [[0, 1.75], [50, 1.75]], "right": [[0, -1.75], [50, -1.75]]}],
        demonstrations=[{"id": "h", "odometry_csv": "d.csv"}],
    )
    (tmp_path / "s.json").write_text(json.dumps(d))
    sc = read_scenario(tmp_path / "s.json")
    np.testing.assert_allclose(sc.lanes[0].width_m, 3.5)
    assert sc.demo("h").odometry.duration_s == 2


@pytest.mark.parametrize(
    "data, needle",
    [
        (minimal(lanes=[]), "at least one lane"),
        (minimal(lanez=[]), "unknown key(s) lanez"),
        (minimal(version=7), "version 7 is not supported"),
        (minimal(lanes=[{"id": "a", "centerline": [[0, 0]]}]), "at least 2 points"),
        (minimal(lanes=[{"id": "a", "centerline": [[0, 0], [1, "x"]]}]), "list of [x, y] points"),
        (minimal(lanes=[{"id": "a", "centerline": [[0, 0], [10, 0]], "speed_limit_mps": -3}]), "out of range"),
        (minimal(lanes=[{"id": "a"}]), "needs a 'centerline'"),
        (minimal(stop_lines=[{"points": [[0, 0], [0, 1]], "red": [[5, 1]]}]), "t_start <= t_end"),
        (
            minimal(demonstrations=[{"id": "h", "odometry": {"t": [0, 1], "x": [0, 1], "y": [0, 0], "yaw": [0, 0]}}]),
            "missing column(s) v",
        ),
    ],
)
def test_reader_rejects_bad_scenarios(tmp_path, data, needle):
    p = tmp_path / "s.json"
    p.write_text(json.dumps(data))
    with pytest.raises(InputError) as e:
        read_scenario(p)
    assert needle in str(e.value) and str(p) in str(e.value)


def test_malformed_json_and_missing_file(tmp_path):
    p = tmp_path / "s.json"
    p.write_text("{ not json")
    with pytest.raises(InputError, match="malformed JSON at line 1"):
        read_scenario(p)
    with pytest.raises(InputError, match="file not found"):
        read_scenario(tmp_path / "nope.json")


def test_the_preview_driver_model_keeps_its_lane_and_shows_its_style():
    """The second driver model (Stanley + IDM) drives the whole curvy road on the road; a brisker curve style is
    faster where the road curves, a larger cruise share faster on the straights, a curve cut further inside."""
    from dataclasses import replace

    import numpy as np

    from drive_irl.config import DriverStyle
    from drive_irl.layout import CH_CURVE, CH_DRIVABLE, CH_LANE_OFFSET
    from drive_irl.world.generators import make
    from drive_irl.world.maps import RoadMap

    base = DriverStyle(name="n", model="preview", lateral_offset_m=0.0, lat_accel_pref_mps2=1.4, speed_factor=0.8)
    out = {}
    for st in (
        base,
        replace(base, lat_accel_pref_mps2=2.6),
        replace(base, speed_factor=1.0),
        replace(base, curve_cut_m=0.6),
    ):
        sc = make("curvy", 21, styles=(st,), length_m=400.0, kappa_max=1 / 40, speed_limit_mps=20.0)
        od = sc.demonstrations[0].odometry
        m = RoadMap(sc).sample(od.x, od.y)
        assert np.all(m[:, CH_DRIVABLE] > 0.5) and od.duration_s > 15
        curve, straight = np.abs(m[:, CH_CURVE]) > 0.9, np.abs(m[:, CH_CURVE]) < 0.05
        inside = float(np.mean(m[curve, CH_LANE_OFFSET] * np.sign(m[curve, CH_CURVE])))
        out[len(out)] = (od.v[curve].mean(), od.v[straight].max(), inside)
    assert out[1][0] > out[0][0] + 1.0 and out[2][1] > out[0][1] + 2.0 and out[3][2] > out[0][2] + 0.1


def test_one_driver_style_twice_gives_two_demonstrations_with_their_own_ids():
    from drive_irl.config import configs_dir, load_driver_style
    from drive_irl.world.generators import make

    calm = load_driver_style(configs_dir() / "drivers" / "calm.toml")
    sc = make("straight", 3, styles=(calm, calm), length_m=200.0)
    assert [d.id for d in sc.demonstrations] == ["human-calm-1", "human-calm-2"]
    assert not np.array_equal(sc.demonstrations[0].odometry.x, sc.demonstrations[1].odometry.x)
