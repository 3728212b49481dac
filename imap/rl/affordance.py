"""Affordances learned through interaction (issue 26): collect the agent's own take / put attempts,
train :class:`~imap.models.affordance.AffordanceUNet` on them, and measure it against the
simulator's channels.

    python -m imap.rl.affordance collect  --out runs/affordance/data   # an explorer's attempts, train kitchens
    python -m imap.rl.affordance train    --data runs/affordance/data --out imap/checkpoints/affordance_unet.pt
    python -m imap.rl.affordance collect  --out runs/affordance/eval --scenes eval --samples 2000
    python -m imap.rl.affordance evaluate --model imap/checkpoints/affordance_unet.pt --data runs/affordance/eval

**Labels from interaction** (the way *interaction-exploration* learns its landscape): an explorer
that sees no affordance channel walks, turns, looks and tries ``take`` (hands empty) or ``put``
(holding something) at random; the outcome of each try labels the centre cell of the image it was
tried on (the cell :class:`~imap.sim.targets.CentreCell` aims at) for that action's channel, 1 on
success and 0 on failure; every other pixel and the other channel are unlabelled and ignored by the
loss. ``--supervision gt`` trains on the simulator's channels instead (every pixel labelled), for
comparison. Both read rgb and depth only.

Collection and training show a progress bar and resume: collection writes shards of samples and
continues after the last one; training saves its state after every epoch.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch

from imap import keys
from imap.rl import pixelnet
from imap.rl.pixelnet import average_precision, best_f1_threshold, predict  # noqa: F401 (this module's API)
from imap.stats import cluster_interval

SHARD_SAMPLES = 1000
ATTEMPT_NONE = -1


# --------------------------------------------------------------------------- collection
class Explorer:
    """Random exploration without affordance channels: move ahead more often than it turns, keeps
    its pitch between level and 30 degrees down (it counts its own look actions), and tries the
    interaction that fits its hands (``take`` when empty, ``put`` when holding) with probability
    ``p_interact``."""

    def __init__(self, actions: tuple[str, ...], n: int, rng: np.random.Generator, p_interact: float = 0.3):
        self.a = {name: i for i, name in enumerate(actions)}
        self.rng, self.p = rng, float(p_interact)
        self.pitch = np.zeros(n, np.int64)

    def reset(self, i: int) -> None:
        self.pitch[i] = 0

    def act(self, held: np.ndarray) -> np.ndarray:
        n = len(held)
        out = np.empty(n, np.int64)
        for i in range(n):
            if self.rng.random() < self.p:
                out[i] = self.a["put"] if held[i] else self.a["take"]
                continue
            r = self.rng.random()
            if r < 0.15 and self.pitch[i] < 2:
                out[i], self.pitch[i] = self.a["look_down"], self.pitch[i] + 1
            elif r < 0.22 and self.pitch[i] > 0:
                out[i], self.pitch[i] = self.a["look_up"], self.pitch[i] - 1
            elif r < 0.62:
                out[i] = self.a["move_ahead"]
            else:
                out[i] = self.a["rotate_left"] if r < 0.81 else self.a["rotate_right"]
        return out


def collect(out: str | Path, scenes: str = "train", samples: int = 8000, envs: int = 4, seed: int = 0,
            p_interact: float = 0.3, every: int = 4, max_steps: int = 200, progress: bool = True,
            shard: int = SHARD_SAMPLES) -> Path:
    """Collect ``samples`` samples into ``out`` (shards of :data:`SHARD_SAMPLES`): every interaction
    attempt's frame with its outcome, and every ``every``-th other frame (for ``--supervision gt`` and
    the evaluation: each sample keeps the simulator's channels and whether take / put would succeed);
    ``samples`` is rounded up to whole shards of ``shard`` samples.
    Resumes after the shards already in ``out`` (new episodes: the seed moves on with them)."""
    from imap.envs import KitchenEnv

    out = Path(out)
    pixelnet.check_out_dir(out)
    out.mkdir(parents=True, exist_ok=True)
    done = sum(len(pixelnet.read_shard(p, "affordance", ("attempt",))["attempt"]) for p in pixelnet.shards(out))
    if done >= samples:
        print(f"imap-affordance: {out} already holds {done} samples")
        return out
    rng = np.random.default_rng([seed, done])
    env = KitchenEnv({"scenes": scenes, "max_steps": int(max_steps)}, num_envs=int(envs),
                     seed=int(seed) * 1000 + len(pixelnet.shards(out)))
    actions = tuple(env.actions)
    if "take" not in actions:
        env.close()
        raise ValueError("the explorer needs the take and put actions (env.interaction)")
    ia = {actions.index("take"): 0, actions.index("put"): 1}
    names = list(env.worlds[0].scene_names) if hasattr(env.worlds[0], "scene_names") else []

    def record(t, td, nxt, action, buf):
        success = nxt.get(keys.ACTION_SUCCESS).reshape(-1).numpy()
        mask = td.get(keys.ACTION_MASK).reshape(len(action), -1).numpy()
        held = td.get(keys.HELD_OBJECT).reshape(-1).numpy() > 0
        for i, a in enumerate(action.tolist()):
            attempt = ia.get(a, ATTEMPT_NONE)
            if attempt == ATTEMPT_NONE and t % every:
                continue
            name = env.worlds[i].built.kitchen.spec.name
            for k, v in (("rgb", td.get(keys.RGB)[i].numpy()), ("depth", td.get(keys.DEPTH)[i].numpy().astype(np.float16)),
                         ("gt", td.get(keys.AFFORDANCE)[i].numpy()[:2].astype(bool)), ("attempt", attempt),
                         ("success", bool(success[i]) if attempt != ATTEMPT_NONE else False),
                         ("feasible", mask[i, [actions.index("take"), actions.index("put")]]),
                         ("held", bool(held[i])), ("scene", names.index(name) if name in names else -1)):
                buf.setdefault(k, []).append(v)

    def pack(buf):
        return {"rgb": np.stack(buf["rgb"]), "depth": np.stack(buf["depth"]), "gt": np.stack(buf["gt"]),
                "attempt": np.array(buf["attempt"], np.int8), "success": np.array(buf["success"], bool),
                "feasible": np.stack(buf["feasible"]).astype(bool), "held": np.array(buf["held"], bool),
                "scene": np.array(buf["scene"], np.int16), "scene_names": np.array(names)}

    explorer = Explorer(actions, int(envs), rng, p_interact)
    return pixelnet.collect_frames(out, env, explorer, samples, done, shard, record, pack,
                                   "collecting affordance samples", progress)


def load_samples(directory: str | Path) -> dict[str, np.ndarray]:
    """Every shard of ``directory`` concatenated (one line for a missing, empty or cut one)."""
    d = Path(directory)
    shards = pixelnet.shards(d) if d.is_dir() else []
    if not shards:
        raise ValueError(f"no affordance samples in {d}: collect them with: python -m imap.rl.affordance collect "
                         f"--out {d}")
    parts = []
    for path in shards:
        part = pixelnet.read_shard(path, "affordance")
        names = part.pop("scene_names", np.array([]))
        # each shard names its own indices
        part["scene_name"] = names[part["scene"]] if len(names) else part["scene"].astype(str)
        parts.append(part)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


# --------------------------------------------------------------------------- training
def targets(data: dict[str, np.ndarray], supervision: str, H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    """``(target, weight)`` (N, 2, H, W) float32: from the attempts' outcomes on the centre cell
    (``interaction``; unlabelled weight 0) or from the simulator's channels (``gt``; weight 1)."""
    from imap.sim.targets import CentreCell

    n = len(data["attempt"])
    if supervision == "gt":
        return data["gt"].astype(np.float32), np.ones((n, 2, H, W), np.float32)
    if supervision != "interaction":
        raise ValueError(f"supervision must be interaction or gt, got {supervision!r}")
    box = CentreCell(H, W).box
    target = np.zeros((n, 2, H, W), np.float32)
    weight = np.zeros((n, 2, H, W), np.float32)
    for i in np.flatnonzero(data["attempt"] >= 0):
        c = int(data["attempt"][i])
        weight[i, c][box] = 1.0
        target[i, c][box] = float(data["success"][i])
    return target, weight


