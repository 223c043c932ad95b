"""A run executor in its own process, so a run that hangs (in C: it cannot be interrupted
in-process) is stopped by killing that process, and a dead one is seen at once.

    with Runner() as r:
        row = r.run(job, timeout=60)   # RunTimeout, RunnerDied, or the row

The child is ``python -m balbot.hil.sweep.runner`` speaking length-prefixed pickles over
its stdin/stdout (a plain subprocess: it works inside daemonic pool or Dask worker
processes, where multiprocessing may not start children). It runs jobs one after another
and stays warm (the compiled plants and trajectories stay cached in it).
"""

from __future__ import annotations

import os
import pickle
import select
import struct
import subprocess
import sys
import time
import traceback
from typing import Any, BinaryIO

__all__ = ["Runner", "RunTimeout", "RunnerDied", "main"]

_LEN = struct.Struct("<Q")


class RunTimeout(RuntimeError):
    """The run took longer than its time limit; the child was killed."""


class RunnerDied(RuntimeError):
    """The child process ended while running a job (killed, crashed)."""


def _write(fh: BinaryIO, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    fh.write(_LEN.pack(len(data)) + data)
    fh.flush()


def _read_exact(fd: int, n: int, deadline: float | None) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise TimeoutError
        chunk = os.read(fd, n - len(buf))
        if not chunk:
            raise EOFError
        buf += chunk
    return bytes(buf)


class Runner:
    def __init__(self) -> None:
        self.proc: subprocess.Popen[bytes] | None = None
        self.busy = False                   # a job is in the child now

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc and self.proc.poll() is None else None

    def start(self) -> None:
        env = dict(os.environ)
        env.setdefault("OMP_NUM_THREADS", "1")         # one run = one core
        self.proc = subprocess.Popen([sys.executable, "-m", "balbot.hil.sweep.runner"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)

    def run(self, job: Any, timeout: float) -> dict[str, Any]:
        if self.pid is None:
            self.close()
            self.start()
        assert self.proc and self.proc.stdin and self.proc.stdout
        self.busy = True
        try:
            _write(self.proc.stdin, job)        # type: ignore[arg-type]
            fd = self.proc.stdout.fileno()
            deadline = time.monotonic() + timeout
            (n,) = _LEN.unpack(_read_exact(fd, _LEN.size, deadline))
            ok, value = pickle.loads(_read_exact(fd, n, deadline))
        except TimeoutError:
            self.kill()
            raise RunTimeout(f"no result within {timeout:g} s: the run was stopped") from None
        except (EOFError, BrokenPipeError, OSError):
            code = self.proc.wait() if self.proc else None
            self.proc = None
            raise RunnerDied(f"the run's process ended (exit code {code})") from None
        finally:
            self.busy = False
        if not ok:
            raise RuntimeError(value)
        return value

    def kill(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None

    def close(self) -> None:
        if self.proc is not None:
            try:
                assert self.proc.stdin
                self.proc.stdin.close()
                self.proc.wait(timeout=5)
            except Exception:  # noqa: BLE001 - whatever went wrong, the runner is killed
                self.kill()
            self.proc = None

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main() -> None:
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)                       # anything printed goes to stderr, not the protocol
    inp = sys.stdin.buffer
    from balbot.hil.batch import run_one

    while True:
        head = inp.read(_LEN.size)
        if len(head) < _LEN.size:
            return
        (n,) = _LEN.unpack(head)
        job = pickle.loads(inp.read(n))
        try:
            res: tuple[bool, Any] = (True, run_one(job))
        except Exception as exc:  # noqa: BLE001 - a run's error is its row, sent back
            last = traceback.extract_tb(exc.__traceback__)[-1]
            res = (False, f"{type(exc).__name__}: {exc} ({last.filename}:{last.lineno})")
        _write(out, res)


if __name__ == "__main__":
    main()
