"""The wheel carries every subpackage and the shipped checkpoints (README command 1 is `pip install .`)."""

import tomllib
from pathlib import Path

from jaxho import shipped

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_listed_in_pyproject():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "jaxho").rglob("__init__.py")}
    assert found <= listed, f"add {sorted(found - listed)} to [tool.setuptools] packages"
    assert cfg["package-dir"]["jaxho._checkpoints"] == "checkpoints"


def test_shipped_checkpoints_are_found():
    base = shipped.checkpoints_dir()
    for name in ("synthetic_absrel_lstm", "dynamic_handover_lstm", "dynamic_handover_transformer"):
        assert (base / name / "config.json").is_file(), f"{name} missing under {base}"
    for f in ("mapping.json", "params.msgpack"):  # the pose mapping: one file, which the wheel's "*/*" carries
        assert (base / "mimic_baxter_A" / f).is_file(), f"mimic_baxter_A/{f} missing under {base}"
