"""The actor-critic: a Nature-DQN style CNN trunk shared by an actor and a critic head.

``model.arch: imap`` (the default, every shipped policy): Conv(C→32, k8, s4)+ReLU, Conv(32→64, k4,
s2)+ReLU, Conv(64→32, k3, s1)+ReLU, flatten (1152 at 80x80), Linear→512+ReLU; actor head
512→512 (ReLU)→actions, critic head 512→512 (ReLU)→1; PyTorch's default initialisation. This is
*not* the original's network: ``model.arch: original`` is (cmakcay/interaction-mapping
``models/CustomCNN.py``: no ReLU after the third conv, then Linear→512+ReLU; ``trainer.py``: SB3's
``CnnPolicy`` with ``net_arch=[512, dict(vf=[512], pi=[512])]``, i.e. a shared Linear 512 + Tanh,
heads 512 + Tanh, SB3's orthogonal initialisation; see :data:`ARCHS`).

The trunk writes ``"hidden"``; the actor and critic heads read it, so a PPO minibatch runs the trunk
once (the actor computes it with gradients, the critic head reuses it). ``"hidden"`` must therefore
never be stored in the replay data (:func:`imap.rl.trainer.train` excludes it), or the critic would
train on a stale, gradient-free tensor.

With ``model.memory: gru`` a TorchRL ``GRUModule`` sits between the CNN and the heads: the CNN writes
``"embedding"``, the GRU reads it with ``"recurrent_state"`` and ``"is_init"`` and writes ``"hidden"``
and ``("next", "recurrent_state")``. Step by step (collection, evaluation) the state comes from the
env (a ``TensorDictPrimer``, :func:`imap.transforms.memory_primer`, zeros at reset) and ``is_init``
zeroes it at each episode start; under ``torchrl.modules.set_recurrent_mode(True)`` (the PPO update)
the GRU runs over the last batch dim as time, starting from the state stored at the sequence's
first step and restarting from zeros wherever ``is_init`` is set inside it, so no state crosses an
episode boundary.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import GRUModule, MaskedCategorical, ProbabilisticActor
from torch.distributions import Categorical

from imap import keys
from imap.keys import EMBEDDING, HIDDEN, IS_INIT, LOGITS, RECURRENT_STATE, STATE_VALUE


class NatureCNN(nn.Module):
    """Conv trunk + one Linear layer; input float (..., C, H, W) in [0, 1], output (..., hidden).

    Examples:
        >>> net = NatureCNN(5, (80, 80))
        >>> net(torch.zeros(2, 5, 80, 80)).shape
        torch.Size([2, 512])
    """

    def __init__(self, in_channels: int, image_hw: tuple[int, int], channels=(32, 64, 32), kernels=(8, 4, 3),
                 strides=(4, 2, 1), hidden: int = 512, last_relu: bool = True):
        super().__init__()
        if not (len(channels) == len(kernels) == len(strides)) or not channels:
            raise ValueError(f"model.channels/kernels/strides must be non-empty lists of equal length, got "
                             f"{list(channels)}, {list(kernels)}, {list(strides)}")
        layers, c = [], in_channels
        for i, (out, k, s) in enumerate(zip(channels, kernels, strides)):
            layers.append(nn.Conv2d(c, out, k, s))
            if last_relu or i < len(channels) - 1:  # the original's CustomCNN has none after its last conv
                layers.append(nn.ReLU())
            c = out
        self.conv = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            n_flat = self.conv(torch.zeros(1, in_channels, *image_hw)).shape[-1]
        if n_flat == 0:
            raise ValueError(f"the conv stack leaves nothing of a {image_hw} image; use smaller kernels/strides")
        self.fc = nn.Sequential(nn.Linear(n_flat, hidden), nn.ReLU())
        self.n_flat = n_flat

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch = x.shape[:-3]
        x = x.reshape(-1, *x.shape[-3:]).contiguous(memory_format=torch.channels_last)
        return self.fc(self.conv(x)).reshape(*batch, -1)


class PixelTrunk(nn.Module):
    """The trunk fed straight from the env's uint8 ``rgb`` and ``affordance``: it builds the
    observation of :class:`~imap.transforms.AffordanceObservation` itself (``rgb / 255`` then the
    0/1 masks, channel order rgb, masks; tested equal), so rollouts store 4x fewer bytes than the
    float observation. The image is assembled channels-last in uint8 and converted to float in one
    pass, which is the layout the conv stack wants."""

    def __init__(self, cnn: NatureCNN):
        super().__init__()
        self.cnn = cnn

    def forward(self, rgb: torch.Tensor, affordance: torch.Tensor) -> torch.Tensor:
        if rgb.shape[-3] != 3 or affordance.shape[:-3] != rgb.shape[:-3] or affordance.shape[-2:] != rgb.shape[-2:]:
            raise ValueError(f"rgb must be (..., 3, H, W) and affordance (..., A, H, W) of the same H, W; got "
                             f"{tuple(rgb.shape)} and {tuple(affordance.shape)}")
        hwc = torch.cat([rgb.movedim(-3, -1), affordance.to(rgb.dtype).movedim(-3, -1)], dim=-1)
        scale = torch.ones(hwc.shape[-1], dtype=torch.float32)
        scale[:3] = 1.0 / 255.0
        x = (hwc.to(torch.float32) * scale).movedim(-1, -3)  # (..., C, H, W) with channels-last strides
        return self.cnn(x)


def _head(hidden: int, width: int, out: int, act: type[nn.Module] = nn.ReLU) -> nn.Module:
    return nn.Sequential(nn.Linear(hidden, width), act(), nn.Linear(width, out))


class SharedLayer(nn.Module):
    """A trunk followed by one shared Linear + Tanh (the original's SB3 ``net_arch=[512, ...]``)."""

    def __init__(self, trunk: nn.Module, n_in: int, n_out: int):
        super().__init__()
        self.trunk = trunk
        self.shared = nn.Sequential(nn.Linear(n_in, n_out), nn.Tanh())

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.shared(self.trunk(*inputs))


def _orthogonal_(module: nn.Module, gain: float) -> None:
    """SB3's ``ActorCriticPolicy.init_weights``: orthogonal weights of every Linear/Conv2d, zero biases."""
    for m in module.modules():
        if isinstance(m, (nn.Linear, nn.Conv2d)):
            nn.init.orthogonal_(m.weight, gain=gain)
            if m.bias is not None:
                m.bias.data.fill_(0.0)


ARCHS = ("imap", "original")
"""``model.arch``: ``imap`` (ReLU after every conv, ReLU heads, PyTorch's default initialisation) or
``original``: cmakcay/interaction-mapping's network — ``models/CustomCNN.py`` (no ReLU after the
third conv, Linear→512 + ReLU) under SB3's ``CnnPolicy`` with ``net_arch=[512, dict(vf=[512],
pi=[512])]`` (``trainer.py``): a shared Linear 512 + Tanh, then 512 + Tanh heads, SB3's
orthogonal initialisation (gain √2 for the extractor and the MLP, 0.01 for the action layer, 1
for the value layer; zero biases)."""


@dataclass
class PolicyModules:
    """The TensorDict modules built by :func:`make_policy`.

    Attributes:
        policy: the stochastic actor (trunk + actor head + distribution): writes ``action`` and
            ``action_log_prob``.
        value_head: the critic head alone (reads ``hidden``), for the PPO loss.
        value: trunk + critic head, for advantage estimation.
        trunk, actor_head: the parts.
        collect_policy: ``policy`` that also writes ``state_value`` from the same trunk pass, for
            collection: advantage estimation then needs no second pass over the observations.
        target_policy: the unmasked actor (``Categorical`` over ``logits``) on the same trunk and
            head: ``policy`` itself without ``masked_actions``; with it, the target policy that
            masked PPO with a V-trace correction trains (see :mod:`imap.rl.vtrace`).
    """

    policy: ProbabilisticActor
    value_head: TensorDictModule
    value: TensorDictSequential
    trunk: TensorDictModule
    actor_head: TensorDictModule
    collect_policy: ProbabilisticActor | None = None
    target_policy: ProbabilisticActor | None = None

    @property
    def recurrent(self) -> bool:
        """The trunk ends in a GRU (``model.memory: gru``): it reads and writes ``recurrent_state``."""
        return any(isinstance(m, GRUModule) for m in self.trunk.modules())

    @property
    def memory_size(self) -> int | None:
        """Units of the GRU's state (``None`` without memory)."""
        gru = next((m for m in self.trunk.modules() if isinstance(m, GRUModule)), None)
        return None if gru is None else int(gru.gru.hidden_size)

    def parameters(self):
        """Every trainable parameter once."""
        mods = nn.ModuleList([self.trunk, self.actor_head, self.value_head])
        # (PixelTrunk's AffordanceObservation has no parameters)
        return mods.parameters()

    def to(self, device) -> "PolicyModules":
        """Move every module to ``device`` (the composed policies share them) in place."""
        for m in (self.trunk, self.actor_head, self.value_head):
            m.to(device)
        return self

    @torch.no_grad()
    def copy_weights_from(self, other: "PolicyModules") -> None:
        """Copy ``other``'s parameters and buffers into these modules (any devices), in place: the
        learner's weights into the collectors' CPU copy after each update."""
        for name in ("trunk", "actor_head", "value_head"):
            dst, src = getattr(self, name), getattr(other, name)
            for a, b in zip(list(dst.parameters()) + list(dst.buffers()), list(src.parameters()) + list(src.buffers())):
                a.copy_(b)

    def state_dict(self) -> dict:
        return {"trunk": self.trunk.state_dict(), "actor_head": self.actor_head.state_dict(),
                "value_head": self.value_head.state_dict()}

    def load_state_dict(self, sd: dict) -> None:
        self.trunk.load_state_dict(sd["trunk"])
        self.actor_head.load_state_dict(sd["actor_head"])
        self.value_head.load_state_dict(sd["value_head"])


def make_policy(in_channels: int, image_hw: tuple[int, int], n_actions: int, model_cfg: dict | None = None,
                obs_key: str | None = keys.OBSERVATION) -> PolicyModules:
    """Build the actor-critic from the ``model`` config section.

    ``obs_key`` names the float observation the trunk reads (from
    :class:`~imap.transforms.AffordanceObservation`); ``None`` makes the trunk read ``rgb`` and
    ``affordance`` directly (:class:`PixelTrunk`), which the trainer uses for speed.
    """
    cfg = {"channels": (32, 64, 32), "kernels": (8, 4, 3), "strides": (4, 2, 1), "hidden": 512, "head_hidden": 512,
           "masked_actions": False, "memory": "none", "memory_size": 256, "arch": "imap", **(model_cfg or {})}
    if cfg["memory"] not in ("none", "gru"):
        raise ValueError(f"model.memory must be none or gru, got {cfg['memory']!r}")
    if cfg["arch"] not in ARCHS:
        raise ValueError(f"model.arch must be one of {', '.join(ARCHS)}, got {cfg['arch']!r}")
    original = cfg["arch"] == "original"
    cnn = NatureCNN(in_channels, image_hw, cfg["channels"], cfg["kernels"], cfg["strides"], cfg["hidden"],
                    last_relu=not original)
    recurrent = cfg["memory"] == "gru"
    cnn_out = EMBEDDING if recurrent else HIDDEN
    net = PixelTrunk(cnn) if obs_key is None else cnn
    features = cfg["hidden"]
    if original:  # SB3's shared layer of net_arch=[512, dict(...)]: its width is the heads'
        net, features = SharedLayer(net, features, cfg["head_hidden"]), cfg["head_hidden"]
    in_keys = [keys.RGB, keys.AFFORDANCE] if obs_key is None else [obs_key]
    trunk = TensorDictModule(net, in_keys=in_keys, out_keys=[cnn_out])
    if recurrent:
        gru = GRUModule(input_size=features, hidden_size=int(cfg["memory_size"]),
                        in_keys=[EMBEDDING, RECURRENT_STATE, IS_INIT], out_keys=[HIDDEN, ("next", RECURRENT_STATE)])
        features = int(cfg["memory_size"])
        trunk = TensorDictSequential(trunk, gru)
    act = nn.Tanh if original else nn.ReLU
    actor_net, value_net = _head(features, cfg["head_hidden"], n_actions, act), _head(features, cfg["head_hidden"], 1, act)
    if original:
        _orthogonal_(net, 2 ** 0.5)
        for head, gain in ((actor_net, 0.01), (value_net, 1.0)):
            _orthogonal_(head[0], 2 ** 0.5)
            _orthogonal_(head[2], gain)
    actor_head = TensorDictModule(actor_net, in_keys=[HIDDEN], out_keys=[LOGITS])
    value_head = TensorDictModule(value_net, in_keys=[HIDDEN], out_keys=[STATE_VALUE])
    if cfg["masked_actions"]:
        dist_keys, dist_cls = {"logits": LOGITS, "mask": keys.ACTION_MASK}, MaskedCategorical
    else:
        dist_keys, dist_cls = [LOGITS], Categorical
    policy = ProbabilisticActor(TensorDictSequential(trunk, actor_head), in_keys=dist_keys, out_keys=[keys.ACTION],
                                distribution_class=dist_cls, return_log_prob=True)
    collect = ProbabilisticActor(TensorDictSequential(trunk, actor_head, value_head), in_keys=dist_keys,
                                 out_keys=[keys.ACTION], distribution_class=dist_cls, return_log_prob=True)
    target = policy
    if cfg["masked_actions"]:
        target = ProbabilisticActor(TensorDictSequential(trunk, actor_head), in_keys=[LOGITS], out_keys=[keys.ACTION],
                                    distribution_class=Categorical, return_log_prob=True)
    return PolicyModules(policy, value_head, TensorDictSequential(trunk, value_head), trunk, actor_head, collect,
                         target)
