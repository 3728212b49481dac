"""The PPO update shared by imap's trainers: epochs of shuffled minibatches through a TorchRL loss.

:class:`imap.rl.trainer.Trainer` (the exploration policy) and :mod:`imap.scanbot.train_global`
(ScanBot's ROI policy) both call :func:`ppo_update` on a flat batch that already holds the
advantages and value targets, so the two cannot drift apart in how a minibatch is drawn, how the
loss terms are summed or how gradients are clipped.
"""

from __future__ import annotations

from typing import Iterable

import torch
from tensordict import TensorDictBase
from torchrl.modules import set_recurrent_mode

#: Entries of a TorchRL PPO loss output that are averaged into the update's log (when present).
LOSS_LOGS = ("loss_objective", "loss_critic", "loss_entropy", "entropy", "kl_approx", "clip_fraction",
             "explained_variance")


def ppo_update(loss: torch.nn.Module, optim: torch.optim.Optimizer, params: Iterable[torch.nn.Parameter],
               data: TensorDictBase, *, epochs: int, minibatch: int, max_grad_norm: float,
               generator: torch.Generator) -> dict[str, float]:
    """``epochs`` passes over ``data`` in shuffled minibatches of ``minibatch`` steps.

    ``data`` is flat (one batch dim: steps) or sequences (two: ``(S, L)``, ``L`` consecutive steps
    of one env); sequences are drawn whole, ``minibatch / L`` at a time, and the loss runs under
    ``set_recurrent_mode(True)`` so a recurrent module reads the time dim (flat data: ``False``).

    Each minibatch: ``loss_objective + loss_critic + loss_entropy`` of ``loss`` (e.g.
    ``ClipPPOLoss``), backward, gradient norm of ``params`` clipped to ``max_grad_norm``, one
    ``optim`` step. The permutation comes from ``generator`` (no global RNG); the last ``n mod
    minibatch`` samples of a permutation are left out of that epoch, so every step sees a full
    minibatch.

    Returns:
        The mean over minibatches of each entry of :data:`LOSS_LOGS` the loss writes.

    Raises:
        ValueError: when ``data`` is smaller than one minibatch.
    """
    params = list(params)
    n, mb = data.shape[0], int(minibatch)
    if data.batch_dims == 2:  # sequences (S, L): minibatches of whole sequences, the RNNs in recurrent mode
        length = data.shape[1]
        if mb % length:
            raise ValueError(f"the minibatch ({mb} steps) must be a multiple of the sequence length ({length})")
        mb //= length
        recurrent = True
    elif data.batch_dims == 1:
        recurrent = False
    else:
        raise ValueError(f"ppo_update needs a flat batch (one batch dim) or sequences (two), got batch size "
                         f"{tuple(data.batch_size)}")
    if not 1 <= mb <= n:
        raise ValueError(f"the minibatch ({mb}) must be between 1 and the batch size ({n})")
    logs: dict[str, list[torch.Tensor]] = {}  # kept on the data's device: no host sync per minibatch
    for _ in range(int(epochs)):
        perm = torch.randperm(n, generator=generator).to(data.device)
        for start in range(0, n - mb + 1, mb):
            with set_recurrent_mode(recurrent):
                out = loss(data[perm[start : start + mb]])
            total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
            optim.zero_grad(set_to_none=True)
            total.backward()
            torch.nn.utils.clip_grad_norm_(params, float(max_grad_norm))
            optim.step()
            for k in LOSS_LOGS:
                if k in out.keys():
                    logs.setdefault(k, []).append(out[k].detach().mean())
    return {k: float(torch.stack(v).double().mean()) for k, v in logs.items()}
