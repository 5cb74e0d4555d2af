"""The ``jaxho`` command: ``jaxho [demo|dmp-demo|train|...] [options]``; ``jaxho`` alone runs the demo."""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping

COMMANDS = {
    "demo": ("jaxho.demo", "one simulated handover with a shipped checkpoint (the default)"),
    "dmp-demo": ("jaxho.switching_demo", "DMP goal switching at 15 Hz, continuity figures and a PNG"),
    "mimic-demo": ("jaxho.mimic.demo", "a tracked person's rally mapped onto Baxter's arm (pose mapping, 2nd paper)"),
    "train": ("jaxho.train", "train a prediction network (see `jaxho train --help`)"),
    "score": ("jaxho.score", "score handover-point predictors on real handovers (see `jaxho score --help`)"),
}


def _usage() -> str:
    lines = ["usage: jaxho [command] [options]   (jaxho --version: the installed version)", "", "commands:"]
    lines += [f"  {name:11s} {help_}" for name, (_, help_) in COMMANDS.items()]
    return "\n".join(lines)


def compile_cache_dir(env: Mapping[str, str]) -> str | None:
    """Where the commands keep XLA's persistent compilation cache (later runs skip most compiling: the demo
    35 -> 20 s, the pose-mapping demo 69 -> 26 s on a 2-core CPU): ``$JAX_COMPILATION_CACHE_DIR`` if set,
    else ``$XDG_CACHE_HOME/jaxho/xla`` (default ``~/.cache/jaxho/xla``); None when ``JAXHO_NO_COMPILE_CACHE=1``.
    Only the command line uses it; importing the library changes no JAX setting."""
    if env.get("JAXHO_NO_COMPILE_CACHE", "") not in ("", "0"):
        return None
    if env.get("JAX_COMPILATION_CACHE_DIR"):
        return env["JAX_COMPILATION_CACHE_DIR"]
    base = env.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxho", "xla")


def main(argv: list[str] | None = None) -> int:
    import importlib

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    if argv and argv[0] in ("-V", "--version"):
        from importlib.metadata import PackageNotFoundError, version

        try:
            print(f"jaxho {version('jaxho')}")
        except PackageNotFoundError:  # a source tree on sys.path, not installed
            print("jaxho (not installed)")
        return 0
    cmd = argv.pop(0) if argv and not argv[0].startswith("-") else "demo"
    if cmd not in COMMANDS:
        print(f"jaxho: unknown command {cmd!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    cache = compile_cache_dir(os.environ)
    if cache:
        import jaxho  # noqa: F401  (its XLA flags first)
        import jax

        jax.config.update("jax_compilation_cache_dir", cache)
    module = importlib.import_module(COMMANDS[cmd][0])
    return int(module.main(argv) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
