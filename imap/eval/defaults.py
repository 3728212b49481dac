"""The protocols of ``imap-eval`` and their default budgets (light: no torch, no SAPIEN)."""

PROTOCOLS = ("coverage", "voxels", "occlusion", "ceiling")

#: defaults per protocol: the paper's budgets
DEFAULTS = {
    "coverage": {"scenes": "eval", "episodes": 10, "steps": 1024},
    "voxels": {"scenes": "eval", "episodes": 2, "steps": 400, "completeness_every": 20},
    "occlusion": {"scenes": "occlusion_shelf", "episodes": 5, "steps": 400, "completeness_every": 10},
    "ceiling": {"scenes": "eval", "episodes": 5, "steps": 1},  # no steps: the initial world of each episode
}

#: the voxels protocol's settings for a claim (docs/evaluation.md): 1024-step episodes, 5 per scene
CLAIM_SETTINGS = {"episodes": 5, "steps": 1024}
