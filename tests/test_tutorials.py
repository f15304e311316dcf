"""Tutorials and analysis scripts run (tutorials with --quick)."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_tutorial_01_quick():
    out = subprocess.run([sys.executable, str(ROOT / "tutorials" / "01_build_and_view_scene.py"), "--quick"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    x = float(out.stdout.split("puck at x = ")[1].split(" m")[0])
    assert x > 0.02  # the strike moved the puck forward


def test_restitution_figure(tmp_path):
    png = tmp_path / "r.png"
    out = subprocess.run([sys.executable, str(ROOT / "analysis" / "plot_restitution_calibration.py"), "--out", str(png)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert png.stat().st_size > 10_000
