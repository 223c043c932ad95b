"""balbot tune's pieces that need no runs: the search space, the ranking, the file."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from balbot.cli.commands.tune import objective_value, search_space, write_params
from balbot.codegen.robot import load
from balbot.hil.sweep.spec import parse_spec

BASE = {"sweep": {"robots": 2}, "scenario": [{"name": "c", "trajectory": "circle"}]}


def test_default_space_is_the_smc_gains_within_a_factor_3_and_their_bounds() -> None:
    space = search_space(parse_spec(BASE, Path("t.toml")), load())
    # robot.toml: k_s2 = 10 in [0, 200] -> 10/3 .. 30; k_i_speed = 0.6 in [0, 2] -> 0.2 .. 1.8
    assert space["k_s2"] == pytest.approx((10 / 3, 30.0))
    assert space["k_i_speed"] == pytest.approx((0.2, 1.8))
    assert "k_roll_rate" not in space                      # knees: not in the default set
    assert "max_speed" not in space and "lqr_q_pitch" not in space
    lqr = search_space(parse_spec({**BASE, "sweep": {"robots": 2, "controller": "lqr"}},
                                  Path("t.toml")), load())
    assert "k_s2" not in lqr and "k1" in lqr


def test_survival_ranks_before_error() -> None:
    # all up with 0.5 m P95 beats one fall in ten with 1 mm
    assert objective_value(1.0, 0.5) < objective_value(0.9, 0.001)
    assert objective_value(1.0, 0.001) < objective_value(1.0, 0.002)
    assert objective_value(0.0, float("inf")) > objective_value(0.0, 0.9)


def test_the_parameter_file_is_a_flat_params_table(tmp_path: Path) -> None:
    f = tmp_path / "g.toml"
    write_params(f, {"k1": 1.25, "alpha": 3.0}, "two lines\nof header")
    data = tomllib.loads(f.read_text())
    assert data == {"params": {"alpha": 3.0, "k1": 1.25}}


def test_score_is_the_survival_rate_and_the_p95_of_the_survivors_errors() -> None:
    from balbot.hil.sweep import score

    # 20 survivors with 1..20 mm, 5 fallen runs lying 3 m off. By hand: survival 20/25 =
    # 0.8; P95 of the survivors (linear between order statistics, numpy's default): rank
    # 0.95 * (20 - 1) = 18.05 -> 19 mm + 0.05 * (20 - 19) mm = 19.05 mm. Counting the fallen
    # runs would give 3 m.
    rows = ([{"fell": False, "final_position_error_m": i / 1000} for i in range(1, 21)]
            + [{"fell": True, "final_position_error_m": 3.0}] * 5)
    surv, p95 = score(rows)
    assert surv == pytest.approx(0.8)
    assert p95 == pytest.approx(0.01905, rel=1e-12)
    assert score([{"fell": True, "final_position_error_m": 0.0}]) == (0.0, float("inf"))
