"""Policies and runs from before the interaction-setting options keep the world they learned in."""

from __future__ import annotations

from imap.sim.world import LEGACY_OPTIONS, WorldConfig


def test_shipped_checkpoints_predating_the_options_act_in_the_old_world():
    """Every shipped policy acts with the options it was trained with: those its config predates
    take their old values, those it has keep theirs."""
    from imap.eval.policies import resolve_policy
    from imap.rl.checkpoint import load_checkpoint, load_policy, shipped_checkpoints

    legacy_seen = 0
    for name, path in shipped_checkpoints().items():
        saved = dict(load_checkpoint(path, policy=True)["config"]["env"])
        want = {k: saved.get(k, v) for k, v in LEGACY_OPTIONS.items()}
        legacy_seen += any(k not in saved for k in LEGACY_OPTIONS)
        spec = resolve_policy(name)
        assert {k: spec.env[k] for k in LEGACY_OPTIONS} == want, name
        _, cfg = load_policy(name)
        assert {k: cfg.env[k] for k in LEGACY_OPTIONS} == want, name
    assert legacy_seen  # (the 2026-12-13 policies: trained before all of the options)
    # while a new config takes the paper's setting
    new = WorldConfig()
    assert (new.enclosed_fraction, new.affordance_in_reach, new.reward_puts, new.affordance_novel) == (
        0.0, False, True, False)


def test_resuming_a_run_that_predates_the_options_keeps_them_as_they_were(tmp_path):
    """A run dir saved by imap before 2026-12-15 (no interaction-setting keys, the mapper's options
    flat in ``mapping``) resumes under today's schema with the meaning it had."""
    from pathlib import Path

    import yaml

    from imap.config import load_config, to_container
    from imap.rl.migrate import migrate
    from imap.rl.trainer import resume_config

    conf = Path(__file__).resolve().parent.parent / "conf"
    old = to_container(load_config(conf / "interact_nav.yaml"))
    for k in LEGACY_OPTIONS:
        del old["env"][k]
    old["mapping"] = {"enabled": False, "completeness_every": 0, **old["mapping"].pop("mapper")}
    assert migrate(old)["env"] | LEGACY_OPTIONS == migrate(old)["env"]
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(yaml.safe_dump(old))
    cfg = resume_config(run, ["train.frames=2000000"], schema=conf / "base.yaml")
    assert {k: cfg.env[k] for k in LEGACY_OPTIONS} == LEGACY_OPTIONS
    assert cfg.mapping.mapper.object_voxel_size == old["mapping"]["object_voxel_size"]
    assert cfg.train.frames == 2000000 and str(cfg.resume) == str(run)
    # resumes.jsonl names what the resume changed, not the keys added since (at their old values)
    import json

    from imap.rl.rundir import RunPaths, _record_resume

    _record_resume(RunPaths(run), old, cfg, 100, run / "checkpoints" / "latest.pt")
    changed = json.loads((run / "resumes.jsonl").read_text().splitlines()[-1])["changed"]
    assert set(changed) == {"train.frames"}, changed
    # a run of today's configs is unchanged by the migration
    new = to_container(load_config(conf / "interact_nav.yaml"))
    assert migrate(new) == new
