"""TUM trajectory files: round trip, parse errors with file:line, atomic writes."""
import numpy as np
import pytest
import torch

from dgslam.eval import Trajectory, TrajectoryError, read_trajectory, write_trajectory
from dgslam.geometry import se3


def test_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    t = 1305031229.528748 + np.arange(20) / 30.0
    P = se3.se3_exp(torch.as_tensor(rng.normal(0, 1, (20, 6)))).numpy()
    write_trajectory(tmp_path / "x.txt", Trajectory(t, P))
    back = read_trajectory(tmp_path / "x.txt")
    np.testing.assert_allclose(back.timestamps, t, atol=1e-6)
    np.testing.assert_allclose(back.poses, P, atol=1e-8)
    first = (tmp_path / "x.txt").read_text().splitlines()[1].split()
    assert len(first) == 8 and float(first[7]) >= 0  # qw >= 0, xyzw order


def test_reads_tum_groundtruth_style_and_normalises_quaternions(tmp_path):
    f = tmp_path / "g.txt"
    f.write_text("# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n\n1.0 1 2 3 0 0 0 2\n2.0,1,2,3,0,0,0.7071068,0.7071068\n")
    tr = read_trajectory(f)
    assert len(tr) == 2
    np.testing.assert_allclose(tr.poses[0], np.array([[1, 0, 0, 1], [0, 1, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1.0]]))
    np.testing.assert_allclose(tr.poses[1][:2, :2], [[0, -1], [1, 0]], atol=1e-6)


@pytest.mark.parametrize(
    "line,msg",
    [
        ("1.0 1 2 3 0 0 0", r"bad\.txt:3: expected 8 fields"),
        ("1.0 1 2 abc 0 0 0 1", r"bad\.txt:3: 'abc' is not a number"),
        ("1.0 1 2 3 0 0 0 0", r"bad\.txt:3: zero quaternion"),
        ("1.0 1 2 nan 0 0 0 1", r"bad\.txt:3: non-finite"),
    ],
)
def test_parse_errors_name_file_and_line(tmp_path, line, msg):
    f = tmp_path / "bad.txt"
    f.write_text(f"# header\n0.5 0 0 0 0 0 0 1\n{line}\n")
    with pytest.raises(TrajectoryError, match=msg):
        read_trajectory(f)


def test_nonfinite_keep_or_drop_and_missing(tmp_path):
    f = tmp_path / "n.txt"
    f.write_text("0 0 0 0 0 0 0 1\n1 -inf -inf -inf -inf -inf -inf -inf\n2 0 0 0 0 0 0 1\n")
    kept = read_trajectory(f, nonfinite="keep")
    assert len(kept) == 3 and kept.finite.tolist() == [True, False, True]
    assert len(read_trajectory(f, nonfinite="drop")) == 2
    with pytest.raises(TrajectoryError, match="missing trajectory file"):
        read_trajectory(tmp_path / "none.txt")
    (tmp_path / "e.txt").write_text("# only a comment\n")
    with pytest.raises(TrajectoryError, match="no poses"):
        read_trajectory(tmp_path / "e.txt")


def test_write_is_atomic(tmp_path, monkeypatch):
    f = tmp_path / "out" / "est.txt"
    tr = Trajectory(np.arange(3.0), np.tile(np.eye(4), (3, 1, 1)))
    write_trajectory(f, tr)
    before = f.read_text()
    import dgslam.data.tum_format as tf

    def boom(*a, **k):
        raise RuntimeError("crash while formatting")

    monkeypatch.setattr("dgslam.eval.trajectory.format_tum_lines", boom)
    with pytest.raises(RuntimeError):
        write_trajectory(f, tr)
    assert f.read_text() == before
    assert sorted(p.name for p in f.parent.iterdir()) == ["est.txt"]
    assert tf.format_tum_lines  # the real formatter untouched
