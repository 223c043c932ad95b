"""balbot: firmware generator and HIL harness for a knee-jointed self-balancing robot.

The source folders stay at the top of the checkout (``codegen/ common/ host/ hil/ cli/
firmware/``); the build maps them into this one import package (``balbot.codegen``,
``balbot.common``, ``balbot.host``, ``balbot.hil``, ``balbot.cli``, and ``balbot.firmware``
as data), see ``pyproject.toml``. The layers and what may import what: docs/design.md.
"""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("balbot")
except _metadata.PackageNotFoundError:  # running from a checkout that was never installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
