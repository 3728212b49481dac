"""Evaluation of exploration policies: the protocols behind ``imap-eval`` (coverage, voxels, occlusion),
the baselines they compare (random, scripted frontier explorer) and trained checkpoints."""

from imap.eval.policies import (BUILTINS, CheckpointPolicy, EvalPolicy, FrontierPolicy, PolicySpec, RandomPolicy,
                                build_policy, resolve_policies, resolve_policy, shipped_checkpoints)
from imap.eval.protocols import DEFAULTS, PROTOCOLS, EvalSettings, run_protocol
from imap.eval.runner import Job, run_job

__all__ = ["BUILTINS", "CheckpointPolicy", "DEFAULTS", "EvalPolicy", "EvalSettings", "FrontierPolicy", "Job",
           "PROTOCOLS", "PolicySpec", "RandomPolicy", "build_policy", "resolve_policies", "resolve_policy",
           "run_job", "run_protocol", "shipped_checkpoints"]
