"""examples/: each script runs end to end on tiny_kitchen (issue 24: examples run by the tests)."""

from __future__ import annotations

import sys
from pathlib import Path

import torch

from imap.io.rerun import summarize_rrd

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))


def test_map_a_kitchen_writes_a_recording_of_the_mapped_episode(tmp_path, capsys):
    import map_a_kitchen

    path = map_a_kitchen.main(["--scene", "tiny_kitchen", "--steps", "8", "--out", str(tmp_path)])
    assert path.parent == tmp_path and path.suffix == ".rrd"
    s = summarize_rrd(path)
    assert s["steps"] is not None and s["steps"][1] >= 7
    assert any(e.startswith("/world/objects/") for e in s["entities"])  # fused object submaps
    out = capsys.readouterr().out
    assert "voxels mapped" in out and f"imap-replay {path}" in out


def test_a_custom_transform_composes_with_imaps_chain(capsys):
    import custom_transform as ex

    td = ex.main(["--scene", "tiny_kitchen", "--steps", "6", "--envs", "2"])
    dist = td["next", ex.DISTANCE][..., 0]  # (envs, steps)
    pos = torch.cat([td[ex.keys.T_WORLD_CAM][..., :1, :3, 3], td["next", ex.keys.T_WORLD_CAM][..., :3, 3]], dim=-2)
    want = (pos[..., 1:, :] - pos[..., :-1, :]).norm(dim=-1).cumsum(-1)
    torch.testing.assert_close(dist, want, atol=1e-5, rtol=1e-5)
    assert (td[ex.DISTANCE][..., 0, 0] == 0).all()  # zero at reset
    assert "the camera travelled" in capsys.readouterr().out
