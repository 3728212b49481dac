"""The mapper without ground-truth instances (issue 26, item 5): collect frames, train the
segmentation network on the simulator's masks, and measure it.

    python -m imap.rl.segmentation collect  --config conf/clutter/nav.yaml --out runs/segmentation/data
    python -m imap.rl.segmentation train    --data runs/segmentation/data --out imap/checkpoints/segmentation_unet.pt
    python -m imap.rl.segmentation collect  --config conf/clutter/nav.yaml --scenes eval --samples 1000 --out runs/segmentation/eval
    python -m imap.rl.segmentation evaluate --model imap/checkpoints/segmentation_unet.pt --data runs/segmentation/eval

The network (:mod:`imap.models.segmentation`) reads rgb and depth and predicts two channels from the
simulator's instance masks: ``object`` (a movable object's pixel, whichever object) and ``edge``
(an object pixel whose 4-neighbour is another instance or no object). Frames come from the
affordance explorer (:class:`imap.rl.affordance.Explorer`: walks, turns, looks, takes and puts at
random) in the config's world, every ``every``-th step. Collection writes shards and continues after
the last whole one; training saves its state after every epoch and resumes it.

``evaluate`` gives per-pixel AP and IoU of both channels, and the instances of
:class:`~imap.models.segmentation.Segmenter` against the simulator's: an object (at least
``min_pixels`` visible) is *found* when one predicted instance covers it at IoU >= 0.5; the mean
matched IoU and the fraction of predicted instances that match nothing (false instances).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch

from imap import keys
from imap.rl import pixelnet
from imap.rl.pixelnet import average_precision, best_f1_threshold
from imap.stats import cluster_interval

SHARD_SAMPLES = 500


def object_and_edge(instance: np.ndarray, object_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two targets (bool (..., H, W)) of an instance image: movable-object pixels, and those of
    them with a 4-neighbour of another id (another object, furniture, the room or nothing).

    Examples:
        >>> inst = np.zeros((4, 5), np.int32); inst[1:3, 1:3] = 7; inst[1:3, 3] = 8
        >>> obj, edge = object_and_edge(inst, np.array([7, 8]))
        >>> int(obj.sum()), edge[1].astype(int).tolist()
        (6, [0, 1, 1, 1, 0])
    """
    inst = np.asarray(instance)
    obj = np.isin(inst, object_ids)
    diff = np.zeros_like(obj)
    diff[..., 1:, :] |= inst[..., 1:, :] != inst[..., :-1, :]
    diff[..., :-1, :] |= inst[..., 1:, :] != inst[..., :-1, :]
    diff[..., :, 1:] |= inst[..., :, 1:] != inst[..., :, :-1]
    diff[..., :, :-1] |= inst[..., :, 1:] != inst[..., :, :-1]
    return obj, obj & diff


# --------------------------------------------------------------------------- collection
def collect(out: str | Path, config: str | Path | None = None, scenes: str = "train", samples: int = 4000,
            envs: int = 4, seed: int = 0, every: int = 2, max_steps: int = 200, progress: bool = True,
            shard: int = SHARD_SAMPLES) -> Path:
    """Collect ``samples`` frames (rounded up to whole shards) of the explorer in ``config``'s world
    into ``out``; resumes after the shards already there (new episodes: the seed moves on)."""
    from imap.config import load_config, to_container
    from imap.envs import KitchenEnv
    from imap.factory import world_options
    from imap.rl.affordance import Explorer

    out = Path(out)
    pixelnet.check_out_dir(out)
    world = world_options(to_container(load_config(config))["env"]) if config is not None else {}
    out.mkdir(parents=True, exist_ok=True)
    done = sum(len(pixelnet.read_shard(p, "segmentation", ("scene",))["scene"]) for p in pixelnet.shards(out))
    if done >= samples:
        print(f"imap-segmentation: {out} already holds {done} samples")
        return out
    rng = np.random.default_rng([seed, done])
    env = KitchenEnv({**world, "scenes": scenes, "max_steps": int(max_steps)}, num_envs=int(envs),
                     seed=int(seed) * 1000 + len(pixelnet.shards(out)))

    def record(t, td, nxt, action, buf):
        if t % every:
            return
        for i, k in enumerate(env.kitchens):
            ids = np.zeros(env.cfg.max_ids, bool)
            ids[[f.id for f in k.infos[1:] if f.kind == "object" and f.id < env.cfg.max_ids]] = True
            for key, v in (("rgb", nxt.get(keys.RGB)[i].numpy()), ("depth", nxt.get(keys.DEPTH)[i].numpy().astype(np.float16)),
                           ("instance", nxt.get(keys.INSTANCE)[i].numpy().astype(np.int16)), ("objects", ids),
                           ("scene", k.spec.name)):
                buf.setdefault(key, []).append(v)

    def pack(buf):
        return {"rgb": np.stack(buf["rgb"]), "depth": np.stack(buf["depth"]), "instance": np.stack(buf["instance"]),
                "objects": np.stack(buf["objects"]), "scene": np.array(buf["scene"])}

    explorer = Explorer(tuple(env.actions), int(envs), rng, p_interact=0.1 if "take" in env.actions else 0.0)
    return pixelnet.collect_frames(out, env, explorer, samples, done, shard, record, pack,
                                   "collecting segmentation frames", progress)


