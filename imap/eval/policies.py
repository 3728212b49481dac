"""The policies ``imap-eval`` compares: built-in baselines and trained checkpoints.

A :class:`PolicySpec` is a small picklable description (what a worker process receives); a worker
turns it into an :class:`EvalPolicy` bound to its env with :func:`build_policy`. Every policy acts on
a batch of envs with its own ``torch.Generator`` / ``numpy`` generator, so an evaluation is
reproducible from its seed and independent of the global RNGs.

Built-ins:

* ``random``: uniformly random actions over the env's whole action set (the paper's baseline).
* ``frontier``: a scripted, non-learned explorer. It walks (shortest path on the navigation grid,
  4-connected, breadth-first) to the nearest grid cell it has not visited yet — the frontier of its
  visited region — looks down at counter height, and on entering a cell next to furniture turns
  to face it (unless a neighbouring cell already looked that way); it takes an object whenever
  ``take`` can succeed (the env's ``action_mask``) on an object it has not taken before, puts the
  held object down whenever ``put`` can succeed, and opens doors/drawers whenever ``open`` can
  (with open/close enabled). It uses privileged knowledge a learned agent does not have: the
  floor plan (reachable cells), its exact grid pose and which object ``take`` would pick.
* ``frontier_look``: the same walker without take and put (it never interacts; same env, same
  action set, same episodes): ``frontier - frontier_look`` is what the greedy interaction adds.
* ``autoscan``: ScanBot's hierarchical autoscan agent (:class:`imap.scanbot.AutoscanPolicy`): an ROI
  goal on its quality map (frontier heuristic), D* Lite to it, then next-best views of the unscanned
  objects near it (five-nearest-views heuristic); it does not interact. See ``docs/scanbot.md``.

Checkpoints: a training checkpoint (``runs/<run>/checkpoints/best.pt`` or ``latest.pt``), a run
directory (its ``latest.pt``, else ``best.pt``), an exported policy file, or the name of a policy
shipped in ``imap/checkpoints/`` (``interact_nav``, ``nav``, ...). Actions are sampled from the
policy's distribution (``deterministic=True``: its argmax), masked by ``action_mask`` when the
policy was trained with masked actions.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from imap import keys
from imap.rl.checkpoint import (CHECKPOINT_DIR, checkpoint_file, load_checkpoint, load_policy, policy_config,  # noqa: F401
                                 shipped_checkpoints)  # (CHECKPOINT_DIR, shipped_checkpoints: re-exported)
from imap.policy_base import HEADINGS, EvalPolicy, GridWalkingPolicy, RandomPolicy

BUILTINS = ("random", "frontier", "frontier_look", "autoscan")


# --------------------------------------------------------------------------- specs
@dataclass(frozen=True)
class PolicySpec:
    """What to evaluate (picklable).

    Attributes:
        label: name in tables and plots.
        kind: a built-in's name (``"random"``, ``"frontier"``, ``"frontier_look"``, ``"autoscan"``) or
            ``"checkpoint"``.
        path: the checkpoint file (``kind == "checkpoint"``).
        env: the env options the policy acts in (``WorldConfig`` fields; a checkpoint's own
            training options, e.g. ``interaction: false`` for the navigation-only policy).
        deterministic: take the argmax action instead of sampling (checkpoints only).
        meta: what is known about a checkpoint (config name, frames trained).
    """

    label: str
    kind: str
    path: str | None = None
    env: dict = field(default_factory=dict)
    deterministic: bool = False
    meta: dict = field(default_factory=dict)


def _checkpoint_file(spec: str) -> Path:
    try:
        return checkpoint_file(spec)
    except FileNotFoundError as err:
        if Path(spec).exists():  # a run directory without checkpoints
            raise
        raise FileNotFoundError(f"unknown policy {spec!r}: not a built-in ({', '.join(BUILTINS)}), "
                                f"{str(err).split(': ', 1)[1]}") from None


def policy_env_options(config: dict) -> dict:
    """The env options a checkpoint was trained with, minus where and how long it runs."""
    from imap.factory import world_options

    opts = world_options(config["env"])
    for k in ("scenes", "max_steps"):
        opts.pop(k, None)
    return opts


def training_family(cfg: dict) -> str:
    """Which trained checkpoints are seeds of one config (a family, compared seed by seed in
    :func:`imap.eval.stats.compare`): the config's name without a trailing ``_s<seed>`` (runs named
    per seed, as issue 22's ``nav_clutter_s0``), and a digest of the config without its seed, name and
    where and how the run was kept (``run_dir``, ``resume``, ``device``, ``logger``, ``collector``, and
    ``train.adapt_threads``: how many threads the update used, which changes results only in their last
    bits, see docs/run_safety.md), so that two configs of one name that train differently are not one
    family."""
    import hashlib
    import json
    import re

    name, seed = str(cfg.get("name", "")), cfg.get("seed")
    base = re.sub(rf"_s{seed}$", "", name) if isinstance(seed, int) else name
    rest = {k: v for k, v in cfg.items() if k not in ("seed", "name", "run_dir", "resume", "device", "logger", "collector")}
    if isinstance(rest.get("train"), dict):
        rest["train"] = {k: v for k, v in rest["train"].items() if k != "adapt_threads"}
    digest = hashlib.sha1(json.dumps(rest, sort_keys=True, default=str).encode()).hexdigest()[:6]
    return f"{base}#{digest}"


def resolve_policy(spec: str, open_close: bool = False, deterministic: bool = False) -> PolicySpec:
    """A :class:`PolicySpec` from a command-line name (see the module docstring).

    ``open_close`` gives the built-in baselines the open/close actions; a checkpoint always acts
    with the actions it was trained with. Raises ``FileNotFoundError``/``ValueError`` with the
    accepted forms.
    """
    if spec in BUILTINS:
        return PolicySpec(spec, spec, env={"interaction": True, "open_close": bool(open_close)})
    path = _checkpoint_file(spec)
    ckpt = load_checkpoint(path, policy=True)
    cfg = policy_config(ckpt)
    label = spec if spec in shipped_checkpoints() else str(cfg.get("name", path.stem))
    meta = {"config": cfg.get("name"), "family": training_family(cfg), "frames": int(ckpt.get("frames", 0)),
            "file": str(path), **dict(ckpt.get("meta", {}))}
    return PolicySpec(label, "checkpoint", str(path), policy_env_options(cfg), deterministic, meta)


def resolve_policies(specs, open_close: bool = False, deterministic: bool = False) -> list[PolicySpec]:
    """Resolve several names; labels are made unique (``name``, ``name#2``, ...)."""
    out, seen = [], {}
    for s in specs:
        p = resolve_policy(str(s), open_close, deterministic)
        n = seen.get(p.label, 0) + 1
        seen[p.label] = n
        if n > 1:
            p = PolicySpec(f"{p.label}#{n}", p.kind, p.path, p.env, p.deterministic, p.meta)
        out.append(p)
    return out


# --------------------------------------------------------------------------- policies
class CheckpointPolicy(EvalPolicy):
    """A trained actor: trunk + actor head → logits; sampled with a local generator (or argmax).

    A recurrent policy (``model.memory: gru``) keeps its GRU state per env here, from step to step:
    zeros at :meth:`reset` and wherever the observation's ``is_init`` marks a new episode."""

    def __init__(self, env, seed: int, path: str | Path, deterministic: bool = False):
        super().__init__(env, seed)
        self.modules, cfg = load_policy(path)
        n_out = self.modules.actor_head.module[-1].out_features
        if n_out != len(self.actions):
            raise ValueError(f"{path}: the policy has {n_out} actions but the env has {len(self.actions)} "
                             f"({', '.join(self.actions)}); evaluate it with the env options it was trained with")
        self.masked = bool(cfg.model.masked_actions)
        self.deterministic = bool(deterministic)
        self.gen = torch.Generator().manual_seed(int(seed))
        self.state = None
        self.reset()

    def reset(self) -> None:
        if self.modules.recurrent:
            self.state = torch.zeros(self.n, 1, self.modules.memory_size)

    @torch.no_grad()
    def act(self, td) -> torch.Tensor:
        sub = td.select(keys.RGB, keys.AFFORDANCE).clone(False)
        if self.modules.recurrent:
            init = td.get(keys.IS_INIT) if keys.IS_INIT in td.keys() else torch.zeros(self.n, 1, dtype=torch.bool)
            sub.set(keys.RECURRENT_STATE, self.state)
            sub.set(keys.IS_INIT, init)
        out = self.modules.trunk(sub)
        if self.modules.recurrent:
            self.state = out.get(("next", keys.RECURRENT_STATE))
        logits = self.modules.actor_head(out).get(keys.LOGITS)
        if self.masked:
            logits = logits.masked_fill(~td.get(keys.ACTION_MASK), float("-inf"))
        if self.deterministic:
            return logits.argmax(-1)
        probs = torch.softmax(logits, -1)
        return torch.multinomial(probs, 1, generator=self.gen).squeeze(-1)


class _FrontierState:
    """Per-env memory of :class:`FrontierPolicy`."""

    def __init__(self, free: np.ndarray):
        self.blocked = ~free  # the floor plan, plus edges found blocked by failed moves
        self.visited = np.zeros_like(free)
        self.path: list[tuple[int, int]] = []
        self.looks: list[int] = []  # headings (0..3) still to face in the current cell
        self.looked: set = set()  # (cell, heading) views taken
        self.last_cell: tuple[int, int] | None = None
        self.failed_moves = 0


class FrontierPolicy(GridWalkingPolicy):
    """Scripted frontier exploration with greedy interaction (see the module docstring)."""

    name = "the frontier policy"
    SCAN_PITCH_DEG = 30.0  # looks down at counter height while exploring

    def __init__(self, env, seed: int, interact: bool = True):
        super().__init__(env, seed)
        self.interact = bool(interact)  # False: frontier_look, the same walker without take/put
        self.scan_pitch = int(round(self.SCAN_PITCH_DEG / self.base.cfg.look_deg))
        self.rng = np.random.default_rng(int(seed))
        self.state: list[_FrontierState] = []

    def reset(self) -> None:
        self.state = [_FrontierState(w.kitchen.grid.reachable.copy()) for w in self.base.worlds]

    def act(self, td) -> torch.Tensor:
        mask = td.get(keys.ACTION_MASK).numpy()
        held = td.get(keys.HELD_OBJECT).reshape(-1).numpy()
        out = np.empty(self.n, dtype=np.int64)
        for i, world in enumerate(self.base.worlds):
            out[i] = self._act_one(world, self.state[i], mask[i], int(held[i]))
        return torch.from_numpy(out)

    # ------------------------------------------------------------------ one env
    def _act_one(self, world, st: _FrontierState, mask: np.ndarray, held: int) -> int:
        a, grid = world.agent, world.kitchen.grid
        cell = grid.cell_of(a.x, a.y)
        if cell != st.last_cell:  # entered a cell (or a new episode): look at the furniture around it
            st.visited[cell] = True
            st.looks = [h for h, (di, dj) in enumerate(HEADINGS)
                        if self._blocked(st, cell[0] + di, cell[1] + dj) and not self._looked_near(st, cell, h)]
            st.looked.update((cell, h) for h in st.looks)
            st.last_cell = cell
        # greedy interaction first: take what it has not taken yet, put down as soon as it can
        if self.interact and "take" in self.a and mask[self.a["take"]] and not held and not world.interacted[world.targets["take"]]:
            return self.a["take"]
        if self.interact and "put" in self.a and mask[self.a["put"]] and held:
            return self.a["put"]
        if "open" in self.a and mask[self.a["open"]]:
            return self.a["open"]
        if a.pitch_steps < self.scan_pitch and mask[self.a["look_down"]]:
            return self.a["look_down"]
        if a.pitch_steps > self.scan_pitch and mask[self.a["look_up"]]:
            return self.a["look_up"]
        heading = a.yaw_steps % self.n_yaw
        while st.looks:
            target = st.looks[0] * self.quarter
            if heading == target:
                st.looks.pop(0)
                continue
            return self._turn_towards(heading, target)
        # walk to the nearest unvisited cell
        if len(st.path) < 2 or st.path[0] != cell:
            st.path = self._plan(st, cell)
        if len(st.path) < 2:  # everything reachable is visited: wander
            return int(self.rng.choice([self.a["move_ahead"], self.a["rotate_left"], self.a["rotate_right"]]))
        nxt = st.path[1]
        h = HEADINGS.index((nxt[0] - cell[0], nxt[1] - cell[1]))
        if heading != h * self.quarter:
            return self._turn_towards(heading, h * self.quarter)
        if not mask[self.a["move_ahead"]]:  # the continuous collision check disagrees with the grid
            st.blocked[nxt] = True
            st.path = []
            st.failed_moves += 1
            return self._act_one(world, st, mask, held) if st.failed_moves < 50 else self.a["rotate_left"]
        st.path.pop(0)
        return self.a["move_ahead"]

    @staticmethod
    def _looked_near(st: _FrontierState, cell: tuple[int, int], h: int) -> bool:
        """A 4-neighbour already looked the same way (walking along a counter: every other cell)."""
        return any(((cell[0] + di, cell[1] + dj), h) in st.looked for di, dj in HEADINGS)

    @staticmethod
    def _blocked(st: _FrontierState, i: int, j: int) -> bool:
        nx, ny = st.blocked.shape
        return not (0 <= i < nx and 0 <= j < ny) or bool(st.blocked[i, j])

    def _plan(self, st: _FrontierState, start: tuple[int, int]) -> list[tuple[int, int]]:
        """Breadth-first shortest path to the nearest unvisited free cell ([] if none)."""
        nx, ny = st.blocked.shape
        parent = {start: None}
        q = deque([start])
        while q:
            c = q.popleft()
            if not st.visited[c] and c != start:
                path = [c]
                while parent[path[-1]] is not None:
                    path.append(parent[path[-1]])
                return path[::-1]
            for di, dj in HEADINGS:
                n = (c[0] + di, c[1] + dj)
                if 0 <= n[0] < nx and 0 <= n[1] < ny and not st.blocked[n] and n not in parent:
                    parent[n] = c
                    q.append(n)
        return []


def build_policy(spec: PolicySpec, env, seed: int) -> EvalPolicy:
    """The :class:`EvalPolicy` for ``spec`` acting in ``env``."""
    if spec.kind == "random":
        return RandomPolicy(env, seed)
    if spec.kind in ("frontier", "frontier_look"):
        return FrontierPolicy(env, seed, interact=spec.kind == "frontier")
    if spec.kind == "autoscan":
        from imap.scanbot.autoscan import AutoscanPolicy

        return AutoscanPolicy(env, seed)
    if spec.kind == "checkpoint":
        return CheckpointPolicy(env, seed, spec.path, spec.deterministic)
    raise ValueError(f"unknown policy kind {spec.kind!r}; expected random, frontier, frontier_look, autoscan or checkpoint")
