import tarfile

import numpy as np
import pytest

from .conftest import DATA, SHARED

pytest.importorskip("commonroad")

from drive_irl.errors import InputError  # noqa: E402
from drive_irl.world.commonroad_import import import_commonroad  # noqa: E402
from drive_irl.world.maps import rasterize  # noqa: E402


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


def test_not_commonroad(tmp_path):
    p = tmp_path / "x.xml"
    p.write_text("<html>nope</html>")
    with pytest.raises(InputError, match="not a readable CommonRoad scenario"):
        import_commonroad(p)


@pytest.mark.slow
@pytest.mark.skipif(not (SHARED / "data/commonroad/ngsim.tar.xz").is_file(), reason="../shared/data absent")
def test_ngsim_archive(tmp_path, capsys):
    with tarfile.open(SHARED / "data/commonroad/ngsim.tar.xz") as tf:
        members = [m for m in tf.getmembers() if m.name.endswith(".xml")]
        tf.extractall(tmp_path, members=members, filter="data")
    counts = {}
    for m in members:
        sc = import_commonroad(tmp_path / m.name)
        counts[m.name.split("/")[-1]] = len(sc.demonstrations)
    total = sum(counts.values())
    with capsys.disabled():
        print(f"\nNGSIM: {len(counts)} scenarios, {total} demonstrations of at least 3 s")
    assert len(counts) >= 50 and total >= 500
