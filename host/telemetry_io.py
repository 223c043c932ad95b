"""Telemetry recordings: CSV (one row per received frame) and the standard plot of a
recording. (MCAP recordings: host/recording.py.)

Columns, units in the names (``pitch [rad]``) so any CSV tool shows them:
``unix_time [s]`` (wall clock of reception), ``t [s]`` (robot time since boot, unwrapped),
``seq`` (the frame's sequence number, unwrapped: it counts on past 255), ``lost_before``
(frames of any kind the sequence numbers say were lost just before this one; a jump in
``seq`` alone may also be a log or ack frame in between), then every telemetry field in
spec order, ``mode`` as its name and ``faults`` as names joined by ``|`` (empty: none).
:func:`read_csv` reads these and the older form (plain names, integer mode and faults).
"""

from __future__ import annotations

import csv
import re
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from balbot.common import protocol as P
from balbot.host.foxglove_channels import Stamper

__all__ = ["COLUMNS", "HEADER", "CsvRecorder", "read_csv", "seq_gaps", "time_s", "plot"]

FIELDS: tuple[str, ...] = P.TelemetryMsg.FIELDS
COLUMNS: tuple[str, ...] = ("unix_time", "t", "seq", "lost_before", *FIELDS)
_UNITS: dict[str, str] = {"unix_time": "s", "t": "s", **P.TelemetryMsg.UNITS}
HEADER: tuple[str, ...] = tuple(f"{c} [{_UNITS[c]}]" if c in _UNITS else c for c in COLUMNS)
_FAULT_SEP = "|"


class CsvRecorder:
    """Write telemetry dicts as CSV rows, flushed to the OS after every ``flush_every`` rows
    (1: every line, so a ``kill -9`` loses none; ~20 us a row at 50 Hz)."""

    def __init__(self, path: Path | str, flush_every: int = 1) -> None:
        self.path = Path(path)
        self.rows = 0
        self._flush_every = flush_every
        self._stamper = Stamper()
        try:
            self._file: TextIO = open(self.path, "w", newline="", encoding="utf-8")
        except OSError as exc:
            from balbot.host.errors import BalbotError
            raise BalbotError(f"cannot write {self.path}: {exc.strerror}") from None
        self._writer = csv.writer(self._file)
        self._writer.writerow(HEADER)

    def write(self, tel: dict[str, Any]) -> None:
        st = self._stamper.stamp(tel)
        st["seq"] = st.get("seq_unwrapped", st.get("seq"))
        st["unix_time"] = f"{st['unix_time']:.6f}"
        st["mode"] = P.enum_name("mode", int(tel["mode"]))
        st["faults"] = _FAULT_SEP.join(P.fault_names(int(tel["faults"])))
        # repr() of a float is exact: the CSV holds the f32 the robot sent, bit for bit.
        row = [repr(v) if isinstance(v, float) else v for v in (st[c] for c in COLUMNS)]
        try:
            self._writer.writerow(row)
            self.rows += 1
            if self.rows % self._flush_every == 0:
                self._file.flush()
        except OSError as exc:           # disk full, removed drive: stop loudly
            from balbot.host.errors import BalbotError
            raise BalbotError(f"writing {self.path} failed after {self.rows} rows: "
                              f"{exc.strerror}") from None

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> CsvRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_UNIT_SUFFIX = re.compile(r"\s*\[[^\]]*\]\s*$")


