"""Advantage estimation over a collected batch ``(B, T)``: GAE, or V-trace for masked sampling.

Same result as TorchRL's ``GAE`` module (``tests/test_train.py``), with fewer value passes: the
values of the observations come from the collection (``collect_policy`` writes ``state_value`` with
the same weights) when present; the value of ``next`` observation t is the value of observation
t + 1 unless the episode ended at t, so only the last step and episode ends need a pass over their
``next`` observation (a recurrent value net runs there one step from the stored next state).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives.value.functional import generalized_advantage_estimate

from imap import keys
from imap.keys import LOGITS, STATE_VALUE
from imap.rl.vtrace import log_importance_ratio, vtrace_targets


@torch.no_grad()
def estimate_advantages(batch: TensorDict, value: TensorDictModuleBase, *, gamma: float, lmbda: float,
                        correction: str = "none", sample_log_prob: str = "action_log_prob",
                        rho_bar: float = 1.0, c_bar: float = 1.0) -> None:
    """Write ``advantage``, ``value_target`` and ``state_value`` into ``batch`` (B, T).

    ``correction="vtrace"`` (``loss.mask_correction``): V-trace targets and advantages of the
    unmasked policy from the collected ``logits`` and the behaviour log-probabilities under
    ``sample_log_prob`` (:mod:`imap.rl.vtrace`); otherwise GAE.
    """
    B, T = batch.shape
    if STATE_VALUE in batch.keys():
        v = batch.get(STATE_VALUE)
    else:
        v = value(batch.select(*value.in_keys).reshape(-1))[STATE_VALUE].reshape(B, T, 1)
    nxt = batch.get("next")
    done = nxt.get(keys.DONE)
    terminated = nxt.get(keys.TERMINATED)
    v_next = torch.empty_like(v)
    v_next[:, :-1] = v[:, 1:]
    need = done.squeeze(-1).clone()
    need[:, -1] = True
    if need.any():
        sub = nxt[need].select(*value.in_keys)
        v_next[need] = value(sub)[STATE_VALUE]
    if correction == "vtrace":
        if LOGITS not in batch.keys():
            raise KeyError(f"loss.mask_correction=vtrace needs the collected {LOGITS!r} (written by collect_policy)")
        log_rho = log_importance_ratio(batch.get(LOGITS), batch.get(keys.ACTION),
                                       batch.get(sample_log_prob)).unsqueeze(-1)
        target, adv = vtrace_targets(v, v_next, nxt.get(keys.REWARD), done, log_rho, gamma, lmbda,
                                     rho_bar, c_bar, terminated=terminated)
    else:
        adv, target = generalized_advantage_estimate(gamma, lmbda, v, v_next, nxt.get(keys.REWARD), done,
                                                     terminated, time_dim=-2)
    batch.set(keys.ADVANTAGE, adv)
    batch.set(keys.VALUE_TARGET, target)
    batch.set(STATE_VALUE, v)
