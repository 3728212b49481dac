"""Configs under Hydra: every file in conf/ composes to the values the loader gave before Hydra,
Hydra's override grammar works or fails in one line, and ``imap-train -m`` sweeps into run dirs."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from imap.conf_compose import sweep_jobs
from imap.config import ConfigError, load_config, to_container

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
# recorded with the defaults-list loader that Hydra replaced (main at 43cfedc, with the configs of
# that commit; scripts in the commit message of "Record every conf/ config's resolved values"): the
# resolved config of every file, and of a few override sets
BEFORE = json.loads((Path(__file__).parent / "data" / "configs_before_hydra.json").read_text())
TINY = ["env.scenes=tiny_kitchen", "env.num_envs=2", "env.num_workers=1", "train.steps_per_env=32",
        "train.minibatch=32", "train.epochs=1", "env.max_steps=40", "train.eval_episodes=1"]


# keys added to conf/base.yaml since the recording (with the default that keeps the old behaviour)
ADDED_SINCE = {("env", "affordance_novel"): False, ("env", "placement"): "spread", ("env", "lying_fraction"): 0.0,
               ("env", "put_yaw"): "kept", ("model", "memory"): "none", ("model", "memory_size"): 256,
               ("train", "sequence"): 32, ("reward", "voxel_key"): "voxel_gain",
               ("model", "arch"): "imap", ("env", "put_receptacles"): "surface",
               ("env", "affordance_channels"): "imap", ("env", "movement"): "continuous",
               ("env", "affordance"): "gt", ("env", "affordance_model"): None,
               ("env", "affordance_runtime"): "torch", ("train", "eval_video"): False,
               ("env", "pitch_min_deg"): -30.0, ("env", "pitch_max_deg"): 60.0, ("env", "start_pitch_deg"): 0.0,
               ("env", "agent_radius"): 0.2, ("env", "take_threshold"): 0.3, ("env", "put_threshold"): 0.1,
               ("env", "open_threshold"): 0.1, ("mapping", "segmentation"): "gt", ("mapping", "segmentation_model"): None,
               ("mapping", "segmentation_runtime"): "torch",
               # the one exception to "keeps the old behaviour", on purpose: before it existed the update's
               # threads followed the load, which made runs not repeatable (docs/run_safety.md)
               ("train", "adapt_threads"): False}
SCANBOT_ADDED = {"resume": False, "progress": True}
# configs added since the recording: (the recorded config they extend, the keys they change)
NEW_CONFIGS = {"interact_nav_novel": ("interact_nav", {("name",): "interact_nav_novel",
                                                       ("env", "affordance_novel"): True})}


def _canonical(cfg, added=ADDED_SINCE) -> str:
    """JSON with types (1 vs 1.0), without the sections and keys added since the recording (each
    checked to hold its default)."""
    d = to_container(cfg)
    d.pop("collector", None)
    if "logger" in d:  # added since the recording, with the default that keeps the old behaviour
        assert d.pop("logger")["backends"] == ["csv", "tensorboard"]
    if "ppo" in d:  # scanbot_global: top-level keys added since (its trainer's run directory)
        for key, default in SCANBOT_ADDED.items():
            assert d.pop(key) == default, key
    for (section, key), default in added.items():
        if key in d.get(section, {}):  # (scanbot_global has a schema of its own)
            assert d[section].pop(key) == default, (section, key)
    return json.dumps(d, sort_keys=True)


def _load(name: str, overrides=()):
    path = CONF / f"{name}.yaml"
    return load_config(path, list(overrides), schema=path if name == "scanbot_global" else None)


@pytest.mark.parametrize("name", sorted(BEFORE["configs"]))
def test_every_config_composes_to_the_values_recorded_before_hydra(name):
    assert _canonical(_load(name)) == json.dumps(BEFORE["configs"][name], sort_keys=True)


def test_every_config_in_conf_was_recorded():
    assert {p.stem for p in CONF.glob("*.yaml")} == set(BEFORE["configs"]) | set(NEW_CONFIGS)


@pytest.mark.parametrize("name", sorted(NEW_CONFIGS))
def test_configs_added_since_the_recording_differ_from_their_base_only_where_they_say(name):
    base, changes = NEW_CONFIGS[name]
    want = json.loads(json.dumps(BEFORE["configs"][base]))
    for path, value in changes.items():
        if path[:-1]:
            want[path[0]][path[1]] = value
        else:
            want[path[0]] = value
    added = {k: changes.get(k, v) for k, v in ADDED_SINCE.items()}
    got = json.loads(_canonical(_load(name), added={}))
    for (section, key), value in added.items():
        want[section][key] = value
    assert got == want


def _schema_types(want: dict, schema) -> dict:
    """``want`` with an integer at a float field of ``schema`` as that float: since the schema is
    imap/schema.py's dataclasses, OmegaConf holds a field's type (``loss.rho_bar=2`` is 2.0); the
    recording kept the integer of the override."""
    import dataclasses
    import typing

    hints = typing.get_type_hints(schema)
    out = dict(want)
    for f in dataclasses.fields(schema):
        if f.name not in out:
            continue
        if isinstance(out[f.name], dict) and dataclasses.is_dataclass(f.default_factory):
            out[f.name] = _schema_types(out[f.name], f.default_factory)
        elif hints[f.name] is float and isinstance(out[f.name], int) and not isinstance(out[f.name], bool):
            out[f.name] = float(out[f.name])
    return out


@pytest.mark.parametrize("case", sorted(BEFORE["overrides"]))
def test_overrides_give_the_values_recorded_before_hydra(case):
    from imap.schema import RunConfig

    name, overrides = case.split("|")
    want = _schema_types(BEFORE["overrides"][case], RunConfig)
    assert _canonical(_load(name, overrides.split())) == json.dumps(want, sort_keys=True)


def test_collector_section_defaults_to_local():
    cfg = _load("interact_nav")
    assert cfg.collector.backend == "local" and cfg.collector.address is None


def test_groups_and_the_override_forms():
    nav, inter_nav, inter = _load("nav"), _load("interact_nav"), _load("interact")
    # group=option: the reward preset of another config
    assert _load("interact_nav", ["reward=nav"]).reward == nav.reward
    assert _load("interact_nav", ["reward=interact"]).reward == inter.reward
    # the masked configs are interact_nav with the model and loss presets
    vt = _load("interact_nav", ["+model=masked", "+loss=vtrace", "name=interact_nav_masked_vtrace"])
    assert to_container(vt) == to_container(_load("interact_nav_masked_vtrace"))
    assert _load("interact_nav_masked", ["loss=vtrace"]).loss == vt.loss
    # +group: a group the config does not list
    ray = _load("nav", ["+collector=ray", "collector.address=auto"])
    assert ray.collector.backend == "ray" and ray.collector.address == "auto"
    # ~key: back to base.yaml's default; ++key: set (or add) a key
    assert inter.reward.beta == 0.0 and _load("interact", ["~reward.beta"]).reward.beta == 0.2
    assert _load("interact", ["~reward"]).reward == _load("base").reward
    # a schema field has no key to delete: ~ sets it (or a whole section) back to the schema's default
    assert _load("nav", ["env.camera.width=160", "~env.camera"]).env.camera == _load("base").env.camera
    assert _load("scanbot_global", ["~env.num_envs"]).env.num_envs == 2  # its own schema's default
    assert _load("nav", ["++train.frames=5"]).train.frames == 5
    # lists and quoted strings
    assert list(_load("nav", ["env.scenes=[tiny_kitchen,kitchen_train_00]"]).env.scenes) == [
        "tiny_kitchen", "kitchen_train_00"]
    assert _load("nav", ["run_dir='/tmp/a,b'"]).run_dir == "/tmp/a,b"
    assert inter_nav.reward.alpha == 1.0


@pytest.mark.parametrize("override, match", [
    ("+new=1", r"unknown config key 'new' in the command line\. Valid keys: name, seed"),
    ("+train.framez=3", r"unknown config key 'train.framez'.*train\.frames"),
    ("train.framez=3", r"unknown config key 'train.framez' in the command line.*train\.frames"),
    ("+train.frames=5", r"An item is already at 'train.frames'.*\+\+train\.frames=5"),
    ("env.scenes=a,b", r"'env.scenes=a,b' is a sweep: for a list write key=\[a,b\].*-m/--multirun"),
    ("train.lr=1e-3,1e-4", r"is a sweep"),
    ("reward=bogus", r"no config 'reward/bogus'.*options of 'reward': interact, interact_nav, nav, voxel"),
    ("collector=ray", r"collector.*\+collector=ray"),
    ("~nothing_here", r"nothing_here"),
    ("train.frames=abc", r"config key train.frames must be an integer, got 'abc'"),
    ("reward.alpha=yes", r"reward.alpha must be a number"),
    ("a=b=c", r"cannot parse the override"),
    ("nonsense", r"key=value"),
])
def test_bad_overrides_fail_in_one_line(override, match):
    with pytest.raises(ConfigError, match=match) as err:
        _load("interact_nav", [override])
    assert "\n" not in str(err.value)


def test_an_unknown_key_in_a_file_names_the_file(tmp_path):
    (tmp_path / "base.yaml").write_text((CONF / "base.yaml").read_text())
    (tmp_path / "mine.yaml").write_text("defaults:\n  - base\n  - _self_\ntrain:\n  framez: 3\n")
    with pytest.raises(ConfigError, match=r"unknown config key 'train.framez' in .*mine\.yaml"):
        load_config(tmp_path / "mine.yaml")


def test_sweeps_expand_like_hydras_basic_sweeper():
    jobs = sweep_jobs(CONF / "nav.yaml", ["seed=0,1", "train.lr=1e-3,1e-4", "env.num_envs=4"])
    assert len(jobs) == 4 and ["seed=0", "train.lr=0.001", "env.num_envs=4"] in jobs
    rewards = sweep_jobs(CONF / "interact_nav.yaml", ["reward=glob(*)", "hydra.job.chdir=false"])
    assert [j[0] for j in rewards] == [f"reward={r}" for r in ("interact", "interact_nav", "nav", "voxel")]
    assert jobs[0][0] == "seed=0" and sweep_jobs(CONF / "nav.yaml", ["seed=range(3)"])[2] == ["seed=2"]


def _train(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "imap.cli.train", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=600)


def test_a_bad_value_anywhere_in_a_sweep_fails_before_the_first_run(tmp_path):
    out = _train("-m", CONF / "nav.yaml", "seed=0,1", "train.frames=64,abc", f"run_dir={tmp_path}")
    assert out.returncode != 0 and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1] == "imap-train: config key train.frames must be an integer, got 'abc'"
    assert not any(tmp_path.iterdir())
    out = _train(CONF / "nav.yaml", CONF / "interact.yaml", f"run_dir={tmp_path}")
    assert out.returncode != 0 and "add -m/--multirun" in out.stderr


@pytest.mark.slow
def test_multirun_sweep_trains_one_run_per_seed(tmp_path):
    out = _train(CONF / "nav.yaml", "-m", "seed=0,1", "train.frames=64", "train.eval_every=0", *TINY,
                 f"run_dir={tmp_path}", "--no-progress")
    assert out.returncode == 0, out.stderr[-3000:]
    runs = sorted(tmp_path.glob("nav__*"))
    assert [r.name.split("__")[1] for r in runs] == ["0", "1"]
    for r in runs:
        with open(r / "metrics.csv") as f:
            rows = list(csv.DictReader(f))
        assert [int(row["frames"]) for row in rows] == [64] and (r / "checkpoints" / "latest.pt").exists()
        assert load_config(r / "config.yaml", schema=CONF / "base.yaml").seed == int(r.name.split("__")[1])
    (sweep,) = (tmp_path / "multirun").iterdir()
    assert (sweep / "multirun.yaml").exists()
    named = sorted(Path((sweep / str(k) / "run_dir.txt").read_text().strip()) for k in (0, 1))
    assert named == [r.resolve() for r in runs]
    assert "sweep directory:" in out.stdout
    for k, r in enumerate(runs):  # Hydra's job log holds what the job printed (it was empty; issue 27)
        assert "trained 64 frames" in (sweep / str(k) / "imap-train.log").read_text()
        (line,) = (r / "commands.jsonl").read_text().splitlines()  # the run's own record of its command
        assert f"seed={k}" in json.loads(line)["command"]


def test_hydra_settings_in_a_single_run_and_new_sections_on_the_line_are_named(tmp_path):
    from imap.cli.train import main as train_main

    for args, match in ((["hydra.run.dir=/tmp/x"], "hydra.run.dir=/tmp/x: hydra.* and hydra/ settings work in a sweep"),
                        (["++foo.bar=1"], "unknown config key 'foo' in the command line")):
        with pytest.raises(SystemExit) as exc:
            train_main([str(CONF / "nav.yaml"), *args, f"run_dir={tmp_path / 'r'}", "--no-progress"])
        assert match in str(exc.value.code), exc.value.code
    assert not (tmp_path / "r").exists()


def test_the_ablation_group_sets_what_each_file_says():
    """Issue 25: ablation settings are a config group (conf/ablation/), not flags in a script."""
    from imap.config import load_config as load

    conf = Path(__file__).resolve().parents[1] / "conf"
    base = load(conf / "interact_nav.yaml")
    want = {"legacy": {"enclosed_fraction": None, "affordance_in_reach": True, "reward_puts": False},
            "reach1": {"reach": 1.0}, "counter_run": {"put_receptacles": "counter_run"},
            "channels_original": {"affordance_channels": "original"}, "grid": {"movement": "grid"},
            "learned_affordance": {"affordance": "learned", "affordance_runtime": "onnxruntime"}}
    names = sorted(p.stem for p in (conf / "ablation").glob("*.yaml"))
    assert set(want) <= set(names)
    for name in names:
        cfg = load(conf / "interact_nav.yaml", [f"+ablation={name}"])
        changed = {k: cfg.env[k] for k in cfg.env if cfg.env[k] != base.env[k]}
        assert changed and all(k in base.env for k in changed), name
        if name in want:
            assert changed == {k: v for k, v in want[name].items() if base.env[k] != v}, (name, changed)
        assert {k: cfg[k] for k in cfg if k != "env"} == {k: base[k] for k in base if k != "env"}, name


def test_a_config_of_a_sub_directory_takes_the_groups_of_the_top_directory():
    """conf/clutter/interact_nav.yaml +model=gru looked for clutter/model/gru (Hydra resolves a group
    override relative to the primary config's directory): the GRU of the cluttered world could not be
    trained. Through the wrapping primary config the groups are the top directory's, as for
    conf/interact_nav.yaml, and the composed config is the one of the top-level file plus the group."""
    clutter = _load("clutter/interact_nav")
    assert clutter.env.placement == "clutter" and clutter.name == "clutter_interact_nav"
    gru = _load("clutter/interact_nav", ["+model=gru"])
    want = to_container(clutter)
    want["model"] = to_container(_load("interact_nav", ["+model=gru"]).model)
    assert to_container(gru) == want and gru.model.memory == "gru"
    assert _load("clutter/interact_nav", ["+collector=ray"]).collector.backend == "ray"
    assert _load("clutter/interact_nav", ["reward=voxel"]).reward == _load("interact_nav", ["reward=voxel"]).reward
    with pytest.raises(ConfigError, match="no config 'model/nope'"):
        _load("clutter/interact_nav", ["+model=nope"])


def test_a_resume_takes_the_group_overrides_of_the_command_that_started_the_run(tmp_path):
    """The chain resumes a run with the command that started it (``+model=gru`` included): Hydra
    cannot append a group to a saved config.yaml (no defaults list; 'An item is already at model'),
    so the group arrives as the keys it sets, and the run's config comes back unchanged."""
    from omegaconf import OmegaConf

    from imap.conf_compose import group_overrides_as_keys
    from imap.rl.rundir import resume_config

    line = ["seed=0", "+model=gru", "name=gru_run", f"run_dir={tmp_path}"]
    started = load_config(CONF / "clutter" / "interact_nav.yaml", line)
    run = tmp_path / "gru_run__0__x"
    run.mkdir()
    OmegaConf.save(started, run / "config.yaml")
    keyed = group_overrides_as_keys(CONF / "clutter" / "interact_nav.yaml", line + ["train.frames=5000"])
    assert keyed[0] == "model.memory='gru'" and "+model=gru" not in keyed
    resumed = resume_config(run, keyed, schema=CONF / "base.yaml")
    want = to_container(started) | {"resume": str(run)}
    want["train"] = {**want["train"], "frames": 5000}
    assert to_container(resumed) == want
    # a group that changes the run is a change like any key (resumes.jsonl records it)
    nav = resume_config(run, group_overrides_as_keys(CONF / "interact_nav.yaml", ["reward=voxel"]),
                        schema=CONF / "base.yaml")
    assert nav.reward.voxel_gain == 0.001 and nav.model.memory == "gru"
