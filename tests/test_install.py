"""The lean install (scripts/lean_install.py, run by bootstrap.sh): what it leaves out is never needed."""

from __future__ import annotations

import importlib.metadata as md
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import lean_install  # noqa: E402


def _item(name: str, version: str, requires: list[str]) -> dict:
    return {"metadata": {"name": name, "version": version, "requires_dist": requires}}


def test_the_kept_set_follows_requirements_less_the_dropped_edges():
    report = {
        "imap-mapping": _item("imap-mapping", "0.1.0", ["open3d-cpu", "sapien", "pytest; extra == 'dev'"]),
        "open3d-cpu": _item("open3d-cpu", "0.20.0", ["numpy", "dash", "ipywidgets", "nbformat", "configargparse"]),
        "sapien": _item("sapien", "3.0.3", ["opencv-python", "numpy"]),
        "ipywidgets": _item("ipywidgets", "8", ["ipython"]),
        "dash": _item("dash", "4", ["plotly"]),
    }
    plain = lean_install.kept((), report)
    assert {"open3d-cpu", "sapien", "numpy", "dash", "plotly", "opencv-python"} <= plain
    assert not plain & {"ipywidgets", "ipython", "nbformat", "configargparse", "pytest"}
    assert "pytest" in lean_install.kept(("dev",), report)


def test_open3d_and_imaps_modules_import_without_the_left_out_distributions():
    """The modules of every left-out distribution blocked: `import open3d` and imap's mapping, env,
    trainer, evaluation, ROS and viewer modules still import (Open3D needs dash and plotly, which stay);
    the env, trainer and evaluation modules do not import Open3D before a mapper is built."""
    blocked = {"ipywidgets", "nbformat", "configargparse", "IPython", "jedi", "widgetsnbextension",
               "prompt_toolkit", "traitlets", "jupyter_core", "parso", "stack_data", "pexpect"}
    code = f"""
import sys, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split('.')[0] in {blocked!r}:
            raise ImportError('left out by lean_install: ' + name)
sys.meta_path.insert(0, Block())
import imap.envs, imap.factory, imap.rl.trainer, imap.eval.protocols, imap.io.ros, imap.viz
print('open3d before a mapper:', 'open3d' in sys.modules)
import open3d, open3d.core, open3d.t.geometry, cv2
import imap.mapping.mapper, imap.transforms.mapping, imap.transforms.video
print('ok')
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]
    # and Open3D (with the dash and plotly it imports, ~1 s a process) only once something maps
    assert "open3d before a mapper: False" in out.stdout, out.stdout


def test_a_bootstrapped_venv_has_the_headless_opencv_only():
    try:
        md.distribution("opencv-python-headless")
    except md.PackageNotFoundError:
        pytest.skip("a plain pip install (not scripts/bootstrap.sh): the GUI build of OpenCV is expected")
    with pytest.raises(md.PackageNotFoundError):
        md.distribution("opencv-python")  # both would own site-packages/cv2
