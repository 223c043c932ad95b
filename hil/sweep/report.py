"""What `balbot sweep` writes: runs.parquet (one row per run), summary.json and report.html
(PNG plots beside it): survival against each drawn parameter, the error distributions and
the worst run's time series. Every file is written to a temporary name and renamed
(hil/sweep/parts.atomic_path): Ctrl-C while writing leaves the previous file whole."""

from __future__ import annotations

import html
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from balbot.hil.sweep.parts import atomic_path

__all__ = ["write_rows", "read_rows", "write_report", "survival_bins"]


def write_rows(rows: list[dict[str, Any]], path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    with atomic_path(path) as tmp:
        pq.write_table(pa.Table.from_pylist(rows), tmp)


def read_rows(path: Path) -> list[dict[str, Any]]:
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()


def survival_bins(x: np.ndarray, fell: np.ndarray, bins: int = 8
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Survival rate against a parameter: ``bins`` bins of equal counts (quantile edges),
    so no bin is empty (equal-width bins left empty ones, NaN: gaps in the line, wherever
    the draws were sparse); each bin's mean x, survival rate and run count."""
    x, fell = np.asarray(x, float), np.asarray(fell, bool)
    keep = np.isfinite(x)
    x, fell = x[keep], fell[keep]
    if x.size == 0:
        return np.array([]), np.array([]), np.array([], int)
    edges = np.unique(np.quantile(x, np.linspace(0.0, 1.0, bins + 1)))
    if edges.size < 2:                                   # one value: one bin
        return np.array([x[0]]), np.array([(~fell).mean()]), np.array([x.size])
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, edges.size - 2)
    ks = [k for k in range(edges.size - 1) if np.any(idx == k)]
    return (np.array([x[idx == k].mean() for k in ks]),
            np.array([(~fell[idx == k]).mean() for k in ks]),
            np.array([int(np.sum(idx == k)) for k in ks]))


def _survival_plots(rows: list[dict[str, Any]], params: list[str], out: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not params:
        return None
    n = len(params)
    cols = min(3, n)
    fig, axes = plt.subplots(math.ceil(n / cols), cols, figsize=(4.2 * cols,
                                                                 3.0 * math.ceil(n / cols)),
                             squeeze=False)
    fell = np.array([r["fell"] for r in rows], bool)
    err = np.array([r["final_position_error_m"] for r in rows], float)
    for ax, name in zip(axes.flat, params, strict=False):
        x = np.array([r[name] for r in rows], float)
        ax2 = ax.twinx()
        ok = ~fell & ~np.isnan(err)
        ax2.scatter(x[ok], 1000 * err[ok], s=4, color="tab:gray", alpha=0.5)
        ax2.set_ylabel("true error [mm]", fontsize=7, color="tab:gray")
        centre, rate, _count = survival_bins(x, fell)
        ax.plot(centre, rate, "o-", color="tab:blue", ms=3)
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel(name, fontsize=8)
        ax.set_ylabel("survival", color="tab:blue", fontsize=8)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.tight_layout()
    path = out / "survival_vs_params.png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    return path


def _error_plot(rows: list[dict[str, Any]], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.4))
    for key, label in (("final_position_error_m", "true (plant)"),
                       ("odometry_position_error_m", "odometry (robot's belief)")):
        v = np.array([1000 * r[key] for r in rows if not r["fell"]], float)
        v = v[~np.isnan(v)]
        if v.size:
            ax.hist(v, bins=40, alpha=0.6, label=label)
    ax.set_xlabel("final RMS position error [mm] (survivors, track scenarios)")
    ax.set_ylabel("runs")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / "error_distribution.png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    return path


def _series_plot(series: dict[str, list[float]], title: str, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.4))
    t = np.array(series["t"])
    ax[0].plot(t, np.degrees(series["pitch"]))
    ax[0].set_xlabel("t [s]")
    ax[0].set_ylabel("true pitch [deg]")
    ax[1].plot(t, series["u_left"], label="left goal")
    ax[1].plot(t, series["u_right"], label="right goal")
    ax[1].set_xlabel("t [s]")
    ax[1].set_ylabel("wheel goal [0.229 rev/min]")
    ax[1].legend(fontsize=7)
    ax[2].plot(series["x"], series["y"], label="true path")
    if series.get("tel_x"):
        ax[2].plot(series["tel_x"], series["tel_y"], "--", label="odometry")
        ax[2].plot(series["tel_x_ref"], series["tel_y_ref"], ":", label="reference")
    ax[2].set_aspect("equal", adjustable="datalim")
    ax[2].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path = out / "worst_run.png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    return path


def step_plot(series: dict[str, list[float]], row: dict[str, Any], kind: str, path: Path,
              title: str) -> Path:
    """A step scenario's run as hil/plot.py draws `balbot sim --plot` of a step: setpoint,
    the firmware's rate-limited reference, the true response, pitch, the wheel commands."""
    from balbot.hil.plot import step_figure

    speed = kind == "speed_step"
    with atomic_path(path, suffix=".tmp" + path.suffix) as tmp:   # matplotlib: format by suffix
        step_figure(tmp, t=series["t"], setpoint=series["setpoint"],
                    response=series["v" if speed else "yaw_rate"],
                    other=series["yaw_rate" if speed else "v"],
                    ref=series["tel_v_ref" if speed else "tel_w_ref"],
                    ref_t=series["tel_t"], pitch=series["pitch"],
                    goal_l=series["u_left"], goal_r=series["u_right"],
                    quantity="speed" if speed else "yaw rate", metrics=row, title=title)
    return path


