import os
import subprocess
import sys

from jaxho import _xla


def test_flag_set_when_accepted_and_probe_agrees():
    # on this jaxlib the flag is accepted: import jaxho must have set it (unless the user opted out)
    if os.environ.get("JAXHO_NO_XLA_FLAGS") == "1":
        return
    assert _xla.flag_accepted() == _xla._probe()
    if _xla.flag_accepted():
        assert _xla.FLAG in os.environ.get("XLA_FLAGS", "")


def test_unknown_flag_is_never_set(monkeypatch, tmp_path):
    # a jaxlib that rejects the flag (jaxlib 0.11 still contains its name): nothing is set, import still works
    monkeypatch.setattr(_xla, "VERIFIED", ("never",))
    monkeypatch.setattr(_xla, "_probe", lambda: False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setattr(_xla, "backend_initialised", lambda: False)
    assert "not accepted" in _xla.apply()
    assert "XLA_FLAGS" not in os.environ


def test_user_value_and_opt_out_win(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true")
    assert _xla.apply() == "user-set"
    monkeypatch.setenv("JAXHO_NO_XLA_FLAGS", "1")
    assert "disabled" in _xla.apply()


def test_import_in_fresh_process_is_fast_and_sets_status():
    code = "import time; t=time.perf_counter(); import jaxho; print(jaxho._xla.STATUS); print(time.perf_counter()-t)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={k: v for k, v in os.environ.items() if k != "XLA_FLAGS"})
    assert out.returncode == 0, out.stderr
    status, seconds = out.stdout.split("\n")[:2]
    assert status in ("set", "disabled by JAXHO_NO_XLA_FLAGS") or status.startswith("flag not accepted")
    assert float(seconds) < 5.0


def test_import_after_jax_started_warns_in_a_fresh_process():
    code = ("import warnings; warnings.simplefilter('always'); import jax; jax.numpy.zeros(1).block_until_ready(); "
            "import jaxho; print(jaxho._xla.STATUS)")
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXHO_NO_XLA_FLAGS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("too late")
    assert ("import jaxho before" in out.stderr.replace("Import", "import")) == _xla.flag_accepted()
