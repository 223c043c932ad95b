"""The scenario spec: validation names the field; draws are reproducible from the seed."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from balbot.hil.sweep.spec import SpecError, load_spec, parse_spec

REPO = Path(__file__).resolve().parents[2]
BASE = {"sweep": {"robots": 10, "seed": 3}, "scenario": [{"name": "c", "trajectory": "circle"}]}


def spec(**over):
    return parse_spec({**BASE, **over}, Path("t.toml"))


@pytest.mark.parametrize("data, words", [
    ({"sweep": {"robots": "ten"}}, ["[sweep] robots", "integer"]),
    ({"sweep": {"robot": 3}}, ["[sweep]", "'robot'"]),
    ({"scenario": []}, ["[[scenario]]"]),
    ({"scenario": [{"trajectory": "circle"}]}, ["#1", "name"]),
    ({"scenario": [{"name": "a", "trajectory": "square"}]}, ["(a) trajectory", "square"]),
    ({"scenario": [{"name": "a", "trajectory": "line", "radius": 1.0}]}, ["radius", "line"]),
    ({"scenario": [{"name": "a", "kind": "yaw_step"}]}, ["(a)", "step"]),
    ({"scenario": [{"name": "a", "paper": "sim5"}]}, ["paper", "sim5"]),
    ({"scenario": [{"name": "a", "trajectory": "line", "faults": ["shove"]}]},
     ["faults", "shove"]),
    ({"plant": {"tyre_wear": {"dist": "uniform", "low": 0.0, "high": 1.0}}},
     ["[plant] tyre_wear", "[plant.pending]"]),
    ({"plant": {"body_mass": {"dist": "gauss", "sd": 1}}}, ["[plant.body_mass] dist", "gauss"]),
    ({"plant": {"body_mass": {"dist": "uniform", "low": 3}}}, ["[plant.body_mass]", "high"]),
    ({"plant": {"body_mass": {"dist": "normal", "mean": 9, "sd": 1, "low": 1, "high": 3}}},
     ["[plant.body_mass]", "mean 9"]),
    ({"params": {"k1": 99.0}}, ["[params] k1", "bounds"]),
    ({"tune": {"wheel_radius": [0.1, 0.2]}}, ["[tune] wheel_radius", "live"]),
    ({"sweep": {"controller": "pid"}}, ["[sweep] controller", "'pid'"]),
    ({"sweep": {"controller": ["smc", "smc"]}}, ["[sweep] controller", "repeats"]),
    ({"sweep": {"controller": []}}, ["[sweep] controller"]),
    ({"sweep": {"controller": [["smc"]]}}, ["[sweep] controller"]),
])
def test_bad_specs_are_refused_naming_the_field(data, words) -> None:
    with pytest.raises(SpecError) as e:
        spec(**data)
    for w in words:
        assert w in str(e.value), str(e.value)


def test_pending_parameters_are_skipped_or_refused_with_strict() -> None:
    data = {**BASE, "plant": {"pending": {"no_such_param": {"dist": "uniform", "low": 0,
                                                            "high": 1},
                                          "body_mass": {"dist": "fixed", "value": 3.0}}}}
    s = parse_spec(data, Path("t.toml"))
    assert s.skipped == ("no_such_param",)
    # a pending name the plant has is drawn like any other (that is how the merge enables it)
    assert [d.name for d in s.dists] == ["body_mass"]
    with pytest.raises(SpecError, match="no_such_param"):
        parse_spec(data, Path("t.toml"), strict=True)


def test_distributions_respect_their_ranges() -> None:
    s = spec(plant={"body_mass": {"dist": "uniform", "rel": 0.3},
                    "com_height": {"dist": "normal", "sd": 0.05, "low": 0.2, "high": 0.25},
                    "half_track": 0.11}).with_robots(300)
    d = s.draws()
    m = [r["body_mass"] for r in d]
    # robot.toml body_mass 2.6 kg: 2.6 * 0.7 = 1.82, 2.6 * 1.3 = 3.38
    assert 1.82 <= min(m) < 1.9 and 3.3 < max(m) <= 3.38
    assert abs(sum(m) / len(m) - 2.6) < 0.06          # uniform mean; sd 0.45/sqrt(300)=0.026
    c = [r["com_height"] for r in d]
    assert 0.2 <= min(c) and max(c) <= 0.25
    assert {r["half_track"] for r in d} == {0.11}


def test_draws_do_not_depend_on_robot_count_or_other_parameters() -> None:
    a = spec(plant={"body_mass": {"dist": "uniform", "rel": 0.3}})
    b = spec(plant={"body_mass": {"dist": "uniform", "rel": 0.3},
                    "com_height": {"dist": "uniform", "rel": 0.2}}).with_robots(25)
    da, db = a.draws(), b.draws()
    assert [r["body_mass"] for r in da] == [r["body_mass"] for r in db[:10]]
    assert [a.robot_seed(i) for i in range(10)] == [b.robot_seed(i) for i in range(10)]
    c = a.with_seed(4).draws()
    assert [r["body_mass"] for r in c] != [r["body_mass"] for r in da]


def test_shapes_take_radius_and_speed() -> None:
    s = spec(scenario=[{"name": "c", "trajectory": "circle", "radius": 0.8, "speed": 0.2},
                       {"name": "p", "paper": "yaw_step"}])
    c, p = s.scenarios
    assert math.isclose(c.rate, 0.2 / 0.8) and c.speed == 0.2     # w = v / r
    assert p.kind == "yaw_step" and p.step == 0.5                   # Table 1's w_r


def test_the_example_specs_load_and_name_what_the_plant_lacks() -> None:
    s = load_spec(REPO / "examples" / "sweep.toml")
    assert s.robots >= 200 and [x.name for x in s.scenarios] == ["circle", "line", "figure8"]
    # issue 8 section 4's envelope: every effect it names is in the plant now (ground_mu
    # since the tyre model), so nothing is skipped and --strict accepts it
    assert s.skipped == () and "ground_mu" in [d.name for d in s.dists]
    assert load_spec(REPO / "examples" / "sweep.toml", strict=True).skipped == ()
    assert len(load_spec(REPO / "examples" / "paper.toml").scenarios) == 4
    # issue 18: the controllers side by side on the adaptation scenarios
    for name in ("paper.toml", "adaptation.toml", "ramp.toml"):
        assert load_spec(REPO / "examples" / name).controllers == ("smc", "fbfn", "lqr")


def test_the_controller_is_a_factor_every_robot_and_scenario_runs_with_each() -> None:
    """[sweep] controller = [...]: 2 robots x 2 scenarios x 3 controllers = 12 jobs, each
    (robot, scenario) pair with the same plant and noise seed under every controller (a
    comparison on the same robots), and robot i the same as in a one-controller sweep."""
    sc = [{"name": "c", "trajectory": "circle"}, {"name": "l", "trajectory": "line"}]
    plant = {"body_mass": {"dist": "uniform", "rel": 0.3}}
    many = parse_spec({"sweep": {"robots": 2, "seed": 3, "controller": ["smc", "fbfn", "lqr"]},
                       "scenario": sc, "plant": plant}, Path("t.toml"))
    one = parse_spec({"sweep": {"robots": 2, "seed": 3, "controller": "fbfn"},
                      "scenario": sc, "plant": plant}, Path("t.toml"))
    jobs = many.jobs()
    assert len(jobs) == 12 and one.controller == "fbfn"
    for r in range(2):
        for name in ("c", "l"):
            js = [j for j in jobs if j.robot == r and j.scenario.name == name]
            assert sorted(j.controller for j in js) == ["fbfn", "lqr", "smc"]
            assert len({(j.seed, j.plant["body_mass"]) for j in js}) == 1
    assert [(j.robot, j.scenario.name, j.seed, j.plant) for j in one.jobs()] == [
        (j.robot, j.scenario.name, j.seed, j.plant) for j in jobs if j.controller == "fbfn"]
    with pytest.raises(SpecError, match="needs one"):
        _ = many.controller     # balbot tune: one controller's gains


def test_a_controller_factor_summary_keeps_the_controllers_apart() -> None:
    from balbot.hil.sweep import summarize

    s = parse_spec({"sweep": {"robots": 2, "seed": 3, "controller": ["smc", "fbfn"]},
                    "scenario": [{"name": "c", "trajectory": "circle"}]}, Path("t.toml"))
    nan = float("nan")
    # hand rows: smc 1 of 2 fell, fbfn none; errors 2 and 4 mm (fbfn), 3 mm (smc)
    rows = [{"robot": j.robot, "scenario": "c", "controller": j.controller, "status": "ok",
             "fell": False, "final_position_error_m": e, "odometry_position_error_m": e,
             "final_heading_error_deg": 0.0, "max_pitch_deg": 1.0, "saturation_s": 0.0,
             "final_speed_error": 0.0, "final_yaw_rate_error": 0.0, "seed": j.seed,
             "rise_time_s": nan, "overshoot_pct": nan, "settling_time_s": nan,
             "steady_state_error": nan, "step_max_pitch_deg": nan}
            for j, e in zip(s.jobs(), (0.003, 0.002, nan, 0.004), strict=True)]
    rows[2]["fell"] = True
    out = summarize(s, rows)
    assert out["controller"] == "smc, fbfn"
    assert out["per_controller"]["smc"]["survival_rate"] == 0.5
    assert out["per_controller"]["fbfn"]["survival_rate"] == 1.0
    assert out["per_scenario"]["c [fbfn]"]["p95_true_error_m"] == pytest.approx(
        0.002 + 0.95 * 0.002)   # numpy's linear percentile of (2, 4) mm
    assert out["per_scenario"]["c [smc]"]["p95_true_error_m"] == pytest.approx(0.003)
