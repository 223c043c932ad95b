"""``--record FILE`` for the commands that see telemetry (serve, telemetry, track, teleop)
and for `balbot sim`: ``.mcap`` writes the channels of host/foxglove_channels.py through the
Foxglove SDK (parameter table, firmware identity and spec hashes in its metadata), anything
else the CSV of host/telemetry_io.py.

    check_writable(path)                  # before connecting: fail before any work
    with attach(robot, path) as rec:      # every telemetry frame the link receives
        ...                               # (whatever the command reads) goes to the file
    rec.frames

Recording runs in the link's reader thread; a write error (disk full) is kept and raised
as a one-line BalbotError when the recording is closed, never lost and never a traceback.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from balbot.common import protocol as P
from balbot.host.checks import writable_file
from balbot.host.errors import BalbotError
from balbot.host.foxglove_channels import Publisher, Stamper

__all__ = ["recording", "check_writable", "McapRecorder", "attach", "open_recorder", "Recording",
           "identity", "param_table", "host_identity"]


#: What --record writes, by the file's suffix (anything else is refused, not written as CSV).
RECORD_SUFFIXES = (".csv", ".mcap")


def check_writable(path: Path | str) -> Path:
    """BalbotError unless ``path`` can be written as the recording (host.checks does it for
    every output path of every command): a ``.csv`` or ``.mcap`` name in a folder that
    exists (a typo in the folder must not scatter recordings into new folders)."""
    path = Path(path)
    if path.suffix.lower() not in RECORD_SUFFIXES:
        raise BalbotError(f"--record {path}: give a .csv or .mcap file name (the suffix "
                          "chooses the format)")
    folder = path.parent
    if not folder.exists():
        for parent in folder.parents:            # a file where a folder should be
            if parent.exists():
                if not parent.is_dir():
                    return writable_file(path, "--record")   # its "is a file" message
                break
        raise BalbotError(f"--record {path}: folder {folder} does not exist (create it "
                          "first, or record into an existing folder)")
    return writable_file(path, "--record")


def host_identity() -> dict[str, str]:
    """Who wrote the file: host version, the protocol spec and robot description hashes."""
    from balbot.codegen import robot as robot_description

    import balbot

    return {"host_version": str(balbot.__version__),
            "host_protocol_version": str(P.PROTOCOL_VERSION),
            "host_spec_hash": f"0x{P.SPEC_HASH:08x}",
            "host_robot_digest": robot_description.load().digest(),
            "created_unix": f"{time.time():.3f}"}


def identity(info: Any, port: str = "") -> dict[str, str]:
    """The robot's hello_reply as metadata (firmware identity, its spec hash)."""
    if info is None:
        return {}
    return {"port": port, "firmware_version": str(info.firmware_version),
            "robot_digest": str(info.robot_digest),
            "protocol_version": str(info.protocol_version),
            "spec_hash": f"0x{info.spec_hash:08x}",
            "control_rate_hz": str(info.control_rate_hz),
            "param_count": str(info.param_count)}


def param_table(params: Any) -> dict[str, str]:
    """``name -> "value [min, max]"`` (repr of the f32 value: exact)."""
    return {p.name: f"{p.value!r} [{p.min!r}, {p.max!r}]" for p in params}


#: Robot seconds between chunk flushes: the MCAP writer keeps the open chunk in memory, so
#: a ``kill -9`` (or power loss) loses what it holds; every FLUSH_S the chunk is closed and
#: written, and the file up to there reads with the ``mcap`` package's non-seeking reader.
FLUSH_S = 1.0


class McapRecorder:
    """The channels of host/foxglove_channels.py into one MCAP file (its own Foxglove
    context, so a live server in the same process is not affected). Chunks are closed
    every FLUSH_S of robot time (crash-safe: a killed recorder loses at most that)."""

    def __init__(self, path: Path | str, *, metadata: dict[str, dict[str, str]] | None = None,
                 truth: bool = False) -> None:
        import foxglove

        self.path = check_writable(path)
        self.frames = 0
        self._flushed_t: float | None = None
        self._stamper = Stamper()
        self._ctx = foxglove.Context()
        self.publisher = Publisher(self._ctx, truth=truth)
        try:
            self._writer = foxglove.open_mcap(str(self.path), allow_overwrite=True,
                                              context=self._ctx)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types
            raise BalbotError(f"cannot write {self.path}: {exc}") from None
        for name, values in (metadata or {}).items():
            self.write_metadata(name, values)

    def write_metadata(self, name: str, values: dict[str, str]) -> None:
        if values:
            self._writer.write_metadata(name, {k: str(v) for k, v in values.items()})

    def write(self, tel: dict[str, Any]) -> None:
        """One telemetry dict (as host.link delivers it, or a simulated one with ``t``)."""
        stamped = self._stamper.stamp(tel) if "t" not in tel else dict(tel)
        stamped.setdefault("unix_time", time.time())
        self.publisher.publish(stamped, int(stamped["unix_time"] * 1e9))
        self.frames += 1
        now = float(stamped.get("t", stamped["unix_time"]))
        if self._flushed_t is None:
            self._flushed_t = now
        elif now - self._flushed_t >= FLUSH_S:
            self._flushed_t = now
            try:    # closes the chunk and writes it out (foxglove MCAPWriter.flush)
                self._writer.flush()
            except Exception as exc:  # noqa: BLE001
                raise BalbotError(f"writing {self.path} failed: {exc}") from None

    def close(self) -> None:
        if self._writer is None:
            return
        self.publisher.flush()
        try:
            self._writer.close()
        except Exception as exc:  # noqa: BLE001
            raise BalbotError(f"writing {self.path} failed: {exc}") from None
        finally:
            self._writer = None

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_recorder(path: Path | str, *, metadata: dict[str, dict[str, str]] | None = None,
                  truth: bool = False) -> Any:
    """McapRecorder for ``*.mcap``, else host.telemetry_io.CsvRecorder."""
    if str(path).lower().endswith(".mcap"):
        return McapRecorder(path, metadata=metadata, truth=truth)
    from balbot.host.telemetry_io import CsvRecorder

    check_writable(path)
    return CsvRecorder(path)


