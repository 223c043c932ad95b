"""Reference trajectories and the metrics every runner reports."""

import math

import numpy as np
import pytest
from balbot.codegen.robot import load
from balbot.common import metrics
from balbot.hil.trajectories import TrajectoryError, make


@pytest.fixture(scope="module")
def robot():
    return load()


def test_circle_has_the_papers_radius_and_closes(robot):
    tr = make("circle", robot, duration=30)
    v, w = robot["trajectory_speed"], robot["trajectory_rate"]
    radius = v / w
    xy = tr.pose[:, :2]
    np.testing.assert_allclose(np.hypot(xy[:, 0], xy[:, 1] - radius), radius, atol=1e-9)
    x, y, th, vr, wr = tr.at(2 * math.pi / w)
    assert (x, y) == pytest.approx((0, 0), abs=1e-7)  # linear interpolation of 1 ms samples
    assert (vr, wr) == (v, w)


def test_line_runs_along_x(robot):
    x, y, th, v, w = make("line", robot, duration=10).at(4.0)
    assert (x, y, th) == pytest.approx((4.0 * robot["trajectory_speed"], 0, 0))


def test_figure8_returns_to_the_start_after_two_laps(robot):
    lap = 2 * math.pi / robot["trajectory_rate"]
    tr = make("figure8", robot, duration=2 * lap + 1)
    x, y, th, _, _ = tr.at(2 * lap)
    assert (x, y) == pytest.approx((0, 0), abs=1e-6)
    assert max(tr.pose[:, 1]) > 0.9 and min(tr.pose[:, 1]) < -0.9  # both loops


def test_velocity_profile_file_is_integrated(tmp_path, robot):
    f = tmp_path / "prof.csv"
    f.write_text("t,v,w\n0,0.2,0\n5,0.2,0.4\n")
    x, y, th, v, w = make(str(f), robot, duration=10).at(5.0)
    assert (x, y, th) == pytest.approx((1.0, 0, 0), abs=1e-9)
    assert w == pytest.approx(0.4)


def test_waypoint_file_passes_through_each_waypoint(tmp_path, robot):
    f = tmp_path / "wp.csv"
    pts = [(1.0, 0.0), (1.5, 1.0), (0.0, 1.5)]
    f.write_text("x,y\n" + "".join(f"{x},{y}\n" for x, y in pts))
    tr = make(str(f), robot, duration=1)
    for p in pts:
        assert np.min(np.hypot(tr.pose[:, 0] - p[0], tr.pose[:, 1] - p[1])) < 2e-3
    assert np.all(tr.mu[:-1, 0] > 0)  # v_r never drops to zero (eq. 42 needs it)


@pytest.mark.parametrize("content, match", [("a,b\n1,2\n", "need columns"),
                                            ("t,v,w\n1,0,0\n0,0,0\n", "increase"),
                                            ("t,v,w\n0,x,0\n", "could not convert")])
def test_malformed_trajectory_files_are_refused_with_the_reason(tmp_path, robot, content, match):
    f = tmp_path / "bad.csv"
    f.write_text(content)
    with pytest.raises(TrajectoryError, match=match):
        make(str(f), robot)


def test_unknown_trajectory_names_the_choices(robot):
    with pytest.raises(TrajectoryError, match="line, circle, figure8"):
        make("spiral", robot)


def test_metrics_use_the_last_ten_seconds():
    t = np.arange(0, 30, 0.01)
    err = np.where(t < 19.5, 0.5, 0.003)
    m = metrics.compute(t, pitch=np.where(t < 1, 0.5, 0.01), roll=np.zeros_like(t), x=t,
                        y=err, theta=np.full_like(t, 0.02), x_ref=t, y_ref=np.zeros_like(t),
                        theta_ref=np.zeros_like(t))
    assert m["final_position_error_m"] == pytest.approx(0.003)
    assert m["final_pitch_deg"] == pytest.approx(math.degrees(0.01))
    assert m["final_heading_error_deg"] == pytest.approx(math.degrees(0.02))
    assert m["max_pitch_deg"] == pytest.approx(math.degrees(0.5))
    assert not m["fell"]
    assert set(metrics.KEYS) <= set(m)
