"""Policies and runs from before the interaction-setting options keep the world they learned in."""

from __future__ import annotations

from imap.sim.world import LEGACY_OPTIONS, WorldConfig


def test_shipped_checkpoints_predating_the_options_act_in_the_old_world():
    from imap.eval.policies import resolve_policy
    from imap.rl.checkpoint import load_policy

    # the shipped interact_nav was trained before reward_puts / enclosed_fraction / affordance_in_reach
    spec = resolve_policy("interact_nav")
    assert {k: spec.env[k] for k in LEGACY_OPTIONS} == LEGACY_OPTIONS
    _, cfg = load_policy("interact_nav")
    assert {k: cfg.env[k] for k in LEGACY_OPTIONS} == LEGACY_OPTIONS
    # while a new config takes the paper's setting
    new = WorldConfig()
    assert (new.enclosed_fraction, new.affordance_in_reach, new.reward_puts) == (0.0, False, True)


def test_resuming_a_run_that_predates_the_options_keeps_them_as_they_were(tmp_path):
    """A run dir saved by imap before 2026-12-15 (no interaction-setting keys, the mapper's options
    flat in ``mapping``) resumes under today's schema with the meaning it had."""
    from pathlib import Path

    import yaml

    from imap.config import load_config, to_container
    from imap.rl.trainer import migrate_config, resume_config

    conf = Path(__file__).resolve().parent.parent / "conf"
    old = to_container(load_config(conf / "interact_nav.yaml"))
    for k in LEGACY_OPTIONS:
        del old["env"][k]
    old["mapping"] = {"enabled": False, "completeness_every": 0, **old["mapping"].pop("mapper")}
    assert migrate_config(old)["env"] | LEGACY_OPTIONS == migrate_config(old)["env"]
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(yaml.safe_dump(old))
    cfg = resume_config(run, ["train.frames=2000000"], schema=conf / "base.yaml")
    assert {k: cfg.env[k] for k in LEGACY_OPTIONS} == LEGACY_OPTIONS
    assert cfg.mapping.mapper.object_voxel_size == old["mapping"]["object_voxel_size"]
    assert cfg.train.frames == 2000000 and str(cfg.resume) == str(run)
    # a run of today's configs is unchanged by the migration
    new = to_container(load_config(conf / "interact_nav.yaml"))
    assert migrate_config(new) == new
