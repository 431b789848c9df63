import concurrent.futures as cf
import json
import math
import multiprocessing as mp
import tarfile

import numpy as np
import pytest

from drive_irl.errors import InputError
from drive_irl.world.commonroad_import import import_commonroad
from drive_irl.world.maps import rasterize

from .conftest import DATA, SHARED


def test_bsd_us101_sample_becomes_a_scenario_with_demonstrations():
    sc = import_commonroad(DATA / "USA_US101-4_1_T-1.xml")
    assert len(sc.demonstrations) >= 15
    assert len(sc.lanes) > 1 and len(sc.road_edges) >= 2
    fmap = rasterize(sc)
    from drive_irl.world.maps import bilinear

    # the recorded cars drive on the drivable area of the imported map
    inside = 0
    total = 0
    for d in sc.demonstrations:
        m = bilinear(fmap, d.odometry.x, d.odometry.y)
        inside += int((m[:, 7] > 0.5).sum())
        total += len(d.odometry.x)
    assert inside / total > 0.95
    for d in sc.demonstrations:  # smoothed: plausible derivatives
        assert np.median(np.abs(d.odometry.a)) < 2.0 and np.percentile(np.abs(d.odometry.a), 95) < 5.0
    # every recorded car is a moving vehicle with its own size; each demonstration is one of them
    assert len(sc.vehicles) == sc.meta["recorded_vehicles"] == 22
    ids = {v.id for v in sc.vehicles}
    assert {d.id for d in sc.demonstrations} <= ids
    sizes = {(v.length_m, v.width_m) for v in sc.vehicles}
    assert len(sizes) > 3 and all(2.0 < ln < 20.0 and 1.0 < w < 3.0 for ln, w in sizes)


def test_not_commonroad(tmp_path):
    p = tmp_path / "x.xml"
    p.write_text("<html>nope</html>")
    with pytest.raises(InputError, match="not a CommonRoad file: its root element is <html>"):
        import_commonroad(p)


def _demonstrations(path) -> int:
    return len(import_commonroad(path).demonstrations)


@pytest.mark.slow
@pytest.mark.skipif(not (SHARED / "data/commonroad/ngsim.tar.xz").is_file(), reason="../shared/data absent")
def test_ngsim_archive(tmp_path, capsys):
    with tarfile.open(SHARED / "data/commonroad/ngsim.tar.xz") as tf:
        members = [m for m in tf.getmembers() if m.name.endswith(".xml")]
        tf.extractall(tmp_path, members=members, filter="data")
    with cf.ProcessPoolExecutor(2, mp_context=mp.get_context("fork")) as pool:  # the CI machine's two cores
        n = pool.map(_demonstrations, [tmp_path / m.name for m in members])
        counts = {m.name.split("/")[-1]: k for m, k in zip(members, n, strict=True)}
    total = sum(counts.values())
    with capsys.disabled():
        print(f"\nNGSIM: {len(counts)} scenarios, {total} demonstrations of at least 3 s")
    assert len(counts) >= 50 and total >= 500


def test_import_takes_files_folders_and_globs_and_tables_what_it_kept(tmp_path, capsys):
    """One output folder, a table (file, cars, usable cars, cycles, other road users, stop lines, obstacles) and a
    warning for each file without a car longer than the planning horizon (such files are not written)."""
    import shutil

    from .conftest import run_cli

    src = tmp_path / "in"
    (src / "sub").mkdir(parents=True)
    shutil.copy(DATA / "USA_US101-4_1_T-1.xml", src / "sub" / "a.xml")
    shutil.copy(DATA / "USA_US101-4_1_T-1.xml", tmp_path / "b.xml")
    code, out, err = run_cli(["import", "commonroad", src, str(tmp_path / "b*.xml"), "--out", tmp_path / "o"], capsys)
    assert code == 0, err
    table = [ln.split() for ln in out.splitlines() if ln.split() and ln.split()[0].endswith(".xml")]
    assert sorted(r[0] for r in table) == ["a.xml", "b.xml"] and table[0][1:] == table[1][1:]
    cars, usable, cycles, vehicles, lines, obstacles = map(int, table[0][1:])
    assert cars == 22 and 0 < usable < cars and cycles > 0 and lines == obstacles == 0
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["a.json", "b.json"]
    assert vehicles == len(json.loads((tmp_path / "o" / "a.json").read_text())["vehicles"]) == 22  # as the JSON holds
    # a horizon no recorded car covers: warnings, nothing written, exit 1
    cfg = tmp_path / "long.toml"
    cfg.write_text("[planner]\nhorizon_steps = 32\ntransition_s = 1.0\n")
    code, _, err = run_cli(["import", "commonroad", src, "--config", cfg, "--out", tmp_path / "p"], capsys)
    assert code == 1 and "warning:" in err and "no file had a recorded car longer than the 32 s horizon" in err
    assert not list((tmp_path / "p").glob("*.json"))