class Recording:
    """A recorder fed by ``robot.on_telemetry``; errors are kept for :meth:`close`."""

    def __init__(self, robot: Any, recorder: Any) -> None:
        self.robot, self.recorder = robot, recorder
        self.error: BaseException | None = None
        self.frames = 0
        self._closed = False
        self._lock = threading.Lock()
        with self._lock:        # the queued frames first: the tap waits for them
            for tel in robot.tap_telemetry(self._on_telemetry):
                self._write(tel)

    @property
    def path(self) -> Path:
        return Path(self.recorder.path)

    def _on_telemetry(self, tel: dict[str, Any]) -> None:
        with self._lock:
            self._write(tel)

    def _write(self, tel: dict[str, Any]) -> None:
        if self.error is not None:
            return
        try:
            self.recorder.write(tel)
            self.frames += 1
        except BaseException as exc:  # noqa: BLE001 - raised by close(), in the main thread
            self.error = exc

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.robot.tap_telemetry(None)
        try:
            with self._lock:
                self.recorder.close()
        finally:
            if self.error is not None:
                err, self.error = self.error, None
                if isinstance(err, BalbotError):
                    raise err
                raise BalbotError(f"recording to {self.path} failed: {err}") from None

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def attach(robot: Any, path: Path | str, *, params: bool = True,
           timeout: float = 2.0) -> Recording:
    """Start recording everything ``robot`` receives into ``path``; for MCAP the metadata
    (host and robot identity and, with ``params``, the live parameter table, read once)."""
    meta: dict[str, dict[str, str]] = {"host": host_identity(),
                                       "robot": identity(robot.info, robot.name)}
    if params and str(path).lower().endswith(".mcap"):
        try:
            meta["parameters"] = param_table(robot.param_list(timeout=timeout))
        except BalbotError as exc:   # the run matters more than its parameter snapshot
            meta["parameters_unavailable"] = {"reason": str(exc)}
    return Recording(robot, open_recorder(path, metadata=meta))


@contextlib.contextmanager
def recording(robot: Any, path: Path | str | None, timeout: float = 2.0
              ) -> Iterator[Recording | None]:
    """``--record`` for a command: records while inside (nothing when ``path`` is None),
    and says where at the end."""
    if path is None:
        yield None
        return
    rec = attach(robot, path, timeout=timeout)
    try:
        yield rec
    finally:
        rec.close()
        print(f"recorded {rec.frames} telemetry frames to {path}", file=sys.stderr)


def record_sim(res: Any, path: Path | str, *, robot: Any, config: dict[str, str]) -> int:
    """A `balbot sim` run into MCAP on the same channels as a robot run (plus the truth),
    sampled at the robot's telemetry rate so the two open side by side; returns frames."""
    from balbot.codegen import controllers as ctl
    from balbot.common.truth_layout import TRUTH

    params = {t.name: f"{t.value!r} [{t.min!r}, {t.max!r}]" for t in robot.tunables()}
    meta = {"host": host_identity(), "sim": config, "parameters": params}
    every = max(1, round(float(robot["control_rate_hz"]) / float(robot["telemetry_rate_hz"])))
    start = time.time()
    track = next(v.value for v in P.SPEC.enums["mode"].values if v.name == "track")
    with McapRecorder(path, metadata=meta, truth=True) as rec:
        for k in range(0, len(res.t), every):
            tel: dict[str, Any] = {n: float(res.telemetry[k, i])
                                   for i, n in enumerate(ctl.TELEMETRY)}
            tel.update(wheel_goal_l=int(res.goal[k, 0]), wheel_goal_r=int(res.goal[k, 1]),
                       mode=track, faults=0, t=float(res.t[k]),
                       unix_time=start + float(res.t[k]), seq_unwrapped=k // every,
                       truth={n: float(res.truth[k, i]) for i, n in enumerate(TRUTH)})
            rec.write(tel)
        return rec.frames
