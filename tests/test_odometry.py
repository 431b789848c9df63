import numpy as np
import pytest

from drive_irl.errors import InputError
from drive_irl.world.odometry import Odometry, parse_odometry_csv, read_odometry_csv


def csv(rows, header="t,x,y,yaw,v"):
    return header + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n"


GOOD = [(0.0, 0, 0, 0, 1), (0.1, 0.1, 0, 0, 1), (0.2, 0.2, 0, 0, 1)]


def test_reads_and_interpolates(tmp_path):
    p = tmp_path / "o.csv"
    p.write_text(csv(GOOD))
    od = read_odometry_csv(p)
    s = od.at([0.05, 0.15])
    np.testing.assert_allclose(s["x"], [0.05, 0.15])
    assert od.a is not None and od.delta is not None


@pytest.mark.parametrize(
    "text, needle",
    [
        (csv([(0.0, 0, 0, 0, 1), (0.2, 0, 0, 0, 1), (0.1, 0, 0, 0, 1)]), "not sorted"),
        (csv([(0.0, 0, 0, 0, 1), (0.0, 0, 0, 0, 1), (0.1, 0, 0, 0, 1)]), "duplicate time"),
        (csv([(0.0, 0, 0, 0, 1), (0.1, "nan", 0, 0, 1), (0.2, 0, 0, 0, 1)]), "NaN"),
        (csv([(0.0, 0, 0, 0, 1)]), "too few rows"),
        (csv(GOOD, header="t,x,y,v,yaw_rate"), "missing column 'yaw'"),
        (csv([(0.0, 0, 0, 0, 1), (0.1, "abc", 0, 0, 1)]), "not a number"),
        (csv([(0.0, 0, 0, 0, -1), (0.1, 0, 0, 0, 1)]), "speed must be >= 0"),
        ("", "empty file"),
    ],
)
def test_rejects_bad_csv(text, needle):
    with pytest.raises(InputError) as e:
        parse_odometry_csv(text, "o.csv")
    assert needle in str(e.value) and "o.csv" in str(e.value)


def test_interpolation_outside_record_is_an_error():
    od = Odometry.from_columns({"t": [0, 1], "x": [0, 1], "y": [0, 0], "yaw": [0, 0], "v": [1, 1]})
    with pytest.raises(InputError, match="outside the record"):
        od.at(1.5)


def test_csv_roundtrip(tmp_path):
    od = Odometry.from_columns({"t": [0, 1, 2], "x": [0, 1, 2], "y": [0, 0, 1], "yaw": [0, 0.1, 0.2], "v": [1, 1, 1.5]})
    od.write_csv(tmp_path / "o.csv")
    back = read_odometry_csv(tmp_path / "o.csv")
    np.testing.assert_allclose(back.x, od.x, atol=1e-6)
    np.testing.assert_allclose(back.delta, od.delta, atol=1e-6)
