"""`balbot` command line: a thin layer; each subcommand lives in cli/commands/<name>.py
with ``add_parser(subparsers)`` that sets ``func(args) -> int``."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import warnings
from collections.abc import Iterator
from typing import Any, NoReturn

from balbot.host.errors import BalbotError

COMMANDS = [
    "sim", "gen", "flash", "ports", "info", "teleop", "telemetry", "plot",
    "param", "track", "dxl", "emulate", "mode", "stop", "emulate-ctl", "serve",
    "calibrate", "sweep", "tune", "paper", "experiment", "identify", "replay",
]

#: The robot's port when no --port is given (before the OpenCR auto-detection).
PORT_ENV = "BALBOT_PORT"


class _DefaultsFormatter(argparse.HelpFormatter):
    """Shows ``(default: X)`` after an option's help unless the help already names its
    default or there is none worth showing (None, False, an empty list)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("default" in text.lower() or default is None or default is False
                or default == [] or default == argparse.SUPPRESS
                or not action.option_strings or text == argparse.SUPPRESS):
            return text
        return f"{text} (default: %(default)s)" if text else "default: %(default)s"


class _RawDefaultsFormatter(_DefaultsFormatter, argparse.RawDescriptionHelpFormatter):
    pass


class _Parser(argparse.ArgumentParser):
    """Every (sub)parser shows defaults in its help; a command that keeps its description's
    line breaks (RawDescriptionHelpFormatter) keeps them."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        fmt = kw.get("formatter_class", argparse.HelpFormatter)
        kw["formatter_class"] = (_RawDefaultsFormatter
                                 if issubclass(fmt, argparse.RawDescriptionHelpFormatter)
                                 else _DefaultsFormatter)
        super().__init__(*args, **kw)

    def error(self, message: str) -> NoReturn:
        """A usage error in one line (argparse prints the whole usage before it)."""
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")

    def add_argument(self, *args: Any, **kw: Any) -> argparse.Action:
        # An option without help would not show its default at all.
        if (kw.get("help") is None and args and str(args[0]).startswith("-")
                and not any(kw.get("default") is d for d in (None, False))
                and kw.get("default") not in ([], argparse.SUPPRESS)):
            kw["help"] = "default: %(default)s"
        return super().add_argument(*args, **kw)


def _version() -> str:
    """The package version and the protocol spec hash (a host and a board built from
    different specs refuse each other at the handshake, so both are worth knowing)."""
    from balbot.common.protocol import PROTOCOL_VERSION, SPEC_HASH

    import balbot

    return (f"balbot {balbot.__version__} (protocol {PROTOCOL_VERSION}, "
            f"spec hash 0x{SPEC_HASH:08x})")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="balbot",
        description="Firmware generator and HIL harness for a knee-jointed self-balancing robot.",
        epilog=f"--port P may also come before the command; without it, ${PORT_ENV} is used, "
               "then the one OpenCR board plugged in.",
    )
    parser.add_argument("--version", action="version", version=_version())
    parser.add_argument("--port", dest="global_port", default=None, metavar="PORT",
                        help="the robot's serial port or URL, for "
                        "every command (same as the command's own --port)")
    parser.add_argument("--take-control", dest="global_take_control", action="store_true",
                        help="through a `balbot serve`: take control of the robot from the "
                        "client that holds it (same as the command's own --take-control)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=_Parser)
    for name in COMMANDS:
        module = name.replace("-", "_")
        importlib.import_module(f"balbot.cli.commands.{module}").add_parser(sub)
    return parser


#: Signals that end a command the way Ctrl-C does (KeyboardInterrupt), so its cleanup runs:
#: teleop stops the robot, a recording is flushed, the terminal leaves cbreak mode.
STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP")
                     if hasattr(signal, name))


@contextlib.contextmanager
def _signals_as_interrupt(caught: list[int]) -> Iterator[None]:
    """While inside: the first of STOP_SIGNALS raises KeyboardInterrupt (its number goes to
    ``caught``); later ones are ignored so they cannot break the cleanup (a supervisor's
    SIGKILL still ends a cleanup that hangs). The previous handlers are restored after."""
    def handler(signum: int, _frame: object) -> None:
        if caught:
            return
        caught.append(signum)
        raise KeyboardInterrupt

    previous: dict[int, Any] = {}
    try:
        for sig in STOP_SIGNALS:
            previous[sig] = signal.signal(sig, handler)
    except ValueError:          # not the main thread: signals are not ours to take
        pass
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _split_global_port(argv: list[str]) -> tuple[list[str], str | None]:
    """``--port P`` / ``--port=P`` given before the command name: taken out of ``argv``
    (the command's own parser then sees only its own options) and returned."""
    port = None
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in COMMANDS:
            return out + argv[i:], port
        if a == "--port" and i + 1 < len(argv):
            port = argv[i + 1]
            i += 2
            continue
        if a.startswith("--port="):
            port = a.split("=", 1)[1]
        else:
            out.append(a)
        i += 1
    return out, port


def quiet_casadi_notice() -> None:
    """Hide casadi 3.8's once-per-process FutureWarning about numpy functions on casadi
    values (issue #2959; 17 lines at every start): only that message, category and module.
    balbot passes numeric DM.full() to numpy where it can; the notice is about a future
    result type for symbolic inputs, which balbot never gives numpy."""
    warnings.filterwarnings("ignore", category=FutureWarning, module=r"casadi(\.|$)",
                            message=r"\s*casadi: a numpy function was called on a casadi "
                                    r"value \(issue #2959\)")


def main(argv: list[str] | None = None) -> int:
    quiet_casadi_notice()
    parser = build_parser()
    argv, global_port = _split_global_port(list(sys.argv[1:] if argv is None else argv))
    args = parser.parse_args(argv)
    if getattr(args, "port", None) is None and hasattr(args, "port"):
        # dxl talks to the servo bus, a different port: only an explicit --port applies.
        env = None if args.command == "dxl" else os.environ.get(PORT_ENV) or None
        args.port = global_port or env
    if args.command == "dxl" and args.port is None and args.dxl_command is not None:
        parser.exit(2, "balbot dxl: error: --port is required (the servo bus: a USB "
                       "adapter, or the emulator's dxl-port)\n")
    caught: list[int] = []
    saved = {k: os.environ.get(k) for k in ("BALBOT_TOKEN", "BALBOT_TAKE_CONTROL")}
    try:
        if args.command != "serve":
            _client_environment(args)
        with _signals_as_interrupt(caught):
            code = int(args.func(args) or 0)
    except BalbotError as exc:
        print(f"balbot {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 128 + (caught[0] if caught else signal.SIGINT)
    except OSError as exc:      # last resort: a file or device the checks up front missed
        where = f" {exc.filename}" if exc.filename else ""
        print(f"balbot {args.command}: error:{where}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except Exception as exc:    # noqa: BLE001 - last resort: one line, never a traceback
        if os.environ.get("BALBOT_DEBUG"):
            raise
        print(f"balbot {args.command}: internal error: {type(exc).__name__}: {exc} (a bug: "
              "please report it; BALBOT_DEBUG=1 shows the traceback)", file=sys.stderr)
        return 1
    finally:
        for key, value in saved.items():       # main() may run again in this process
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    return 128 + caught[0] if caught else code


def read_token_file(path: str) -> str:
    """The token in ``path`` (its first line), or a one-line error."""
    try:
        text = open(path, encoding="utf-8").read()      # noqa: SIM115 - small file
    except OSError as exc:
        raise BalbotError(f"cannot read --token-file {path}: {exc.strerror or exc}") from None
    token = text.strip().splitlines()[0].strip() if text.strip() else ""
    if not token:
        raise BalbotError(f"--token-file {path} is empty: write the token on its first line")
    mode = os.stat(path).st_mode
    if os.name == "posix" and mode & 0o077:     # as ssh says of a private key others can read
        print(f"warning: --token-file {path} is open to other users (mode {mode & 0o777:o}): "
              f"chmod 600 {path}", file=sys.stderr)
    return token


def _client_environment(args: argparse.Namespace) -> None:
    """host.link presents the token and the take-control request to a `balbot serve`
    (socket:// ports) from the environment: set them from the options."""
    if getattr(args, "token_file", None):
        os.environ["BALBOT_TOKEN"] = read_token_file(args.token_file)
    elif getattr(args, "token", None):
        print("warning: --token shows in ps to every user of this machine: use "
              "BALBOT_TOKEN or --token-file", file=sys.stderr)
        os.environ["BALBOT_TOKEN"] = args.token
    if getattr(args, "take_control", False) or getattr(args, "global_take_control", False) \
            or args.command == "stop":          # stop is the emergency stop: always allowed
        os.environ["BALBOT_TAKE_CONTROL"] = "1"


if __name__ == "__main__":
    sys.exit(main())