def test_import_of_a_folder_with_a_broken_file_imports_the_rest(tmp_path, capsys):
    import shutil

    from .conftest import run_cli

    src = tmp_path / "in"
    src.mkdir()
    shutil.copy(DATA / "USA_US101-4_1_T-1.xml", src / "good.xml")
    (src / "broken.xml").write_text("<commonRoad><oops")
    code, out, err = run_cli(["import", "commonroad", src, "--out", tmp_path / "o"], capsys)
    assert code == 1 and "broken.xml" in err and "1 of 2 file(s) could not be read" in err
    assert [p.name for p in (tmp_path / "o").iterdir()] == ["good.json"]
    assert "Traceback" not in err


def _write_2024(xml, folder):
    """The 2020a XML scenario written as a CommonRoad 2024 scenario: NAME-SC.pb, its map and dynamic files."""
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.file_writer import CommonRoadFileWriter
    from commonroad.common.writer.file_writer_interface import OverwriteExistingFile

    folder.mkdir(parents=True, exist_ok=True)
    cr, pps = CommonRoadFileReader(str(xml)).open()
    w = CommonRoadFileWriter(cr, pps)
    always = OverwriteExistingFile.ALWAYS
    w.write_map_to_file(
        str(folder / f"{cr.scenario_id.country_id}_{cr.scenario_id.map_name}-{cr.scenario_id.map_id}.pb"), always
    )
    w.write_scenario_to_file(str(folder / f"{cr.scenario_id}-SC.pb"), always)
    w.write_dynamic_to_file(str(folder / f"{cr.scenario_id}.pb"), always)
    return sorted(folder.glob("*.pb"))


def test_a_commonroad_2024_scenario_imports_as_its_2020a_file_does(tmp_path, capsys):
    """The 2024 format (protobuf: a scenario file NAME-SC.pb naming its map and dynamic files) gives the same
    scenario as the 2020a XML it was written from, whether the folder or the scenario file is given; a map or
    dynamic file alone, or a scenario file without its dynamic file, is a one-line error."""
    import json
    import shutil

    from .conftest import run_cli

    files = _write_2024(DATA / "USA_US101-4_1_T-1.xml", tmp_path / "pb")
    assert len(files) == 3
    code, out, err = run_cli(["import", "commonroad", DATA / "USA_US101-4_1_T-1.xml", "--out", tmp_path / "x"], capsys)
    assert code == 0, err
    code, out, err = run_cli(["import", "commonroad", tmp_path / "pb", "--out", tmp_path / "o"], capsys)
    assert code == 0, err
    assert [p.name for p in (tmp_path / "o").iterdir()] == ["USA_US101-4_1_T-1.json"]
    a = json.loads((tmp_path / "o" / "USA_US101-4_1_T-1.json").read_text())
    b = json.loads((tmp_path / "x" / "USA_US101-4_1_T-1.json").read_text())
    assert a.pop("meta")["source"] == "USA_US101-4_1_T-1-SC.pb"
    b.pop("meta")
    assert a == b
    # a map or dynamic file alone
    for f in files:
        if not f.name.endswith("-SC.pb"):
            code, _, err = run_cli(["import", "commonroad", f, "--out", tmp_path / "m"], capsys)
            assert code == 1 and "give its scenario file (NAME-SC.pb)" in err and "Traceback" not in err
    # the scenario file without its dynamic file beside it
    lone = tmp_path / "lone"
    lone.mkdir()
    sc_file = next(f for f in files if f.name.endswith("-SC.pb"))
    shutil.copy(sc_file, lone / sc_file.name)
    code, _, err = run_cli(["import", "commonroad", lone / sc_file.name, "--out", tmp_path / "n"], capsys)
    assert code == 1 and "file USA_US101-4" in err and "is not beside it" in err and "Traceback" not in err


