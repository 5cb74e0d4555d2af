"""The ``jaxho`` command line: dispatch, usage, and where it keeps the compilation cache."""

from __future__ import annotations

import os

from jaxho import cli


def test_usage_and_unknown_command(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in cli.COMMANDS)
    assert cli.main(["no-such-command"]) == 2
    assert "unknown command 'no-such-command'" in capsys.readouterr().err
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("jaxho ")


def test_every_command_module_has_main():
    import importlib

    for name, (module, _) in cli.COMMANDS.items():
        assert callable(getattr(importlib.import_module(module), "main", None)), name


def test_compile_cache_dir():
    home = os.path.expanduser("~")
    assert cli.compile_cache_dir({}) == os.path.join(home, ".cache", "jaxho", "xla")
    assert cli.compile_cache_dir({"XDG_CACHE_HOME": "/c"}) == os.path.join("/c", "jaxho", "xla")
    assert cli.compile_cache_dir({"JAX_COMPILATION_CACHE_DIR": "/j", "XDG_CACHE_HOME": "/c"}) == "/j"
    assert cli.compile_cache_dir({"JAXHO_NO_COMPILE_CACHE": "1", "JAX_COMPILATION_CACHE_DIR": "/j"}) is None
    assert cli.compile_cache_dir({"JAXHO_NO_COMPILE_CACHE": "0"}) is not None


def test_dmp_demo_refuses_a_bad_out_before_any_work(tmp_path, capsys):
    import pytest

    from jaxho import switching_demo

    for bad in (tmp_path, tmp_path / "missing" / "x.png", tmp_path / "x.txt", tmp_path / "noext"):
        # a folder; a file in a folder that is not there; a name matplotlib cannot write or would rename
        with pytest.raises(SystemExit) as e:
            switching_demo.main(["--out", str(bad)])
        assert e.value.code == 2 and "--out" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        switching_demo.main(["--seed", str(10**20)])
    assert e.value.code == 2 and "--seed" in capsys.readouterr().err


def test_experiment_scripts_number_arguments():
    """experiments/_machine.at_least / positive_float: the argparse types the rerunnable scripts use for sizes and
    steps (a 0 or negative count was a traceback or a NaN in the results JSON)."""
    import argparse
    import sys
    from pathlib import Path

    import pytest

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    from _machine import at_least, positive_float

    assert at_least(1)("3") == 3 and at_least(0)("0") == 0 and at_least(0.5, float)("0.5") == 0.5
    for parse, bad in ((at_least(1), "0"), (at_least(1), "-2"), (at_least(1), "2.5"), (at_least(0, float), "nan"),
                       (positive_float, "0"), (positive_float, "inf"), (positive_float, "x")):
        with pytest.raises(argparse.ArgumentTypeError):
            parse(bad)


def test_profile_summary_reads_a_trace(tmp_path):
    """experiments/profile_train_step.summarize: a jax.profiler trace read back per line, with the named work and
    the idle time between events counted per step (the tool that found the host gap and the transposes)."""
    import glob
    import sys
    from pathlib import Path

    import jax
    import jax.numpy as jnp

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    from profile_train_step import summarize

    f = jax.jit(lambda x: jnp.tanh(x @ x).sum())
    x = jnp.ones((64, 64))
    f(x).block_until_ready()
    jax.profiler.start_trace(str(tmp_path))
    for _ in range(2):
        f(x).block_until_ready()
    jax.profiler.stop_trace()
    (trace,) = glob.glob(str(tmp_path / "**" / "*.xplane.pb"), recursive=True)
    out = summarize(trace, n_steps=2, top=5)
    lines = [ln for plane in out.values() for ln in plane.values()]
    assert lines and all(ln["ms_per_step"] > 0 and ln["idle_ms_per_step"] >= 0 for ln in lines)
    assert all(len(ln["events"]) <= 5 and ln["events"][0]["ms_per_step"] >= ln["events"][-1]["ms_per_step"]
               for ln in lines)
    assert sum(e["calls_per_step"] for ln in lines for e in ln["events"]) >= 1
