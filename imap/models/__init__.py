"""Policy and value networks."""

from imap.models.policy import NatureCNN, PolicyModules, make_policy

__all__ = ["NatureCNN", "PolicyModules", "make_policy"]