def _split(n: int, rng: np.random.Generator, val: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    order = rng.permutation(n)
    k = max(1, int(round(n * val)))
    return order[k:], order[:k]


def train_model(data_dir: str | Path, out: str | Path, supervision: str = "interaction", epochs: int = 12,
                batch: int = 64, lr: float = 2e-3, seed: int = 0, progress: bool = True, width: int = 8) -> Path:
    """Train the U-Net on ``data_dir``'s samples and write the model file ``out`` (with each
    channel's threshold: the best F1 on the held-out tenth of the labelled pixels). The training
    state is saved next to ``out`` after every epoch (``<out>.state``) and a second call resumes it."""
    from imap.models.affordance import AffordanceUNet, network_input, save_affordance_model

    out = Path(out)
    pixelnet.check_file_out(out, "affordance_unet.pt")
    data = load_samples(data_dir)
    n, _, H, W = data["rgb"].shape
    target, weight = targets(data, supervision, H, W)
    keep = weight.reshape(n, -1).any(axis=1)
    if keep.sum() < 10:
        raise ValueError(f"{data_dir}: only {int(keep.sum())} labelled samples for supervision={supervision}; collect more")
    out.parent.mkdir(parents=True, exist_ok=True)
    rgb, depth = torch.from_numpy(data["rgb"][keep]), torch.from_numpy(data["depth"][keep].astype(np.float32))
    target, weight = torch.from_numpy(target[keep]), torch.from_numpy(weight[keep])
    gen = torch.Generator().manual_seed(seed)
    tr, va = _split(len(rgb), np.random.default_rng(seed))
    model = AffordanceUNet(("take", "put"), width=width)
    # positives are rare (a random try succeeds seldom): weight them by the labelled pixels' ratio
    pos = (target * weight).sum((0, 2, 3))
    neg = ((1 - target) * weight).sum((0, 2, 3))
    pos_weight = (neg / pos.clamp_min(1.0)).clamp(1.0, 50.0).reshape(1, 2, 1, 1)
    train_idx = torch.from_numpy(tr)

    def batch_loss(order, flip):
        idx = train_idx[order]
        x, y, w = network_input(rgb[idx], depth[idx]), target[idx], weight[idx]
        if flip:  # left-right (the centre cell is symmetric)
            x, y, w = x.flip(-1), y.flip(-1), w.flip(-1)
        return torch.nn.functional.binary_cross_entropy_with_logits(model(x), y, weight=w, pos_weight=pos_weight,
                                                                    reduction="sum") / w.sum().clamp_min(1.0)

    state_path = out.with_name(out.name + ".state")
    t0 = time.perf_counter()
    pixelnet.fit(model, len(tr), batch_loss, state_path, {"supervision": supervision, "samples": len(rgb)},
                 epochs, batch, lr, gen, f"training ({supervision})", "imap-affordance", progress)
    thresholds = _thresholds(model, rgb[va], depth[va], target[va], weight[va])
    info = {"supervision": supervision, "data": str(data_dir), "samples": int(len(rgb)), "epochs": int(epochs),
            "train_s": round(time.perf_counter() - t0, 1), "seed": int(seed),
            "attempts": {"take": int((data["attempt"] == 0).sum()), "put": int((data["attempt"] == 1).sum())},
            "successes": {"take": int(((data["attempt"] == 0) & data["success"]).sum()),
                          "put": int(((data["attempt"] == 1) & data["success"]).sum())},
            "command": " ".join(["python -m imap.rl.affordance", *sys.argv[1:]])}
    path = save_affordance_model(out, model, thresholds, info)
    state_path.unlink(missing_ok=True)
    return path


def _thresholds(model, rgb, depth, target, weight) -> dict[str, float]:
    p = predict(model, rgb, depth)
    out = {}
    for c, name in enumerate(("take", "put")):
        w = weight[:, c].reshape(-1) > 0
        s, y = p[:, c].reshape(-1)[w].numpy(), target[:, c].reshape(-1)[w].numpy() > 0.5
        out[name] = best_f1_threshold(s, y)
    return out


# --------------------------------------------------------------------------- evaluation
def fires_at_centre(channel: np.ndarray, threshold_fraction: float = 0.05) -> np.ndarray:
    """(N,) whether a channel (N, H, W) says yes at the centre cell (:class:`~imap.sim.targets.CentreCell`,
    where take and put aim): it marks more than ``threshold_fraction`` of the cell (5 %: 13 of 256
    pixels at 80 x 80, so a stray pixel does not count)."""
    from imap.sim.targets import CentreCell

    box = CentreCell(*channel.shape[-2:]).box
    cell = channel[:, box[0], box[1]]
    return cell.reshape(len(cell), cell.shape[1] * cell.shape[2]).mean(axis=1) > threshold_fraction


def evaluate_model(model_path: str | Path, data_dir: str | Path) -> dict:
    """Per-pixel AP and IoU (at the model's thresholds) of each channel against the simulator's, and the
    success rate of take / put when the learned channel fires at the centre cell against the same rate
    for the simulator's channel (put: frames with the hands full)."""
    from imap.models.affordance import load_affordance_model

    model, thr, info = load_affordance_model(model_path)
    data = load_samples(data_dir)
    rgb, depth = torch.from_numpy(data["rgb"]), torch.from_numpy(data["depth"].astype(np.float32))
    p = predict(model, rgb, depth).numpy()
    out: dict = {"model": str(model_path), "data": str(data_dir), "samples": int(len(rgb)),
                 "supervision": info.get("supervision"), "channels": {}}
    for c, name in enumerate(("take", "put")):
        gt = data["gt"][:, c]
        yes = p[:, c] >= thr[name]
        inter, union = np.logical_and(yes, gt).sum(), np.logical_or(yes, gt).sum()
        frames = data["held"] if name == "put" else ~data["held"]
        learned_fires, gt_fires = fires_at_centre(yes[frames]), fires_at_centre(gt[frames])
        ok, scene = data["feasible"][frames, c], data["scene_name"][frames]
        rate = lambda f: float(ok[f].mean()) if f.any() else float("nan")  # noqa: E731
        # the kitchen is the unit of replication (its frames share one layout): per-kitchen rates, and
        # the learned-minus-GT difference with a t interval over kitchens
        per_kitchen = {str(k): {
            "learned": rate(learned_fires & (scene == k)), "gt": rate(gt_fires & (scene == k)),
            "learned_fires": int((learned_fires & (scene == k)).sum()), "gt_fires": int((gt_fires & (scene == k)).sum())}
            for k in np.unique(scene)}
        out["channels"][name] = {
            "ap": average_precision(p[:, c].reshape(-1), gt.reshape(-1)), "iou": float(inter / max(union, 1)),
            "threshold": float(thr[name]), "positive_pixels": float(gt.mean()),
            "success_when_learned_fires": rate(learned_fires), "success_when_gt_fires": rate(gt_fires),
            "learned_fires": int(learned_fires.sum()), "gt_fires": int(gt_fires.sum()),
            "success_learned_minus_gt_by_kitchen": cluster_interval(
                [v["learned"] - v["gt"] for v in per_kitchen.values()]),
            "per_kitchen": per_kitchen}
    return out


# --------------------------------------------------------------------------- command line
def main(argv: list[str] | None = None) -> int:
    p, c, t, _ = pixelnet.parser("imap.rl.affordance", __doc__, "samples", 8000, 12, (
        "collect an explorer's interaction attempts (resumable)", "train the U-Net on collected samples (resumable)",
        "AP, IoU and take/put success against the simulator's channels"))
    c.add_argument("--p-interact", type=float, default=0.3)
    t.add_argument("--supervision", choices=("interaction", "gt"), default="interaction")
    a = p.parse_args(argv)

    def body() -> None:
        pixelnet.check_counts(a)
        if a.cmd == "collect":
            if not 0 < a.p_interact <= 1:
                raise ValueError(f"--p-interact must be in (0, 1], got {a.p_interact}")
            print(f"imap-affordance: samples in {collect(a.out, a.scenes, a.samples, a.envs, a.seed, a.p_interact, progress=not a.no_progress)}")
        elif a.cmd == "train":
            print(f"imap-affordance: model {train_model(a.data, a.out, a.supervision, a.epochs, seed=a.seed, progress=not a.no_progress)}")
        else:
            res = pixelnet.evaluate_to_json(a, evaluate_model)
            for name, r in res["channels"].items():
                print(f"{name:5s} AP {r['ap']:.3f}  IoU {r['iou']:.3f} (threshold {r['threshold']:.2f})  success when "
                      f"it fires at the centre {r['success_when_learned_fires']:.3f} ({r['learned_fires']} frames) "
                      f"vs the simulator's channel {r['success_when_gt_fires']:.3f} ({r['gt_fires']})")
                d = r["success_learned_minus_gt_by_kitchen"]
                if d is not None:
                    print(f"      learned - simulator's, by kitchen: {d['mean']:+.3f} "
                          f"[{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}] over {d['clusters']} kitchens")

    return pixelnet.run_command("imap-affordance", body)


if __name__ == "__main__":
    sys.exit(main())
