"""Gymnasium registration of ``imap/Kitchen-v0`` (``gymnasium.make`` and ``gymnasium.make_vec``).

Importing this module (``import imap.envs.gym``) registers the id. The entry points are strings, so the
envs themselves (:mod:`imap.gym`, which builds through :mod:`imap.factory`, a higher layer) are
imported only when one is made.
"""

from __future__ import annotations

import gymnasium

GYM_ID = "imap/Kitchen-v0"


def _register() -> None:
    if GYM_ID not in gymnasium.registry:
        gymnasium.register(GYM_ID, entry_point="imap.gym:_make", vector_entry_point="imap.gym:KitchenVectorEnv")


_register()