def load_frames(directory: str | Path) -> dict[str, np.ndarray]:
    """Every shard of ``directory`` concatenated, with the targets ``object`` and ``edge`` (one line
    for a missing, empty or cut shard)."""
    d = Path(directory)
    shards = pixelnet.shards(d) if d.is_dir() else []
    if not shards:
        raise ValueError(f"no segmentation frames in {d}: collect them with: python -m imap.rl.segmentation collect "
                         f"--out {d}")
    parts = [pixelnet.read_shard(s, "segmentation") for s in shards]
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    inst = data["instance"][:, 0].astype(np.int64)
    obj = np.take_along_axis(data["objects"], inst.reshape(len(inst), -1), axis=1).reshape(inst.shape)
    edge = np.zeros_like(obj)
    for i in range(len(inst)):
        edge[i] = object_and_edge(inst[i], np.flatnonzero(data["objects"][i]))[1]
    data["object"], data["edge"] = obj, edge
    return data


# --------------------------------------------------------------------------- training
def train_model(data_dir: str | Path, out: str | Path, epochs: int = 10, batch: int = 64, lr: float = 2e-3,
                seed: int = 0, progress: bool = True, width: int = 8) -> Path:
    """Train the network on ``data_dir``'s frames and write the model file ``out`` (each channel's
    threshold: the best F1 on a held-out tenth of the frames). The state is saved next to ``out``
    after every epoch (``<out>.state``) and a second call resumes it."""
    from imap.models.segmentation import CHANNELS, save_segmentation_model
    from imap.models.unet import UNet, network_input

    out = Path(out)
    pixelnet.check_file_out(out, "segmentation_unet.pt")
    data = load_frames(data_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    rgb, depth = torch.from_numpy(data["rgb"]), torch.from_numpy(data["depth"].astype(np.float32))
    target = torch.from_numpy(np.stack([data["object"], data["edge"]], axis=1).astype(np.float32))
    gen = torch.Generator().manual_seed(seed)
    order0 = np.random.default_rng(seed).permutation(len(rgb))
    k = max(1, len(rgb) // 10)
    va, tr = order0[:k], order0[k:]
    model = UNet(CHANNELS, width=width)
    pos = target[tr].sum((0, 2, 3))
    pos_weight = ((target[tr].numel() / 2 - pos) / pos.clamp_min(1.0)).clamp(1.0, 20.0).reshape(1, 2, 1, 1)
    train_idx = torch.from_numpy(tr)

    def batch_loss(order, flip):
        idx = train_idx[order]
        x, y = network_input(rgb[idx], depth[idx]), target[idx]
        if flip:  # left-right
            x, y = x.flip(-1), y.flip(-1)
        return torch.nn.functional.binary_cross_entropy_with_logits(model(x), y, pos_weight=pos_weight)

    state_path = out.with_name(out.name + ".state")
    t0 = time.perf_counter()
    pixelnet.fit(model, len(tr), batch_loss, state_path, {"samples": len(rgb)}, epochs, batch, lr, gen,
                 "training segmentation", "imap-segmentation", progress)
    p = predict(model, rgb[va], depth[va])
    thresholds = {name: best_f1_threshold(p[:, c].reshape(-1), target[va][:, c].reshape(-1).numpy() > 0.5)
                  for c, name in enumerate(CHANNELS)}
    info = {"data": str(data_dir), "samples": int(len(rgb)), "epochs": int(epochs), "seed": int(seed),
            "train_s": round(time.perf_counter() - t0, 1), "scenes": sorted(set(data["scene"].tolist())),
            "command": " ".join(["python -m imap.rl.segmentation", *sys.argv[1:]])}
    path = save_segmentation_model(out, model, thresholds, info)
    state_path.unlink(missing_ok=True)
    return path


def predict(model, rgb: torch.Tensor, depth: torch.Tensor, batch: int = 256) -> np.ndarray:
    """Sigmoid probabilities (N, C, H, W) of the model on uint8 rgb and metre depth (numpy; the
    tensor one is :func:`imap.rl.pixelnet.predict`)."""
    return pixelnet.predict(model, rgb, depth, batch).numpy()


# --------------------------------------------------------------------------- evaluation
def match_instances(pred: np.ndarray, gt: np.ndarray, object_ids: np.ndarray, min_pixels: int = 4) -> dict:
    """One frame's predicted instances (0: none) against its ground-truth objects: ``{"objects",
    "found", "iou" (list of the found objects' IoU), "predicted", "false"}``; an object is found when
    one instance covers it at IoU >= 0.5 (then the match is unique), an instance is false when it
    overlaps no object by IoU >= 0.5."""
    pred, gt = pred.ravel().astype(np.int64), gt.ravel().astype(np.int64)
    objs = [int(o) for o in object_ids if (gt == o).sum() >= min_pixels]
    n_pred = int(pred.max()) if pred.size else 0
    pred_sizes = np.bincount(pred, minlength=n_pred + 1)
    ious, matched = [], set()
    for o in objs:
        mine = gt == o
        inter = np.bincount(pred[mine], minlength=n_pred + 1)
        inter[0] = 0
        s = int(np.argmax(inter))
        iou = inter[s] / (mine.sum() + pred_sizes[s] - inter[s]) if inter[s] else 0.0
        if iou >= 0.5:
            ious.append(float(iou))
            matched.add(s)
    predicted = int((pred_sizes[1:] > 0).sum())
    return {"objects": len(objs), "found": len(ious), "iou": ious, "predicted": predicted,
            "false": predicted - len(matched)}


def evaluate_model(model_path: str | Path, data_dir: str | Path) -> dict:
    """Per-pixel AP and IoU of both channels, and the instances against the simulator's (module docstring),
    with the found fraction's interval clustered by kitchen."""
    from imap.models.segmentation import CHANNELS, Segmenter, load_segmentation_model

    model, thr, info = load_segmentation_model(model_path)
    data = load_frames(data_dir)
    rgb, depth = torch.from_numpy(data["rgb"]), torch.from_numpy(data["depth"].astype(np.float32))
    p = predict(model, rgb, depth)
    out: dict = {"model": str(model_path), "data": str(data_dir), "frames": int(len(rgb)), "channels": {},
                 "trained_on": info.get("scenes")}
    for c, name in enumerate(CHANNELS):
        gt = data[name]
        yes = p[:, c] >= thr[name]
        out["channels"][name] = {"ap": average_precision(p[:, c].reshape(-1), gt.reshape(-1)),
                                 "iou": float(np.logical_and(yes, gt).sum() / max(np.logical_or(yes, gt).sum(), 1)),
                                 "threshold": float(thr[name]), "positive_pixels": float(gt.mean())}
    seg = Segmenter(model, thr)
    labels = np.concatenate([seg(rgb[i:i + 256], depth[i:i + 256]) for i in range(0, len(rgb), 256)])
    per_kitchen: dict[str, dict] = {}
    tot = {"objects": 0, "found": 0, "iou": [], "predicted": 0, "false": 0}
    for i in range(len(rgb)):
        m = match_instances(labels[i], data["instance"][i, 0], np.flatnonzero(data["objects"][i]))
        k = per_kitchen.setdefault(str(data["scene"][i]), {"objects": 0, "found": 0})
        k["objects"] += m["objects"]
        k["found"] += m["found"]
        for key in ("objects", "found", "predicted", "false"):
            tot[key] += m[key]
        tot["iou"] += m["iou"]
    out["instances"] = {
        "objects": tot["objects"], "found": tot["found"], "found_fraction": tot["found"] / max(tot["objects"], 1),
        "mean_matched_iou": float(np.mean(tot["iou"])) if tot["iou"] else float("nan"),
        "predicted": tot["predicted"], "false_fraction": tot["false"] / max(tot["predicted"], 1),
        "found_fraction_by_kitchen": cluster_interval([v["found"] / v["objects"] for v in per_kitchen.values()
                                                       if v["objects"]]),
        "per_kitchen": per_kitchen}
    return out


# --------------------------------------------------------------------------- command line
def main(argv: list[str] | None = None) -> int:
    p, c, _, _ = pixelnet.parser("imap.rl.segmentation", __doc__, "frames", 4000, 10, (
        "collect an explorer's frames with the simulator's masks (resumable)",
        "train the U-Net on collected frames (resumable)", "pixel AP / IoU and instances against the simulator's masks"))
    c.add_argument("--config", type=Path, default=None, help="the world's config (e.g. conf/clutter/nav.yaml)")
    a = p.parse_args(argv)

    def body() -> None:
        pixelnet.check_counts(a)
        if a.cmd == "collect":
            if a.config is not None and not a.config.is_file():
                raise ValueError(f"--config {a.config}: no such file")
            print(f"imap-segmentation: frames in {collect(a.out, a.config, a.scenes, a.samples, a.envs, a.seed, progress=not a.no_progress)}")
        elif a.cmd == "train":
            print(f"imap-segmentation: model {train_model(a.data, a.out, epochs=a.epochs, seed=a.seed, progress=not a.no_progress)}")
        else:
            res = pixelnet.evaluate_to_json(a, evaluate_model)
            for name, r in res["channels"].items():
                print(f"{name:6s} AP {r['ap']:.3f}  IoU {r['iou']:.3f} (threshold {r['threshold']:.2f})")
            ins = res["instances"]
            d = ins["found_fraction_by_kitchen"]
            ci = "" if d is None else f" (by kitchen {d['mean']:.3f} [{d['ci95'][0]:.3f}, {d['ci95'][1]:.3f}], {d['clusters']} kitchens)"
            print(f"objects found (IoU >= 0.5) {ins['found']}/{ins['objects']} = {ins['found_fraction']:.3f}{ci}; "
                  f"mean IoU {ins['mean_matched_iou']:.3f}; false instances {ins['false_fraction']:.3f} of {ins['predicted']}")

    return pixelnet.run_command("imap-segmentation", body)


if __name__ == "__main__":
    sys.exit(main())
