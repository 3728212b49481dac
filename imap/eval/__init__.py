"""Evaluation of exploration policies: the protocols behind ``imap-eval`` (coverage, voxels, occlusion),
the baselines they compare (random, scripted frontier explorer) and trained checkpoints.

The names below are imported on first use (PEP 562), so that ``imap.eval.defaults`` — what
``imap-eval`` checks its arguments against — loads without torch or SAPIEN, and a bad argument is
refused in about a second.
"""

from imap import lazy_getattr

_WHERE = {
    **dict.fromkeys(["BUILTINS", "CheckpointPolicy", "EvalPolicy", "FrontierPolicy", "PolicySpec", "RandomPolicy",
                     "build_policy", "resolve_policies", "resolve_policy", "shipped_checkpoints"], "imap.eval.policies"),
    **dict.fromkeys(["DEFAULTS", "PROTOCOLS"], "imap.eval.defaults"),
    **dict.fromkeys(["EvalSettings", "run_protocol"], "imap.eval.protocols"),
    **dict.fromkeys(["Job", "run_job"], "imap.eval.runner"),
}

__all__ = sorted(_WHERE)


__getattr__ = lazy_getattr(__name__, _WHERE)
