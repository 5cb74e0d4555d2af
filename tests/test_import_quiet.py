"""Importing jaxho's kinematics does not print mjx's notices about the optional Warp backend."""

import subprocess
import sys


def test_kinematics_import_prints_nothing():
    out = subprocess.run([sys.executable, "-c", "import jaxho.kinematics"], capture_output=True, text=True,
                         timeout=120, check=True)
    assert "Failed to import" not in out.stdout + out.stderr
    assert out.stdout == ""
