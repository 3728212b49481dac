"""A bad argument is refused in about a second: before torch, SAPIEN or Open3D are imported (they take
~8–10 s on this machine; imap-train and imap-eval used to import them before checking anything)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "sapien", "open3d")


@pytest.mark.parametrize("module, args, message", [
    ("imap.cli.train", ["conf/interact_nav.yaml", "env.num_envs=abc", "run_dir=/nonexistent"],
     "imap-train: config key env.num_envs must be an integer, got 'abc'"),
    ("imap.cli.train", ["conf/interact_nav.yaml", "hydra.run.dir=x"], "imap-train: hydra.run.dir=x: hydra.* and hydra/"),
    ("imap.cli.eval", ["voxels", "--scenes", "nope"], "imap-eval: unknown scene 'nope'"),
    ("imap.cli.eval", ["voxelz"], "imap-eval: unknown protocol 'voxelz'"),
    ("imap.cli.eval", ["coverage", "--steps", "0"], "imap-eval: --steps must be >= 1, got 0"),
    ("imap.cli.eval", ["voxels", "--video", "-2"], "imap-eval: --video takes a number of episodes"),
    ("imap.cli.eval", ["voxels", "--scenes", "tiny_kitchen", "--categories", "Foo"], "imap-eval: unknown --categories Foo"),
    ("imap.cli.replay", ["--policy", "random", "--steps", "0"], "imap-replay: --steps must be >= 1, got 0"),
])
def test_a_bad_argument_is_refused_before_the_heavy_imports(module, args, message):
    code = (f"import sys\nfrom {module} import main\ntry:\n    main({args!r})\nexcept SystemExit as e:\n"
            f"    print(e.code)\nprint(sorted(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    lines = out.stdout.strip().splitlines()
    assert out.returncode == 0 and len(lines) >= 2, (out.stdout, out.stderr[-2000:])
    assert lines[-2].startswith(message), lines
    assert lines[-1] == "[]", f"{module} imported {lines[-1]} before refusing {args}"