def _mode_value(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        pass
    ev = next((v for v in P.SPEC.enums["mode"].values if v.name == text), None)
    if ev is None:
        raise ValueError(f"unknown mode {text!r}")
    return float(ev.value)


def _faults_value(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        pass
    bits = 0
    by_name = {v.name: v.value for v in P.SPEC.enums["fault"].values}
    for name in filter(None, text.split(_FAULT_SEP)):
        bits |= by_name[name] if name in by_name else int(name, 16)
    return float(bits)


def read_csv(path: Path | str) -> dict[str, np.ndarray]:
    """A recording as columns by plain name (units stripped; float arrays, mode and faults
    as their integer values, ``seq`` as int)."""
    from balbot.host.errors import BalbotError
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            rows = list(reader)
    except OSError as exc:
        raise BalbotError(f"cannot read {path}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise BalbotError(f"{path}: not UTF-8 text: not a balbot telemetry recording "
                          "(a CSV from balbot telemetry --record)") from None
    except csv.Error as exc:
        raise BalbotError(f"{path}: not a balbot telemetry recording (CSV: {exc})") from None
    names = [_UNIT_SUFFIX.sub("", h) for h in header or []]
    if "seq" not in names:
        raise BalbotError(f"{path}: not a balbot telemetry recording (no 'seq' column)")
    convert = {"mode": _mode_value, "faults": _faults_value}
    try:
        if any(len(r) != len(names) for r in rows):
            raise ValueError
        data = np.array([[convert.get(n, float)(v) for n, v in zip(names, r, strict=True)]
                         for r in rows], dtype=float).reshape(len(rows), len(names))
    except (ValueError, KeyError):
        raise BalbotError(f"{path}: malformed rows (not all numeric / not {len(names)} "
                          "columns)") from None
    cols = {name: data[:, i] for i, name in enumerate(names)}
    cols["seq"] = cols["seq"].astype(np.int64)
    return cols


def seq_gaps(cols: dict[str, np.ndarray]) -> int:
    """Frames lost during a recording (sum of ``lost_before``)."""
    lost = cols.get("lost_before")
    if lost is not None:
        return int(lost.sum())
    return int(((np.diff(cols["seq"]) - 1) & 0xFF).sum())    # recordings without the column


def time_s(cols: dict[str, np.ndarray]) -> np.ndarray:
    """Robot time in s from the start (the ``t`` column, or the u32 microsecond clock
    unwrapped for recordings without it)."""
    if "t" in cols:
        return cols["t"] - cols["t"][0] if len(cols["t"]) else cols["t"]
    t = cols["t_us"].astype(np.int64)
    wraps = np.concatenate([[0], np.cumsum(np.diff(t) < 0)])
    t = t + wraps * (1 << 32)
    return (t - t[0]) / 1e6 if len(t) else t.astype(float)


_PANELS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("pitch / roll [rad]", "line", ("pitch", "roll")),
    ("rates [rad/s]", "line", ("pitch_rate", "yaw_rate")),
    ("speed [m/s], yaw rate ref [rad/s]", "line", ("v", "v_ref", "w_ref")),
    ("tracking error e1, e2 [m], e3 [rad]", "line", ("e1", "e2", "e3")),
    ("control C_theta, C_y", "line", ("c_theta", "c_y")),
    ("wheel goal [0.229 rev/min]", "line", ("wheel_goal_l", "wheel_goal_r")),
    ("knees [rad]", "line", ("knee_l", "knee_r")),
    ("loop time [us]", "line", ("loop_time_us",)),
)


def plot(cols: dict[str, np.ndarray], out: Path | str, title: str = "") -> Path:
    """The standard figure: path (x-y vs reference) and time series; seq gaps marked."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = time_s(cols)
    fig = plt.figure(figsize=(14, 10), constrained_layout=True)
    grid = fig.add_gridspec(4, 3)
    ax = fig.add_subplot(grid[:2, 0])
    ax.plot(cols["x"], cols["y"], label="odometry")
    ax.plot(cols["x_ref"], cols["y_ref"], "--", label="reference")
    ax.set(xlabel="x [m]", ylabel="y [m]", title="path", aspect="equal")
    ax.legend(fontsize="small")
    lost = cols.get("lost_before", np.zeros_like(t))
    gap_at = np.nonzero(lost > 0)[0]
    slots = [grid[r, c] for c in (1, 2) for r in range(4)]
    for spec, (label, _, names) in zip(slots, _PANELS, strict=True):
        a = fig.add_subplot(spec)
        for name in names:
            if name in cols:
                a.plot(t, cols[name], label=name, lw=1)
        for i in gap_at:
            a.axvline(t[i], color="red", alpha=0.3, lw=0.8)
        a.set_title(label, fontsize="small")
        a.legend(fontsize="x-small", loc="upper right")
        a.grid(alpha=0.3)
    a = fig.add_subplot(grid[2:, 0])
    faults = cols["faults"].astype(int)
    for bit, ev in enumerate(P.SPEC.enums["fault"].values):
        on = (faults & ev.value) != 0
        a.fill_between(t, bit, bit + 0.8 * on, step="post", alpha=0.7)
    a.set_yticks([i + 0.4 for i in range(len(P.SPEC.enums["fault"].values))],
                 [ev.name for ev in P.SPEC.enums["fault"].values], fontsize="x-small")
    a.set(xlabel="t [s]", title=f"faults; mode at end: "
          f"{P.enum_name('mode', int(cols['mode'][-1])) if len(t) else '-'}")
    gaps = seq_gaps(cols)
    fig.suptitle(f"{title}  ({len(t)} frames, {gaps} missing by sequence number)")
    out = Path(out)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