def test_speed_limits_come_from_the_file_the_location_table_or_the_flag_never_from_recorded_speeds(tmp_path):
    sc = import_commonroad(DATA / "USA_US101-4_1_T-1.xml")  # no limit in the file: US-101 from the table
    assert all(ln.speed_limit_mps == pytest.approx(65 * 0.44704) for ln in sc.lanes)
    assert "speed_limits.toml [USA_US101]" in sc.meta["speed_limit_source"]
    sc = import_commonroad(DATA / "USA_US101-4_1_T-1.xml", speed_limit_mps=20.0)
    assert {ln.speed_limit_mps for ln in sc.lanes} == {20.0} and sc.meta["speed_limit_source"] == "--speed-limit"
    # a location the table does not know and a file without limits: refused, naming the file
    other = tmp_path / "ZAM_Nowhere-1_1_T-1.xml"
    other.write_text((DATA / "USA_US101-4_1_T-1.xml").read_text().replace("USA_US101-4_1_T-1", "ZAM_Nowhere-1_1_T-1"))
    with pytest.raises(InputError, match="ZAM_Nowhere-1_1_T-1.xml.*no speed limit.*--speed-limit"):
        import_commonroad(other)


@pytest.mark.skipif(not SHARED.is_dir(), reason="../shared not present")
def test_a_file_with_max_speed_signs_keeps_them():
    sc = import_commonroad(SHARED / "data" / "commonroad" / "bsd" / "USA_Lanker-1_1_T-1.xml")
    assert {round(ln.speed_limit_mps, 4) for ln in sc.lanes} == {11.176, 13.4112}  # 25 and 30 mph lanelets
    assert sc.meta["speed_limit_source"].startswith("the file")


def _shapes():
    """Rectangle and circle classes of the installed commonroad-io (renamed in 2026.1)."""
    try:
        from commonroad.geometry.obstacle_shapes.circle_obstacle_shape import CircleObstacleShape as Circle
        from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape as Rect
    except ImportError:
        from commonroad.geometry.shape import Circle
        from commonroad.geometry.shape import Rectangle as Rect
    return (lambda length, width: Rect(length=length, width=width)), (lambda r: Circle(radius=r))


