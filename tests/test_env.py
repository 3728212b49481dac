"""KitchenEnv: TorchRL specs, batching, seeding, bad input, gymnasium registration."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import SerialEnv
from torchrl.envs.utils import check_env_specs

from imap import keys
from imap.envs import KitchenEnv, make_env

TINY = {"scenes": "tiny_kitchen", "max_steps": 20}


@pytest.fixture(scope="module")
def env2():
    env = KitchenEnv(TINY, num_envs=2, seed=0)
    yield env
    env.close()


def test_check_env_specs_batched(env2):
    check_env_specs(env2)
    td = env2.rollout(5)
    assert td.batch_size == torch.Size([2, 5])
    assert td["next", keys.RGB].shape == (2, 5, 3, 80, 80) and td["next", keys.RGB].dtype == torch.uint8
    assert td["next", keys.DEPTH].dtype == torch.float32
    assert td["next", keys.AFFORDANCE].shape == (2, 5, 2, 80, 80)
    assert td["next", keys.ACTION_MASK].shape == (2, 5, 7)
    # no reward weights in the env: its reward is the unweighted count of firsts (the transform weights it)
    r = td["next", keys.REWARD]
    torch.testing.assert_close(r, td["next", keys.NEW_INTERACTION] + td["next", keys.NEW_CELL])


def test_check_env_specs_unbatched_and_options():
    env = KitchenEnv({**TINY, "interaction": False}, num_envs=None, seed=1)
    check_env_specs(env)
    assert env.action_spec.n == 5 and env.batch_size == torch.Size([])
    env.close()


@pytest.mark.slow
def test_serial_env():  # ParallelEnv: tests/test_transforms.py (one set of spawned workers for the suite)
    serial = SerialEnv(2, lambda: make_env(TINY))
    check_env_specs(serial)
    td = serial.rollout(4)
    assert td.batch_size == torch.Size([2, 1, 4])  # two envs, each a batch of one kitchen
    serial.close()


def test_seeding_gives_identical_rollouts():
    def run(seed):
        env = KitchenEnv(TINY, num_envs=2)
        env.set_seed(seed)
        td = env.reset()
        frames = [td[keys.RGB].clone()]
        for t in range(6):
            td["action"] = torch.tensor([t % 5, (t + 2) % 5])
            td = env.step(td)["next"]
            frames.append(td[keys.RGB].clone())
        env.close()
        return torch.stack(frames)
    a, b, c = run(7), run(7), run(8)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_partial_reset_honours_the_mask(env2):
    td = env2.reset()
    for _ in range(3):
        td["action"] = torch.tensor([0, 1])
        td = env2.step(td)["next"]
    before = td[keys.T_WORLD_CAM].clone()
    # TorchRL semantics: the caller passes its current data; entries not reset are kept
    out = env2.reset(td.clone().set("_reset", torch.tensor([[True], [False]])))
    assert torch.equal(out[keys.T_WORLD_CAM][1], before[1])
    assert out[keys.VISITED_CELLS][0].item() == 1


def test_time_limit_truncates(env2):
    td = env2.rollout(25, break_when_any_done=True)
    assert td.shape[-1] == 20
    assert td["next", keys.TRUNCATED][:, -1].all() and not td["next", keys.TERMINATED].any()


@pytest.mark.parametrize(
    "bad, match",
    [
        (torch.tensor([7, 0]), "out of range"),
        (torch.tensor([0.0, 1.0]), "integer tensor"),
        (torch.tensor([[0], [1]]), "shape"),
    ],
)
def test_bad_actions_raise_clear_errors(env2, bad, match):
    td = env2.reset()
    td["action"] = bad
    with pytest.raises((ValueError, TypeError), match=match):
        env2.step(td)


@pytest.mark.parametrize(
    "cfg, match",
    [
        ({"scenes": "nowhere"}, "unknown scene 'nowhere'"),
        ({"max_stepz": 3}, "unknown env option 'max_stepz'.*max_steps"),
        ({"camera": {"width": 81}}, "multiples of 5"),
        ({"camera": {"widht": 80}}, "unknown camera option"),
        ({"reach": -1.0}, "reach must be"),
        ({"max_steps": "many"}, "must be an integer"),
        ({"interaction": "yes"}, "true/false"),
    ],
)
def test_bad_config_raises_clear_errors(cfg, match):
    with pytest.raises(ValueError, match=match):
        KitchenEnv({**TINY, **cfg})


def test_num_envs_validation():
    with pytest.raises(ValueError, match="num_envs"):
        KitchenEnv(TINY, num_envs=0)


def test_gymnasium_registration_and_checker():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import imap.envs.gym  # noqa: F401  (registers imap/Kitchen-v0)

    env = gym.make("imap/Kitchen-v0", config=TINY)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs[keys.RGB].shape == (3, 80, 80)
    obs, reward, terminated, truncated, info = env.step(0)
    assert isinstance(reward, float)
    env.close()


def test_partitioned_scenes_cover_the_split_disjointly():
    from imap.sim.scenes import TRAIN_SCENES

    env = KitchenEnv({"scenes": "train"}, num_envs=4, partition_scenes=True)
    shares = [w.scene_names for w in env.worlds]
    assert sorted(sum(shares, [])) == sorted(TRAIN_SCENES)
    assert all(not set(a) & set(b) for i, a in enumerate(shares) for b in shares[i + 1:])
    env.close()


def test_constructors_name_the_argument_of_the_wrong_type():
    """KitchenEnv and build_env refuse a wrong config, seed or num_envs with the argument's name and
    what is accepted, before any scene is built; a float seed is not truncated (issue 27)."""
    import pytest

    from imap.factory import build_env

    for kw, err, match in (
            (dict(config="tiny_kitchen"), TypeError, r"config must be a WorldConfig.*pass \{'scenes': 'tiny_kitchen'\}"),
            (dict(config=TINY, seed="abc"), TypeError, "seed must be an integer or None, got str 'abc'"),
            (dict(config=TINY, seed=1.5), TypeError, "seed must be an integer or None, got float 1.5"),
            (dict(config=TINY, seed=True), TypeError, "seed must be an integer or None, got bool"),
            (dict(config=TINY, seed=-1), ValueError, r"seed must be in \[0, 2\*\*63\)"),
            (dict(config=TINY, num_envs=2.0), ValueError, "num_envs must be a positive integer or None")):
        with pytest.raises(err, match=match):
            KitchenEnv(**kw)
    for kw, err, match in ((dict(num_envs=0, seed=0), ValueError, "build_env: num_envs must be a positive integer"),
                           (dict(num_envs=1, seed=0.5), TypeError, "seed must be an integer or None, got float"),
                           (dict(cfg="conf/nav.yaml", num_envs=1, seed=0), TypeError, "build_env: cfg must be a config mapping")):
        with pytest.raises(err, match=match):
            build_env(**{"env": {"scenes": "tiny_kitchen"}, **kw})


_FIRST_PICTURE = """
import time, numpy as np, sapien
from imap.sim import render
t = time.perf_counter(); render.ensure_renderer(); warm = time.perf_counter() - t
out = {}
for shader in ("imap", "default"):
    scene = sapien.Scene()
    cam = render.add_camera(scene, "cam", 80, 80, 90.0, 0.05, 10.0, shader)
    b = scene.create_actor_builder()
    b.add_box_visual(half_size=[0.3, 0.2, 0.4], material=[0.8, 0.2, 0.2, 1.0])
    b.build_static(name="box").set_pose(sapien.Pose([1.2, 0.1, 0.0]))
    scene.set_ambient_light([0.3, 0.3, 0.3])
    scene.update_render(); cam.take_picture()
    out[shader] = (cam.get_picture("Position"), cam.get_picture("Segmentation"))
# what imap reads: the position's xyz (depth from z) and the segmentation's mesh and actor ids
same = (np.array_equal(out["imap"][0][..., :3], out["default"][0][..., :3])
        and np.array_equal(out["imap"][1][..., :2], out["default"][1][..., :2]))
print(f"{warm:.2f} {same} {int((out['imap'][1][..., 1] > 0).sum())}")
"""


def test_a_new_process_renders_its_first_picture_without_the_brdf_table():
    """svulkan2 computes a BRDF lookup table on a process's first picture when the shader pack
    declares samplerBRDFLUT: ~9 s on lavapipe, paid by every worker, evaluation and test process.
    The imap pack samples none and declares none (first picture ~1 s), and gives SAPIEN's default
    pack's positions and ids, what imap reads of them (that pack is warmed only when used)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _FIRST_PICTURE], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    warm, same, pixels = out.stdout.split()
    assert float(warm) < 4.0, f"warming the renderer took {warm} s (the BRDF table: ~9 s)"
    assert same == "True" and int(pixels) > 100