def _step_plots(out: Path, rows: list[dict[str, Any]], summary: dict[str, Any],
                step_series: dict[str, tuple[int, dict[str, list[float]]]]) -> str:
    """The HTML of each step scenario's worst run: its plot, metrics and replay lines."""
    from balbot.hil.sweep import sweep_replay_command

    kinds = summary.get("scenario_kinds", {})
    parts = []
    for k, (name, (i, series)) in enumerate(step_series.items()):
        r = rows[i]
        img = step_plot(series, r, kinds.get(name, "yaw_step"), out / f"step_{k}.png",
                        f"{name}: worst run, robot {r['robot']}")
        figs = ", ".join(f"{m} {r[m]:.4g}" for m in ("rise_time_s", "overshoot_pct",
                                                    "settling_time_s", "steady_state_error",
                                                    "step_max_pitch_deg"))
        parts.append(f"<h3>{html.escape(name)}: worst run (row {i}, robot {r['robot']})</h3>"
                     f"<p>{html.escape(figs)}<br>replay: <code>"
                     f"{html.escape(sweep_replay_command(summary.get('out'), i))}</code>"
                     f"</p><p><img src=\"{img.name}\"></p>")
    return "".join(parts)


def write_report(out: Path, rows: list[dict[str, Any]], summary: dict[str, Any],
                 worst_series: dict[str, list[float]] | None, *,
                 step_series: dict[str, tuple[int, dict[str, list[float]]]] | None = None
                 ) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
    imgs = [p for p in (_survival_plots(rows, summary["parameters"], out),
                        _error_plot(rows, out)) if p]
    w = summary["worst_runs"][0] if summary["worst_runs"] else None
    if worst_series and w:
        imgs.append(_series_plot(worst_series, str(worst_series.get(
            "title", f"worst run: robot {w['robot']}, {w['scenario']}")), out))
    pct = summary["percentiles"]

    def mm(v: float | None) -> str:
        return "-" if v is None else f"{1000 * v:.2f}"

    def g(v: float | None) -> str:
        return "-" if v is None or v != v else f"{v:.3g}"

    worst_html = "".join(
        f"<tr><td>{r['robot']}</td><td>{html.escape(r['scenario'])}</td><td>{r['fell']}</td>"
        f"<td>{mm(r['final_position_error_m'])}</td><td>{r['max_pitch_deg']:.1f}</td>"
        f"<td>{g(r.get('rise_time_s'))}</td><td>{g(r.get('overshoot_pct'))}</td>"
        f"<td>{g(r.get('settling_time_s'))}</td><td>{g(r.get('steady_state_error'))}</td>"
        f"<td>{html.escape(r['status'])}</td><td><code>{html.escape(r['replay'])}</code><br>"
        f"model in the loop: <code>{html.escape(r.get('replay_sim', ''))}</code></td>"
        f"</tr>" for r in summary["worst_runs"])
    steps_html = _step_plots(out, rows, summary, step_series or {})
    skipped = ", ".join(summary["skipped_parameters"]) or "none"
    per_ctrl = summary.get("per_controller", {})
    ctrl_factor = f" x {len(per_ctrl)} controllers" if len(per_ctrl) > 1 else ""
    ctrl_html = "" if len(per_ctrl) < 2 else (
        "<h2>Controllers side by side</h2><table><tr><th>controller</th><th>scenario</th>"
        "<th>runs</th><th>survival</th><th>P95 true err [mm]</th></tr>" + "".join(
            f"<tr><td>{html.escape(c)}</td><td>{html.escape(name)}</td><td>{p['runs']}</td>"
            f"<td>{100 * p['survival_rate']:.1f} %</td><td>{mm(p['p95_true_error_m'])}</td></tr>"
            for c in per_ctrl for name, p in [("all", per_ctrl[c])] + [
                (k.rsplit(" [", 1)[0], v) for k, v in summary["per_scenario"].items()
                if k.endswith(f" [{c}]")]) + "</table>")
    body = f"""<!doctype html><meta charset="utf-8"><title>balbot sweep</title>
<style>body{{font-family:sans-serif;max-width:1300px}} td,th{{padding:2px 8px;font-size:12px}}
code{{font-size:11px}}</style>
<h1>Sweep: {html.escape(summary['spec'])}</h1>
<p>{summary['robots']} robots x {len(summary['scenarios'])} scenarios{ctrl_factor} =
{summary['runs']} runs, seed {summary['seed']}, controller {summary['controller']}.
<b>Survival {100 * summary['survival_rate']:.1f} %</b> ({summary['fell']} fell,
{summary['not_ok']} runs without a normal end).
True position error of survivors: P50 {mm(pct['final_position_error_m']['p50'])} mm,
P95 {mm(pct['final_position_error_m']['p95'])} mm; odometry's own: P95
{mm(pct['odometry_position_error_m']['p95'])} mm. Parameters the plant does not have yet
(skipped): {html.escape(skipped)}.</p>
{ctrl_html}
{''.join(f'<p><img src="{p.name}"></p>' for p in imgs)}
{'<h2>Step responses</h2>' + steps_html if steps_html else ''}
<h2>Worst runs</h2><table><tr><th>robot</th><th>scenario</th><th>fell</th>
<th>true err [mm]</th><th>max pitch [deg]</th><th>rise [s]</th><th>overshoot [%]</th>
<th>settling [s]</th><th>ss error</th><th>status</th><th>replay</th></tr>
{worst_html}</table>
<p>Replay: <code>balbot sweep --replay DIR --row N</code> runs the row's job again through
the same engine (the C firmware + plant library, seed and parameters) and reproduces its
metrics exactly. The <code>balbot sim</code> line is the model-in-the-loop version (the
CasADi controllers and plant, its own noise stream): the same robot, expected to differ
slightly (docs/sweep.md gives by how much on the paper's runs).</p>
"""
    path = out / "report.html"
    with atomic_path(path) as tmp:
        tmp.write_text(body)
    return path
