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
    from imap.rl.trainer import _legacy_env_overrides

    old = tmp_path / "config.yaml"
    old.write_text("name: x\nenv:\n  reach: 1.5\n")
    assert _legacy_env_overrides(old) == ["env.enclosed_fraction=null", "env.affordance_in_reach=true",
                                          "env.reward_puts=false"]
    new = tmp_path / "new.yaml"
    new.write_text("name: x\nenv:\n  enclosed_fraction: 0.0\n  affordance_in_reach: false\n  reward_puts: true\n")
    assert _legacy_env_overrides(new) == []