def test_static_obstacles_other_road_users_and_traffic_lights_are_imported(tmp_path):
    """A parked car and a road user without a track become obstacles (off the drivable area); a pedestrian and a
    truck are vehicles of their own size but no demonstrations; a traffic light is a stop line red while it is."""
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
    from commonroad.common.util import FileFormat
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType, StaticObstacle
    from commonroad.scenario.state import CustomState, InitialState
    from commonroad.scenario.traffic_light import (
        TrafficLight,
        TrafficLightCycle,
        TrafficLightCycleElement,
        TrafficLightState,
    )
    from commonroad.scenario.trajectory import Trajectory

    from drive_irl.world.maps import bilinear
    from drive_irl.world.scenario import read_scenario, write_scenario

    rect, circle = _shapes()
    cr, pps = CommonRoadFileReader(str(DATA / "USA_US101-4_1_T-1.xml")).open()
    recorded = {f"vehicle-{o.obstacle_id}" for o in cr.dynamic_obstacles}
    ll = cr.lanelet_network.find_lanelet_by_id(2)
    c = ll.center_vertices[len(ll.center_vertices) // 2]
    at = lambda p, k=0: InitialState(position=np.asarray(p, float), orientation=0.0, velocity=0.0, time_step=k)  # noqa: E731
    cr.add_objects(StaticObstacle(cr.generate_object_id(), ObstacleType.PARKED_VEHICLE, rect(4.0, 2.0), at(c)))
    cr.add_objects(DynamicObstacle(cr.generate_object_id(), ObstacleType.CAR, rect(4.0, 1.8), at(c + [0.0, 30.0])))

    def mover(kind, shape, offset):
        states = [
            CustomState(position=c + offset + [0.5 * k, 0.0], orientation=0.0, velocity=5.0, time_step=k)
            for k in range(1, 60)
        ]
        pred = TrajectoryPrediction(Trajectory(1, states), shape)
        return DynamicObstacle(cr.generate_object_id(), kind, shape, at(c + offset), pred)

    cr.add_objects(mover(ObstacleType.PEDESTRIAN, circle(0.4), np.array([0.0, 3.0])))
    cr.add_objects(mover(ObstacleType.TRUCK, rect(12.0, 2.5), np.array([0.0, -6.0])))
    cycle = [
        TrafficLightCycleElement(TrafficLightState.GREEN, 150),
        TrafficLightCycleElement(TrafficLightState.RED, 300),
    ]
    cr.add_objects(TrafficLight(cr.generate_object_id(), c, TrafficLightCycle(cycle)), lanelet_ids={2})
    path = tmp_path / "USA_US101-4_1_T-1.xml"
    CommonRoadFileWriter(cr, pps, "test", "test", "test", file_format=FileFormat.XML).write_to_file(
        str(path), OverwriteExistingFile.ALWAYS
    )
    sc = import_commonroad(path)
    assert sorted(o.id.split("-")[0] for o in sc.obstacles) == ["standing", "static"]
    static = next(o for o in sc.obstacles if o.id.startswith("static"))
    ext = static.polygon.max(axis=0) - static.polygon.min(axis=0)
    assert ext == pytest.approx([4.0, 2.0], abs=1e-3)
    fmap = rasterize(sc)
    assert bilinear(fmap, np.array([c[0]]), np.array([c[1]]))[0, 7] < 0  # not drivable
    sizes = {v.id: (v.length_m, v.width_m) for v in sc.vehicles}
    demos = {d.id for d in sc.demonstrations}
    others = [vid for vid in sizes if vid not in recorded]
    assert sorted(sizes[v] for v in others) == [pytest.approx((0.8, 0.8)), pytest.approx((12.0, 2.5))]
    assert not set(others) & demos and len(demos) >= 15
    # the light: green for 15 s, then red for 30 s, again and again; no recorded car crosses it while red
    (line,) = sc.stop_lines
    assert line.red[0] == pytest.approx((15.0, 45.0)) and line.red[1][0] == pytest.approx(60.0)
    assert sc.meta["import_warnings"] == []
    write_scenario(sc, tmp_path / "s.json")
    back = read_scenario(tmp_path / "s.json")
    assert len(back.stop_lines) == 1 and back.stop_lines[0].red == line.red and len(back.obstacles) == 2


def test_road_users_of_any_state_type_are_imported(tmp_path, capsys):
    """A pedestrian of point-mass states (velocity components, no heading) and a bicycle of states with only a
    position get their speed and heading from the states or the motion; one whose states have no exact
    position is left out with a warning."""
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
    from commonroad.common.util import FileFormat
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
    from commonroad.scenario.state import CustomState, InitialState, PMState
    from commonroad.scenario.trajectory import Trajectory

    rect, circle = _shapes()
    cr, pps = CommonRoadFileReader(str(DATA / "USA_US101-4_1_T-1.xml")).open()
    c = np.array([10.0, 5.0])

    def user(kind, shape, states):
        init = InitialState(position=states[0].position - [0.1, 0.0], orientation=0.0, velocity=3.0, time_step=0)
        pred = TrajectoryPrediction(Trajectory(1, states), shape)
        oid = cr.generate_object_id()
        cr.add_objects(DynamicObstacle(oid, kind, shape, init, pred))
        return f"vehicle-{oid}"

    walker = user(
        ObstacleType.PEDESTRIAN,
        circle(0.3),
        [PMState(position=c + [0.3 * k, 0.4 * k], velocity=3.0, velocity_y=4.0, time_step=k) for k in range(1, 40)],
    )
    cyclist = user(
        ObstacleType.BICYCLE,
        rect(1.8, 0.6),
        [CustomState(position=c + [0.0, 0.5 * k], time_step=k) for k in range(1, 40)],
    )
    path = tmp_path / "USA_US101-4_1_T-1.xml"
    CommonRoadFileWriter(cr, pps, "test", "test", "test", file_format=FileFormat.XML).write_to_file(
        str(path), OverwriteExistingFile.ALWAYS
    )
    sc = import_commonroad(path)
    v = {x.id: x for x in sc.vehicles}
    assert v[walker].track.v[10:-5] == pytest.approx(5.0, abs=1e-6)  # |(3, 4)| m/s
    assert v[walker].track.yaw[10:-5] == pytest.approx(math.atan2(4.0, 3.0), abs=3e-3)  # from the motion
    assert v[cyclist].track.v[10:-5] == pytest.approx(5.0, abs=1e-3)  # 0.5 m a 0.1 s step
    assert v[cyclist].track.yaw[10:-5] == pytest.approx(math.pi / 2, abs=3e-3)
    assert (v[cyclist].length_m, v[cyclist].width_m) == pytest.approx((1.8, 0.6))
    assert walker not in {d.id for d in sc.demonstrations} and sc.meta["recorded_cars"] == 22
    assert sc.meta["import_warnings"] == []
    # a road user whose states carry no exact position (set-valued, as a set-based prediction's)
    from drive_irl.world.commonroad_import import _track_arrays

    assert _track_arrays([CustomState(position=rect(1.0, 1.0), time_step=k) for k in range(5)], 0.1) is None


@pytest.mark.skipif(not SHARED.is_dir(), reason="../shared not present")
def test_a_traffic_light_the_recorded_cars_cross_while_red_is_left_out_with_a_warning(tmp_path, capsys):
    from drive_irl.world.commonroad_import import red_crossings

    from .conftest import run_cli

    path = SHARED / "data" / "commonroad" / "bsd" / "USA_Peach-4_8_T-1.xml"
    sc = import_commonroad(path)
    (note,) = sc.meta["import_warnings"]
    assert "traffic light 43920: 3 recorded cars cross its stop line while red" in note
    assert sorted({ln.id.split("-")[1] for ln in sc.stop_lines}) == ["43918", "43919", "43921"]
    assert all(ln.red and not red_crossings(ln, sc.vehicles, 0.0) for ln in sc.stop_lines)
    code, _, err = run_cli(["import", "commonroad", path, "--out", tmp_path / "o"], capsys)
    assert code == 0 and "warning: USA_Peach-4_8_T-1.xml: traffic light 43920" in err


def test_import_writes_only_what_the_reader_accepts(tmp_path, capsys):
    """A lanelet with a coordinate of 1e300, and an XML file whose root is not <commonRoad>: each refused with
    one line naming the file, nothing written, exit 1; a good file beside them is still imported."""
    import shutil

    from .conftest import run_cli

    text = (DATA / "USA_US101-4_1_T-1.xml").read_text()
    i = text.index("<x>")
    (tmp_path / "far.xml").write_text(text[:i] + "<x>1e300" + text[text.index("</x>", i) :])
    (tmp_path / "foreign.xml").write_text('<?xml version="1.0"?>\n<!-- <commonRoad> -->\n<foo><commonRoad/></foo>\n')
    shutil.copy(DATA / "USA_US101-4_1_T-1.xml", tmp_path / "good.xml")
    code, out, err = run_cli(["import", "commonroad", tmp_path, "--out", tmp_path / "o"], capsys)
    assert code == 1 and "Traceback" not in err and "Warning" not in err, err
    assert f"error: {tmp_path / 'far.xml'}: lanelet" in err and "within 1e+08 m" in err, err
    assert f"error: {tmp_path / 'foreign.xml'}: not a CommonRoad file: its root element is <foo>" in err, err
    assert sorted(q.name for q in (tmp_path / "o").iterdir()) == ["good.json"]
