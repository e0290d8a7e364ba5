"""The ``swarm-emu`` command (``python -m swarm_emu``; the console script calls ``entry``).  Its first
step comes before the command line's own imports (~0.25 s of them): ``swarm-emu up`` starts its
vehicles' fork server at once (``swarm_emu.up.spawner.prestart``), then the command runs as
``swarm_emu.cli`` has it.  Imports nothing but the standard library and spawner before that."""

from __future__ import annotations

import sys

__all__ = ["entry"]


def entry() -> None:
    from swarm_emu.up.spawner import prestart

    prestart(sys.argv[1:])
    from swarm_emu.cli import entry as run

    run()


if __name__ == "__main__":
    entry()
