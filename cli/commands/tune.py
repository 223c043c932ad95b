"""`balbot tune SPEC.toml --trials N --out GAINS.toml`: Optuna search over the live-tunable
gains, each trial scored on a sweep of the spec (survival first, then the P95 true position
error); writes the best gains as a parameter file (``[params]`` name = value, as `balbot
param load` and `balbot gen --params` read it) and a report comparing them with the
defaults on held-out robots (the same spec drawn with another seed)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from balbot.host.errors import BalbotError

#: Searched when the spec has no [tune] table (per controller: the LQR weights are not
#: live parameters, so its search is the yaw and motion-generator gains).
DEFAULT_SECTIONS = {"smc": ("gains.balance", "gains.yaw", "gains.motion"),
                    "fbfn": ("gains.balance", "gains.yaw", "gains.motion", "gains.fbfn"),
                    "lqr": ("gains.yaw", "gains.motion")}
#: Without a [tune] range the search stays within this factor of the default (and within
#: robot.toml's bounds): the bounds alone are wide enough that most draws just fall.
DEFAULT_FACTOR = 3.0


def add_parser(sub: argparse._SubParsersAction) -> None:
    from balbot.cli.commands.sweep import add_engine_arguments

    p = sub.add_parser("tune", help="search the live gains for the best sweep result",
                       description=__doc__)
    p.add_argument("spec", help="scenario spec (TOML; its [tune] table may set the ranges)")
    p.add_argument("--trials", type=int, required=True, help="Optuna trials")
    add_engine_arguments(p)
    p.add_argument("--seed", type=int, default=0, help="Optuna sampler seed")
    p.add_argument("--holdout-seed", type=int,
                   help="spec seed of the held-out robots (default: the spec's seed + 1)")
    p.add_argument("--holdout-robots", type=int, help="held-out robots (default: the spec's)")
    p.add_argument("--out", required=True, help="parameter file to write (TOML)")
    p.set_defaults(func=run)


def search_space(spec: Any, robot: Any) -> dict[str, tuple[float, float]]:
    if spec.tune:
        return dict(spec.tune)
    space = {}
    for p in robot.tunables():
        if p.section in DEFAULT_SECTIONS[spec.controller] and p.value > 0:
            lo, hi = p.value / DEFAULT_FACTOR, p.value * DEFAULT_FACTOR
            space[p.name] = (max(lo, p.min if p.min is not None else lo),
                             min(hi, p.max if p.max is not None else hi))
    return space


def objective_value(survival: float, p95: float) -> float:
    """Lower is better: survival dominates (1000 per unit), then the P95 error in m."""
    return 1000.0 * (1.0 - survival) + (p95 if math.isfinite(p95) else 1.0)


def write_params(path: Path, params: dict[str, float], header: str) -> None:
    lines = [f"# {h}" for h in header.splitlines()] + ["[params]"]
    lines += [f"{k} = {v!r}" for k, v in sorted(params.items())]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def run(args: argparse.Namespace) -> int:
    try:
        import optuna
    except ImportError:
        raise BalbotError("balbot tune needs optuna: pip install optuna") from None
    from balbot.cli.commands.sweep import engine, load, progress
    from balbot.codegen.robot import load as load_robot
    from balbot.hil.sweep import run_sweep, score

    if args.trials < 1:
        raise BalbotError("--trials must be at least 1")
    spec = load(args)
    if len(spec.controllers) != 1:
        raise BalbotError(f"{spec.path}: [sweep] controller lists "
                          f"{', '.join(spec.controllers)}: tune searches one controller's "
                          f"gains; give one")
    robot = load_robot()
    space = search_space(spec, robot)
    if not space:
        raise BalbotError("nothing to tune: the spec's [tune] table is empty")
    defaults = {k: robot[k] for k in space}
    holdout = spec.with_seed(spec.seed + 1 if args.holdout_seed is None else args.holdout_seed)
    if args.holdout_robots is not None:
        holdout = holdout.with_robots(args.holdout_robots)
    if holdout.seed == spec.seed:
        raise BalbotError("--holdout-seed must differ from the spec's seed")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="minimize",
                                sampler=optuna.samplers.TPESampler(seed=args.seed))
    study.enqueue_trial(defaults)                    # trial 0: the defaults themselves
    log: list[dict[str, Any]] = []
    with engine(args) as eng:
        with progress(args.trials, "trials", label="tune") as cb:
            def objective(trial: Any) -> float:
                params = {k: trial.suggest_float(k, lo, hi, log=lo > 0)
                          for k, (lo, hi) in space.items()}
                surv, p95 = score(run_sweep(spec, eng, params=params))
                log.append({"trial": trial.number, "survival_rate": surv,
                            "p95_true_error_m": p95 if math.isfinite(p95) else None,
                            "params": params})
                cb(trial.number, {"fell": surv < 1.0})
                return objective_value(surv, p95)

            study.optimize(objective, n_trials=args.trials)
        best = dict(study.best_trial.params)
        h_def = score(run_sweep(holdout, eng, params=defaults))
        h_best = score(run_sweep(holdout, eng, params=best))
    beaten = h_best[0] >= h_def[0] and h_best[1] < h_def[1] and best != defaults

    def fmt(s: tuple[float, float]) -> dict[str, Any]:
        return {"survival_rate": s[0], "p95_true_error_m": s[1] if math.isfinite(s[1]) else None}

    report = {"spec": str(spec.path), "trials": args.trials, "sampler_seed": args.seed,
              "search_space": {k: list(v) for k, v in space.items()},
              "holdout": {"seed": holdout.seed, "robots": holdout.robots,
                          "defaults": fmt(h_def), "best": fmt(h_best)},
              "defaults": defaults, "best": best, "beaten": beaten, "trials_log": log}
    out = Path(args.out)
    rep = out.with_suffix(".report.json")
    rep.parent.mkdir(parents=True, exist_ok=True)
    rep.write_text(json.dumps(report, indent=2) + "\n")
    print(f"held-out ({holdout.robots} robots, seed {holdout.seed}):\n"
          f"  defaults: survival {h_def[0]:.3f}, P95 true error {1000 * h_def[1]:.3f} mm\n"
          f"  tuned:    survival {h_best[0]:.3f}, P95 true error {1000 * h_best[1]:.3f} mm")
    if not beaten:
        print(f"the defaults could not be beaten on the held-out robots; no parameter file "
              f"written (report: {rep})")
        return 0
    write_params(out, best, f"balbot tune {spec.path} --trials {args.trials} --seed "
                 f"{args.seed}\nheld-out: survival {h_def[0]:.3f} -> {h_best[0]:.3f}, P95 true "
                 f"error {1000 * h_def[1]:.3f} -> {1000 * h_best[1]:.3f} mm")
    print(f"parameters: {out}\nreport: {rep}", file=sys.stderr)
    return 0
