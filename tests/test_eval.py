"""imap-eval: every protocol end to end on short budgets with the random and scripted policies, a
checkpoint from the training code, the frontier baseline's behaviour, and clear errors."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from torchrl.envs import TransformedEnv

from imap.cli.eval import main as eval_main
from imap.envs import KitchenEnv
from imap.eval import Job, resolve_policies, resolve_policy, run_job
from imap.eval.policies import build_policy, shipped_checkpoints
from imap.transforms import CoverageMetrics, PanopticMapping

ROOT = Path(__file__).resolve().parents[1]


def _rows(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def _png_ok(path: Path) -> None:
    assert path.stat().st_size > 5000, path
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_coverage_protocol_end_to_end(tmp_path, capsys):
    out = tmp_path / "cov"
    eval_main(["coverage", "--policies", "random", "frontier", "--scenes", "tiny_kitchen", "--episodes", "2",
               "--steps", "40", "--out", str(out), "--no-progress"])
    assert "frontier" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["policies"]) == {"random", "frontier"}
    curves = _rows(out / "coverage_curves.csv")
    assert len(curves) == 2 * 40 and curves[0]["step"] == "1"
    episodes = _rows(out / "coverage_episodes.csv")
    assert len(episodes) == 4
    # the same episodes (seeds) for every policy: a paired comparison
    seeds = {p: [r["episode_seed"] for r in episodes if r["policy"] == p] for p in ("random", "frontier")}
    assert seeds["random"] == seeds["frontier"]
    oc = np.array([float(r["oc_mean"]) for r in curves if r["policy"] == "frontier"])
    assert np.all(np.diff(oc) >= 0) and 0.0 <= oc[-1] <= 1.0  # cumulative per episode
    _png_ok(out / "coverage.png")
    arrays = np.load(out / "arrays.npz")
    assert arrays["frontier/position_coverage"].shape == (2, 40)
    settings = json.loads((out / "settings.json").read_text())
    assert settings["policies"][1]["kind"] == "frontier" and settings["steps"] == 40


def test_same_seed_same_result_and_workers_agree(tmp_path):
    job = Job(resolve_policy("random"), "tiny_kitchen", 2, 25, seed=3)
    a, b = run_job(job), run_job(job)
    np.testing.assert_array_equal(a["position_coverage"], b["position_coverage"])
    from imap.eval.protocols import run_jobs

    two = run_jobs([job, Job(resolve_policy("frontier"), "tiny_kitchen", 2, 25, seed=3)], workers=2, progress=False)
    np.testing.assert_array_equal(two[0]["position_coverage"], a["position_coverage"])


def test_default_workers_one_per_cpu_for_long_runs_one_process_for_short(monkeypatch):
    from imap.eval import protocols

    monkeypatch.setattr("imap.rl.cpu.available_cpus", lambda: 2)
    pol = resolve_policy("random")
    short = [Job(pol, "tiny_kitchen", 2, 25, seed=0) for _ in range(4)]
    assert protocols.auto_workers(short) == 1  # 200 steps: starting workers costs more than it saves
    long = [Job(pol, f"kitchen_eval_0{i}", 2, 400, seed=0) for i in range(5)]
    assert protocols.auto_workers(long) == 2
    assert protocols.auto_workers([Job(pol, "kitchen_eval_00", 10, 1024, seed=0)]) == 1  # one job: nothing to spread
    monkeypatch.setattr("imap.rl.cpu.available_cpus", lambda: 16)
    assert protocols.auto_workers(long) == 5  # at most one per job


def test_frontier_explores_and_interacts_better_than_random():
    pol = {p: run_job(Job(resolve_policy(p), "kitchen_eval_00", 2, 150, seed=0)) for p in ("random", "frontier")}
    for k in ("position_coverage", "object_coverage"):
        assert pol["frontier"][k][:, -1].mean() > pol["random"][k][:, -1].mean() + 0.05, k
    # the recorded actions agree with the mask they were chosen under: an interaction succeeds
    # exactly when the mask said it would
    from imap.eval.actions import action_statistics

    for r in pol.values():
        names = r["action_names"]
        for n in ("take", "put"):
            i = names.index(n)
            chosen = r["actions"] == i
            np.testing.assert_array_equal(r["action_success"][chosen], r["action_mask"][..., i][chosen])
    st = {p: action_statistics([r]) for p, r in pol.items()}
    assert st["frontier"]["take"]["chosen_if_infeasible"] == 0.0  # it takes only when it can
    assert st["frontier"]["take"]["chosen_if_feasible"] > st["random"]["take"]["chosen_if_feasible"]
    assert abs(sum(st["random"]["chosen"].values()) - 1.0) < 1e-9 and st["random"]["frames"] == 2 * 150
    # takes per distinct object: every successful take counted, each object once
    fr, take = pol["frontier"], pol["frontier"]["action_names"].index("take")
    takes = ((fr["actions"] == take) & fr["action_success"]).sum()
    objects = sum(fr["interacted"][e, [o["id"] for o in ids if o["pickupable"]]].sum() for e, ids in enumerate(fr["ids"]))
    assert takes >= objects >= 1
    assert st["frontier"]["take"]["successes_per_episode"] == takes / 2
    assert st["frontier"]["take"]["per_object"] == takes / objects >= 1.0


def test_frontier_only_takes_what_it_can():
    base = KitchenEnv({"scenes": "tiny_kitchen", "max_steps": 120}, num_envs=1, seed=1)
    env = TransformedEnv(base, CoverageMetrics())
    try:
        policy = build_policy(resolve_policy("frontier"), env, seed=0)
        td = env.reset()
        policy.reset()
        take, put = base.actions.index("take"), base.actions.index("put")
        taken = 0
        for _ in range(120):
            a = policy.act(td)
            if int(a) in (take, put):
                assert td["action_mask"][0, int(a)], "the frontier policy chose an infeasible interaction"
            td.set("action", a)
            td = env.step(td)["next"]
            taken += int(int(a) == take)
        assert taken >= 1 and td["object_coverage"].item() > 0
    finally:
        env.close()


def test_voxels_protocol_writes_recordings_and_images(tmp_path):
    out = tmp_path / "vox"
    eval_main(["voxels", "--policies", "random", "frontier", "--scenes", "tiny_kitchen", "--episodes", "1",
               "--steps", "30", "--completeness-every", "10", "--out", str(out), "--no-progress"])
    summary = json.loads((out / "summary.json").read_text())
    curves, objects = _rows(out / "voxels_curves.csv"), _rows(out / "voxels_objects.csv")
    for p in ("random", "frontier"):
        # the headline number, the last point of the curve and the per-object table tell the same count
        final = summary["policies"][p]["observed_voxels_final"]["mean"]
        assert final == float([r for r in curves if r["policy"] == p][-1]["voxels_mean"])
        assert final == sum(int(r["observed_voxels"]) for r in objects if r["policy"] == p)
        recs = summary["policies"][p]["recordings"]
        assert len(recs) == 1 and Path(recs[0]).stat().st_size > 10_000
    assert summary["policies"]["frontier"]["observed_voxels_final"]["mean"] > 0
    take = summary["policies"]["frontier"]["actions"]["take"]  # takes per distinct object (issue 22)
    assert take["per_object"] != take["per_object"] or take["per_object"] >= 1.0
    if take["objects_per_episode"]:
        assert take["successes_per_episode"] == pytest.approx(take["objects_per_episode"] * take["per_object"])
    for p in ("random", "frontier"):  # ScanBot's metrics, for every policy
        assert 0.0 < summary["policies"][p]["SC"]["mean"] < 1.0 and 0.0 <= summary["policies"][p]["OQ"]["mean"] < 1.0
    assert len(_rows(out / "voxels_scene.csv")) == 2
    rows = _rows(out / "voxels_curves.csv")
    vox = [float(r["voxels_mean"]) for r in rows if r["policy"] == "frontier"]
    assert len(vox) == 30 and all(b >= a for a, b in zip(vox, vox[1:]))  # observed voxels never decrease
    assert objects and {"object", "category", "completeness", "interacted"} <= set(objects[0])
    # one episode per policy: nothing to pair a confidence interval on
    assert summary["paired"] == {"random - frontier": {m: {"episodes": None, "kitchens": None}
                                                       for m in ("observed_voxels", "completeness")}}

    for name in ("voxels.png", "voxels_by_category.png", "reconstructions.png"):
        _png_ok(out / name)


def test_occlusion_protocol(tmp_path):
    out = tmp_path / "occ"
    eval_main(["occlusion", "--policies", "random", "frontier", "--episodes", "1", "--steps", "30", "--no-record",
               "--out", str(out), "--no-progress"])
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["groups"]["occlusion_shelf"]) == {"hidden", "occluders", "shelf"}
    for p in ("random", "frontier"):
        s = summary["policies"][p]
        assert 0.0 <= s["shelf_completeness_final"]["mean"] <= 1.0
        assert s["hidden_objects_seen_mean"] <= len(summary["groups"]["occlusion_shelf"]["hidden"])
    assert len(_rows(out / "occlusion_episodes.csv")) == 2
    _png_ok(out / "occlusion.png")
    _png_ok(out / "reconstructions.png")


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    from imap.config import load_config
    from imap.rl.trainer import train

    tmp = tmp_path_factory.mktemp("run")
    cfg = load_config(ROOT / "conf" / "nav.yaml",
                      ["env.scenes=tiny_kitchen", "env.num_envs=2", "env.num_workers=1", "train.steps_per_env=32",
                       "train.minibatch=32", "train.epochs=1", "env.max_steps=40", "train.frames=128",
                       "train.eval_every=0", f"run_dir={tmp}"])
    return train(cfg, progress=False).root


def test_a_training_checkpoint_loads_into_imap_eval(trained_run, tmp_path):
    from imap.rl.export import export_policy

    exported = tmp_path / "nav.pt"
    meta = export_policy(trained_run, exported)
    assert meta["frames"] == 128 and exported.stat().st_size < (trained_run / "checkpoints" / "latest.pt").stat().st_size
    out = tmp_path / "cov"
    eval_main(["coverage", "--policies", str(trained_run), str(exported), "random", "--scenes", "tiny_kitchen",
               "--episodes", "1", "--steps", "20", "--out", str(out), "--no-progress"])
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["policies"]) == ["nav", "nav#2", "random"]
    nav = summary["policies"]["nav"]
    assert nav["kind"] == "checkpoint" and nav["env"]["interaction"] is False and nav["checkpoint"]["frames"] == 128
    # the run directory and its export are the same network: same seed → same actions → same coverage
    arr = np.load(out / "arrays.npz")
    np.testing.assert_array_equal(arr["nav/position_coverage"], arr["nav#2/position_coverage"])


@pytest.mark.parametrize("name", sorted(shipped_checkpoints()))
def test_shipped_checkpoints_load_and_act(name):
    spec = resolve_policy(name)
    assert spec.kind == "checkpoint" and spec.meta["frames"] > 0
    r = run_job(Job(spec, "tiny_kitchen", 1, 5, seed=0))
    assert r["position_coverage"].shape == (1, 5)


def test_scene_metrics_grow_with_what_was_seen():
    from imap.eval.scene_metrics import scene_metrics
    from imap.mapping import PanopticMapper

    base = KitchenEnv({"scenes": "tiny_kitchen"}, num_envs=1, seed=0)
    try:
        env = TransformedEnv(base, PanopticMapping())
        env.reset()
        empty = scene_metrics(base.kitchens[0], PanopticMapper())
        assert empty["SC"] == 0.0 and empty["OQ"] == 0.0
        first = scene_metrics(base.kitchens[0], env.transform.mappers[0])
        td = env.rollout(12, lambda td: td.set("action", torch.full((1,), 1)))  # turn on the spot
        after = scene_metrics(base.kitchens[0], env.transform.mappers[0])
        assert 0.0 < first["SC"] < after["SC"] < 1.0 and after["OQ"] >= first["OQ"]
        assert td.shape[-1] == 12
    finally:
        base.close()


@pytest.mark.parametrize("argv, match", [
    (["bogus"], "unknown protocol 'bogus'; choose one of coverage, voxels, occlusion"),
    (["coverage", "--policies", "no/such/ckpt.pt"], "unknown policy 'no/such/ckpt.pt'"),
    (["coverage", "--scenes", "kitchen_eval_99"], "unknown scene 'kitchen_eval_99'"),
    (["coverage", "--episodes", "0"], "--episodes must be >= 1"),
    (["occlusion", "--scenes", "tiny_kitchen", "--policies", "random"], "needs a scene with 'hidden'"),
])
def test_bad_arguments_give_clear_errors(argv, match, capsys):
    with pytest.raises(SystemExit) as exc:
        eval_main(argv + ["--no-progress", "--out", "/tmp/imap-eval-never-written"])
    assert match in str(exc.value)


def test_a_file_that_is_not_a_checkpoint_is_rejected(tmp_path):
    bad = tmp_path / "weights.pt"
    torch.save({"state_dict": {}}, bad)
    with pytest.raises(ValueError, match="not an imap policy checkpoint"):
        resolve_policies([str(bad)])
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable PyTorch checkpoint"):
        resolve_policies([str(junk)])


def test_coverage_include_joins_earlier_runs_and_refuses_other_episodes(tmp_path):
    common = ["--scenes", "tiny_kitchen", "--steps", "15", "--no-progress"]
    eval_main(["coverage", "--policies", "random", "--episodes", "2", "--out", str(tmp_path / "a")] + common)
    eval_main(["coverage", "--policies", "frontier", "--include", str(tmp_path / "a"), "--episodes", "2",
               "--out", str(tmp_path / "b")] + common)
    a = json.loads((tmp_path / "a" / "summary.json").read_text())
    b = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert list(b["policies"]) == ["frontier", "random"]
    assert b["policies"]["random"]["PC@15"] == a["policies"]["random"]["PC@15"]
    assert len(_rows(tmp_path / "b" / "coverage_curves.csv")) == 2 * 15
    with pytest.raises(SystemExit, match="different episodes"):
        eval_main(["coverage", "--policies", "frontier", "--include", str(tmp_path / "a"), "--episodes", "1",
                   "--out", str(tmp_path / "c")] + common)
    # another world: the message names the config entries that differ, not the two whole configs
    with pytest.raises(SystemExit, match=r"--config 'none' there vs 'one' here") as err:
        eval_main(["coverage", "--policies", "frontier", "--include", str(tmp_path / "a"), "--episodes", "2",
                   "--config", str(ROOT / "conf" / "clutter" / "nav.yaml"), "--out", str(tmp_path / "c")] + common)
    assert len(str(err.value)) < 400, err.value
    eval_main(["coverage", "--policies", "random", "--episodes", "2", "--config", str(ROOT / "conf" / "nav.yaml"),
               "--out", str(tmp_path / "d")] + common)
    with pytest.raises(SystemExit, match=r"config env.placement 'spread' there vs 'clutter' here") as err:
        eval_main(["coverage", "--policies", "frontier", "--include", str(tmp_path / "d"), "--episodes", "2",
                   "--config", str(ROOT / "conf" / "clutter" / "nav.yaml"), "--out", str(tmp_path / "c")] + common)
    assert len(str(err.value)) < 800 and "'train'" not in str(err.value), err.value


def test_occlusion_shards_by_policy_merge_into_one_run(tmp_path):
    common = ["--episodes", "1", "--steps", "12", "--no-record", "--no-progress"]
    eval_main(["occlusion", "--policies", "random", "--out", str(tmp_path / "a")] + common)
    eval_main(["occlusion", "--policies", "frontier", "--out", str(tmp_path / "b")] + common)
    eval_main(["occlusion", "--include", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "ab")]
              + common)  # no --policies: only the shards
    merged = json.loads((tmp_path / "ab" / "summary.json").read_text())
    assert list(merged["policies"]) == ["random", "frontier"]
    for shard, label in (("a", "random"), ("b", "frontier")):
        alone = json.loads((tmp_path / shard / "summary.json").read_text())
        assert merged["policies"][label] == alone["policies"][label]
        arrays, part = np.load(tmp_path / "ab" / "arrays.npz"), np.load(tmp_path / shard / "arrays.npz")
        for k in part.files:
            np.testing.assert_array_equal(arrays[k], part[k])
    assert len(_rows(tmp_path / "ab" / "occlusion_episodes.csv")) == 2
    with pytest.raises(SystemExit, match="different episodes"):
        eval_main(["occlusion", "--include", str(tmp_path / "a"), "--out", str(tmp_path / "c"),
                   "--episodes", "1", "--steps", "11", "--no-record", "--no-progress"])


def test_coverage_shards_by_scene_merge_and_must_pair_up(tmp_path):
    common = ["--policies", "random", "--episodes", "2", "--steps", "10", "--no-progress"]
    eval_main(["coverage", "--scenes", "tiny_kitchen", "--out", str(tmp_path / "a")] + common)
    eval_main(["coverage", "--scenes", "occlusion_shelf", "--out", str(tmp_path / "b")] + common)
    eval_main(["coverage", "--policies", "--include", str(tmp_path / "a"), str(tmp_path / "b"), "--episodes", "2",
               "--steps", "10", "--no-progress", "--out", str(tmp_path / "ab")])
    merged = json.loads((tmp_path / "ab" / "summary.json").read_text())
    assert merged["scenes"] == ["tiny_kitchen", "occlusion_shelf"]
    assert set(merged["policies"]["random"]["per_scene"]) == {"tiny_kitchen", "occlusion_shelf"}
    a, b, ab = (np.load(tmp_path / d / "arrays.npz") for d in ("a", "b", "ab"))
    np.testing.assert_array_equal(ab["random/object_coverage"],
                                  np.concatenate([a["random/object_coverage"], b["random/object_coverage"]]))
    # a policy on fewer scenes than the others would make an unpaired comparison
    with pytest.raises(SystemExit, match="every policy needs the same scenes"):
        eval_main(["coverage", "--policies", "frontier", "--scenes", "tiny_kitchen", "occlusion_shelf",
                   "--include", str(tmp_path / "a"), "--episodes", "2", "--steps", "10", "--no-progress",
                   "--out", str(tmp_path / "c")])


def test_paired_difference_pairs_episodes_by_key_with_a_t_interval():
    from imap.eval.protocols import paired_difference

    a = {("s0", 0): 110.0, ("s0", 1): 95.0, ("s1", 0): 130.0, ("s1", 1): 100.0, ("s2", 0): 7.0}
    b = {("s0", 0): 100.0, ("s0", 1): 100.0, ("s1", 0): 110.0, ("s1", 1): 90.0}  # no ("s2", 0): unpaired
    d = paired_difference(a, b)
    diffs = np.array([10.0, -5.0, 20.0, 10.0])
    assert d["n"] == 4 and d["a_better"] == 3 and d["mean"] == pytest.approx(diffs.mean())
    half = 3.182 * diffs.std(ddof=1) / 2.0  # t(0.975, 3 dof) * s / sqrt(4)
    assert d["ci95"] == pytest.approx([diffs.mean() - half, diffs.mean() + half])
    assert paired_difference({("s0", 0): 1.0}, b) is None


def test_policies_without_a_fixed_colour_never_take_another_policys():
    from matplotlib.colors import to_hex

    from imap.eval.plots import _colors
    from imap.viz import POLICY_COLORS

    c = _colors(["my_run", "nav", "other_run", "interact_nav#2"])
    assert to_hex(c["nav"]) == to_hex(POLICY_COLORS["nav"]) and c["interact_nav#2"] == POLICY_COLORS["interact_nav"]
    fixed = {to_hex(v) for v in POLICY_COLORS.values()}
    assert to_hex(c["my_run"]) not in fixed and to_hex(c["other_run"]) not in fixed
    assert to_hex(c["my_run"]) != to_hex(c["other_run"])


def test_a_refused_include_deletes_and_writes_nothing(tmp_path):
    """Every --include is read and checked before --out is prepared: a refused one (other seed, cut
    shard) leaves an --overwrite target as it was and creates no new --out (issue 27)."""
    import hashlib

    base = ["coverage", "--policies", "random", "--scenes", "tiny_kitchen", "--episodes", "1", "--steps", "5",
            "--no-progress"]
    eval_main(base + ["--out", str(tmp_path / "a")])
    eval_main(base + ["--seed", "1", "--out", str(tmp_path / "prev")])

    def tree(d):
        return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(Path(d).iterdir()) if p.is_file()}

    before = tree(tmp_path / "prev")
    with pytest.raises(SystemExit, match=r"--include .*a: different episodes.*seed"):
        eval_main(base + ["--seed", "1", "--include", str(tmp_path / "a"), "--out", str(tmp_path / "prev"),
                          "--overwrite"])
    assert tree(tmp_path / "prev") == before
    shard = tmp_path / "a" / "jobs.pkl.gz"
    data = shard.read_bytes()
    for cut in (0, 10, len(data) // 2):
        shard.write_bytes(data[:cut])
        with pytest.raises(SystemExit, match=r"jobs.pkl.gz is cut or not an imap-eval shard.*rerun"):
            eval_main(base + ["--include", str(tmp_path / "a"), "--out", str(tmp_path / "new")])
        assert not (tmp_path / "new").exists()


def test_an_output_written_before_an_option_existed_still_pairs():
    """Adding config keys (env.put_receptacles, reward.voxel_key, a logger section) made every earlier
    imap-eval output "different episodes" for --include; the episodes are compared on env, mapping
    and reward in today's schema, the options they predate at the values they had."""
    from imap.config import load_config, to_container
    from imap.eval.protocols import _episode_config

    today = to_container(load_config(ROOT / "conf" / "clutter" / "nav.yaml"))
    old = json.loads(json.dumps(today))
    for k in ("put_receptacles", "affordance_channels", "movement", "affordance", "affordance_model"):
        old["env"].pop(k)
    old["reward"].pop("voxel_key")
    old.pop("logger")
    old["train"]["frames"] = 5
    assert _episode_config(old) == _episode_config(today)
    old["env"]["placement"] = "spread"
    assert _episode_config(old) != _episode_config(today)


def test_eval_video_films_the_first_episodes_as_webm(tmp_path):
    """Issue 24: ``imap-eval --video`` writes each (policy, scene)'s first N episodes: rgb beside the
    affordance channels, one frame per step and the reset's, decodable VP9."""
    import cv2

    eval_main(["coverage", "--policies", "random", "--scenes", "tiny_kitchen", "--episodes", "2", "--steps", "6",
               "--video", "--no-progress", "--workers", "1", "--out", str(tmp_path / "out")])
    films = sorted((tmp_path / "out" / "videos" / "random" / "tiny_kitchen").iterdir())
    assert [f.name for f in films] == ["random_env0_ep0000.webm"]  # --video alone: one episode
    cap = cv2.VideoCapture(str(films[0]))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    assert len(frames) == 7  # the reset's frame and 6 steps
    h, w = frames[0].shape[:2]
    assert w == 2 * 80 * 4 and h > 80 * 4  # rgb | affordance overlay at 4x, under a banner
