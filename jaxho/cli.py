"""The ``jaxho`` command: ``jaxho [demo|dmp-demo|train|...] [options]``; ``jaxho`` alone runs the demo."""

from __future__ import annotations

import sys

COMMANDS = {
    "demo": ("jaxho.demo", "one simulated handover with a shipped checkpoint (the default)"),
    "dmp-demo": ("jaxho.switching_demo", "DMP goal switching at 15 Hz, continuity figures and a PNG"),
    "mimic-demo": ("jaxho.mimic.demo", "a tracked person's rally mapped onto Baxter's arm (pose mapping, 2nd paper)"),
    "train": ("jaxho.train", "train a prediction network (see `jaxho train --help`)"),
    "score": ("jaxho.score", "score handover-point predictors on real handovers (see `jaxho score --help`)"),
}


def _usage() -> str:
    lines = ["usage: jaxho [command] [options]", "", "commands:"]
    lines += [f"  {name:11s} {help_}" for name, (_, help_) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    import importlib

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    cmd = argv.pop(0) if argv and not argv[0].startswith("-") else "demo"
    if cmd not in COMMANDS:
        print(f"jaxho: unknown command {cmd!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[cmd][0])
    return int(module.main(argv) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
