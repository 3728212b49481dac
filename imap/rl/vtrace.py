"""V-trace (Espeholt et al. 2018, IMPALA) for masked PPO: pure functions on tensors.

With ``model.masked_actions`` the actions are sampled from the masked distribution
``π_mask(a|s) = π(a|s) / Z(s)`` over the feasible actions (``Z(s)`` = the mass the unmasked policy
``π`` puts on them), while ``loss.mask_correction: vtrace`` trains the unmasked ``π``. V-trace
corrects the value targets and advantages for that mismatch with the truncated importance weights
``ρ_t = min(ρ̄, π/π_mask)`` and ``c_t = min(c̄, π/π_mask)``. See ``docs/masked_ppo.md``.

Shapes follow TorchRL's value functionals with ``time_dim=-2``: every tensor is ``(*B, T, 1)``,
any leading batch dimensions (envs), time on dim -2; the recursion loops over ``T``, vectorised
over ``*B``.
"""

from __future__ import annotations

import torch


def vtrace_targets(values: torch.Tensor, next_values: torch.Tensor, rewards: torch.Tensor, dones: torch.Tensor,
                   log_rho: torch.Tensor, gamma: float, lmbda: float, rho_bar: float = 1.0, c_bar: float = 1.0,
                   terminated: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """V-trace targets ``v_t`` and the advantages ``v_t - V(s_t)``.

    ``v_t - V(s_t) = ρ_t δ_t + γ λ c_t (1 - done_t) (v_{t+1} - V(s_{t+1}))``, i.e.
    ``v_t = V(s_t) + Σ_l (γλ)^l (Π_{i<l} c_{t+i}) ρ_{t+l} δ_{t+l}`` within an episode, with
    ``δ_t = r_t + γ V(s_{t+1}) (1 - terminated_t) - V(s_t)``. After the last step ``T - 1``
    ``v_T - V(s_T)`` is taken as 0 (bootstrap from ``next_values``).

    ``done`` ends the trace; ``terminated`` (default: ``dones``) stops the bootstrap. They differ for
    a time limit (``truncated``): the episode ends but the value of its last observation is still
    the best estimate of what would have followed, exactly as in TorchRL's GAE. With
    ``log_rho = 0`` and ``rho_bar, c_bar >= 1`` this is GAE: ``vs`` are the λ-returns.

    Args:
        values: ``V(s_t)``, ``(*B, T, 1)``.
        next_values: ``V(s_{t+1})`` of the observation that followed step t (the episode's final
            observation where it ended), ``(*B, T, 1)``.
        rewards: ``r_t``, ``(*B, T, 1)``.
        dones: ``done_t`` (bool or 0/1), ``(*B, T, 1)``.
        log_rho: ``log π(a_t|s_t) - log π_mask(a_t|s_t)`` (target over behaviour), ``(*B, T, 1)``.
        gamma, lmbda: discount and trace parameter.
        rho_bar, c_bar: truncation of ``ρ`` (the fixed point, i.e. which policy's value is
            estimated) and of ``c`` (the trace length, i.e. the variance).
        terminated: ``terminated_t``, ``(*B, T, 1)``; ``None`` uses ``dones``.

    Returns:
        ``(vs, advantages)``, both ``(*B, T, 1)``: the critic's targets and ``vs - values``.

    Examples:
        >>> v = torch.zeros(1, 2, 1); r = torch.ones(1, 2, 1); d = torch.zeros(1, 2, 1, dtype=torch.bool)
        >>> vs, adv = vtrace_targets(v, v, r, d, torch.zeros(1, 2, 1), gamma=0.5, lmbda=1.0)
        >>> vs.flatten().tolist()
        [1.5, 1.0]
    """
    if not (values.shape == next_values.shape == rewards.shape == dones.shape == log_rho.shape) or values.ndim < 2:
        raise ValueError(f"values, next_values, rewards, dones and log_rho must all be (*B, T, 1); got "
                         f"{[tuple(x.shape) for x in (values, next_values, rewards, dones, log_rho)]}")
    if rho_bar <= 0 or c_bar <= 0:
        raise ValueError(f"rho_bar and c_bar must be positive, got {rho_bar} and {c_bar}")
    terminated = dones if terminated is None else terminated
    ratio = log_rho.exp()
    rho = ratio.clamp(max=rho_bar)
    # the trace weight of step t: γ λ c_t, zero where the episode ended at t
    trace = gamma * lmbda * ratio.clamp(max=c_bar) * (~dones.bool()).to(values.dtype)
    delta = rho * (rewards + gamma * (~terminated.bool()).to(values.dtype) * next_values - values)
    adv = torch.empty_like(values)
    acc = torch.zeros_like(values[..., -1, :])
    for t in range(values.shape[-2] - 1, -1, -1):
        acc = delta[..., t, :] + trace[..., t, :] * acc
        adv[..., t, :] = acc
    return values + adv, adv


def log_importance_ratio(logits: torch.Tensor, action: torch.Tensor, behaviour_log_prob: torch.Tensor) -> torch.Tensor:
    """``log π(a|s) - log μ(a|s)`` for the unmasked categorical ``π = softmax(logits)``.

    Args:
        logits: ``(*N, n_actions)``, the unmasked logits of the policy that collected the data.
        action: ``(*N,)`` integer actions.
        behaviour_log_prob: ``(*N,)``, ``log μ(a|s)`` of the behaviour (masked) policy.

    Returns:
        ``(*N,)``. For a masked behaviour ``μ = π_mask`` and a feasible action it is ``log Z(s) <= 0``.
    """
    log_pi = torch.log_softmax(logits, dim=-1).gather(-1, action.long().unsqueeze(-1)).squeeze(-1)
    return log_pi - behaviour_log_prob


def feasible_mass(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``Z(s) = Σ_{a feasible} π(a|s)``, the probability the unmasked policy gives the actions that
    ``mask`` (``(*N, n_actions)`` bool) allows; ``(*N,)``."""
    masked = logits.masked_fill(~mask.bool(), float("-inf"))
    return (masked.logsumexp(-1) - logits.logsumexp(-1)).exp()
