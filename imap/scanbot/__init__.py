"""ScanBot-style hierarchical autoscanning (Cao et al., SIGGRAPH 2023) on imap's kitchens.

:class:`AutoscanPolicy` is Algorithm 1 as an ``imap-eval`` policy (``--policies autoscan``): a global
ROI choice on the 2-D quality map, D* Lite path following, a local next-best-view loop over the
unscanned objects of the ROI. See ``docs/scanbot.md``.
"""

from imap.scanbot.autoscan import AutoscanConfig, AutoscanPolicy, Viewpoint, candidate_viewpoints, select_viewpoint

__all__ = ["AutoscanConfig", "AutoscanPolicy", "Viewpoint", "candidate_viewpoints", "select_viewpoint"]
