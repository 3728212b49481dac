"""Env step speed vs. the bare SAPIEN render it wraps.

``python -m imap.bench.env [--scene NAME] [--steps N]`` measures, after warm-up, in one process:

* ``env_ms``: one ``KitchenEnv.step`` with the full observation at 80x80 (num_envs=1), actions
  drawn uniformly from the navigation actions;
* ``bare_ms``: on the same built scene, ``update_render`` + ``take_picture`` + the same three
  picture readbacks (``Color``, ``Position``, ``Segmentation``) and nothing else.

* ``clutter_env_ms``: the same step in the cluttered world (``conf/clutter/world.yaml``: clustered,
  lying objects, takeability checked at every reset) on the same scene, interleaved with the first;
  ``clutter_ratio`` = clutter / spread step (the target: within 1.15); ``reset_ms`` /
  ``clutter_reset_ms``: one reset of each (the cluttered one casts rays to check that every object
  can be taken); ``clutter_ratio_with_resets``: the ratio with each reset spread over an episode of
  ``--episode-steps`` steps, as in training.

* ``learned_env_ms``: the same step with ``env.affordance: learned`` (the
  :class:`~imap.transforms.affordance.LearnedAffordance` U-Net on every frame; ``--affordance-model``,
  default the shipped one, skipped when there is none), interleaved too; ``learned_speed_ratio`` =
  its steps/s over the plain step's (the target: >= 0.8).

* ``built_gt_env_ms`` / ``built_learned_env_ms`` / ``built_learned_ort_env_ms``: the env as
  :func:`imap.factory.build_env` builds it for training (imap's transform chain: init tracker, reward,
  coverage, return), with the simulator's channels, with the U-Net run by PyTorch and by ONNX Runtime
  (``env.affordance_runtime: onnxruntime``; skipped without the ``onnx`` extra), interleaved with the
  rest; ``built_learned_ratio`` / ``built_learned_ort_ratio``: their steps/s over the built GT env's —
  the learned channels' cost in the env a run steps, which the ratio against a bare ``KitchenEnv``
  above also charges with TorchRL's transform machinery.

Last line: ``{"bench": "env", "steps_per_s": ..., "env_ms": ..., "bare_ms": ..., "overhead_ratio": ...,
"clutter_env_ms": ..., "clutter_ratio": ..., ...}``.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from imap import keys
from imap.envs import KitchenEnv


def _bare(env: KitchenEnv, steps: int) -> float:
    world = env.worlds[0]
    scene, cam = world.kitchen.scene, world.built.camera.camera
    a = world.agent
    t0 = time.perf_counter()
    for i in range(steps):
        world.built.camera.set_pose(a.x, a.y, (i % 12) * 0.5236, 0.0)
        scene.update_render()
        cam.take_picture()
        cam.get_picture("Color")
        cam.get_picture("Position")
        cam.get_picture("Segmentation")
    return (time.perf_counter() - t0) / steps * 1e3


def random_rollout_ms(env, steps: int, gen: torch.Generator, frames: list | None = None) -> float:
    """Mean ms per ``env.step`` (resets included) over ``steps`` random navigation steps of a one-env
    env; keeps the step outputs in ``frames`` when given (:mod:`imap.bench.quality_map` replays them)."""
    td = env.reset()
    acts = torch.randint(0, 5, (steps,), generator=gen)
    t0 = time.perf_counter()
    for i in range(steps):
        td.set(keys.ACTION, acts[i : i + 1])
        td = env.step(td)["next"]
        if frames is not None:
            frames.append(td)
        if td.get(keys.DONE).any():
            td = env.reset()
    return (time.perf_counter() - t0) / steps * 1e3


CLUTTER = {"placement": "clutter", "lying_fraction": 0.7, "put_yaw": "turned"}  # conf/clutter/world.yaml


def _reset(env: KitchenEnv, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        env.reset()
    return (time.perf_counter() - t0) / n * 1e3


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="kitchen_train_00")
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--episode-steps", type=int, default=1024, help="episode length of both worlds (resets count)")
    p.add_argument("--affordance-model", default=None, help="model file of the learned-affordance env (default: shipped)")
    args = p.parse_args(argv)
    # one thread, as in the collector's env workers (TorchRL's num_sub_threads=1): the learned channels'
    # network runs there (SAPIEN's rendering does not use torch's threads)
    torch.set_num_threads(1)
    world = {"scenes": args.scene, "max_steps": args.episode_steps, "interaction": True}
    env = KitchenEnv(world, num_envs=1, seed=0)
    cenv = KitchenEnv({**world, **CLUTTER}, num_envs=1, seed=0)
    lenv = _learned_env(world, args.affordance_model)
    built = _built_envs(world, args.affordance_model)
    gen = torch.Generator().manual_seed(0)
    random_rollout_ms(env, 100, gen), _bare(env, 100), random_rollout_ms(cenv, 100, gen)  # warm-up: shaders, caches
    if lenv is not None:
        random_rollout_ms(lenv, 100, gen)
    for benv in built.values():
        random_rollout_ms(benv, 100, gen)
    env_ms, bare_ms, clutter_ms, learned_ms = [], [], [], []
    built_ms = {name: [] for name in built}
    for _ in range(args.repeats):  # interleaved, so that machine noise hits all alike
        env_ms.append(random_rollout_ms(env, args.steps, gen))
        bare_ms.append(_bare(env, args.steps))
        clutter_ms.append(random_rollout_ms(cenv, args.steps, gen))
        if lenv is not None:
            learned_ms.append(random_rollout_ms(lenv, args.steps, gen))
        for name, benv in built.items():
            built_ms[name].append(random_rollout_ms(benv, args.steps, gen))
    e, b, c = min(env_ms), min(bare_ms), min(clutter_ms)
    r_s, r_c = _reset(env, 10), _reset(cenv, 10)
    print(f"scene {args.scene}, 80x80, {args.steps} steps x {args.repeats} repeats (best of)")
    print(f"  KitchenEnv.step   {e:7.3f} ms   ({1e3 / e:6.1f} steps/s)")
    print(f"  bare SAPIEN       {b:7.3f} ms   ({1e3 / b:6.1f} frames/s)")
    print(f"  overhead ratio    {e / b:7.3f}")
    print(f"  cluttered world   {c:7.3f} ms   ({1e3 / c:6.1f} steps/s)   ratio to today's {c / e:6.3f}"
          f"   (reset {r_c:.1f} ms vs {r_s:.1f} ms; with a reset per {args.episode_steps} steps "
          f"{(c + r_c / args.episode_steps) / (e + r_s / args.episode_steps):.3f})")
    out = {"bench": "env", "steps_per_s": round(1e3 / e, 1), "env_ms": round(e, 3), "bare_ms": round(b, 3),
           "overhead_ratio": round(e / b, 3), "clutter_env_ms": round(c, 3), "clutter_ratio": round(c / e, 3),
           "reset_ms": round(r_s, 1), "clutter_reset_ms": round(r_c, 1),
           "clutter_ratio_with_resets": round((c + r_c / args.episode_steps) / (e + r_s / args.episode_steps), 3)}
    if lenv is not None:
        lm = min(learned_ms)
        print(f"  learned affordance {lm:7.3f} ms   ({1e3 / lm:6.1f} steps/s)   speed ratio {e / lm:6.3f}")
        out.update(learned_env_ms=round(lm, 3), learned_speed_ratio=round(e / lm, 3))
    if built:
        g = min(built_ms["gt"])
        out["built_gt_env_ms"] = round(g, 3)
        print(f"  built env, simulator's channels {g:7.3f} ms   ({1e3 / g:6.1f} steps/s)")
        for name, key in (("learned", "built_learned"), ("learned_ort", "built_learned_ort")):
            if name in built_ms:
                m = min(built_ms[name])
                print(f"  built env, {name:<19} {m:7.3f} ms   ({1e3 / m:6.1f} steps/s)   speed ratio {g / m:6.3f}")
                out.update({f"{key}_env_ms": round(m, 3), f"{key}_ratio": round(g / m, 3)})
    print(json.dumps(out))
    for e in (env, cenv, lenv, *built.values()):
        if e is not None:
            e.close()
    return out


def _built_envs(world: dict, model) -> dict:
    """``{"gt", "learned", "learned_ort"}``: the env of a training run (:func:`imap.factory.build_env`)
    with each kind of affordance channels (``{}`` without a model file; no ``learned_ort`` without
    ONNX Runtime)."""
    from imap.factory import build_env
    from imap.models.affordance import affordance_model_path
    from imap.models.unet import require_runtime

    if not affordance_model_path(model).is_file():
        return {}
    kinds = {"gt": {}, "learned": {"affordance": "learned", "affordance_model": model}}
    try:
        require_runtime("onnxruntime")
        kinds["learned_ort"] = {**kinds["learned"], "affordance_runtime": "onnxruntime"}
    except ValueError as err:
        print(f"  ({err}: the ONNX Runtime env is skipped)")
    return {name: build_env({"env": {**world, **opts}}, num_envs=1, seed=0) for name, opts in kinds.items()}


def _learned_env(world: dict, model):
    """The env with the U-Net's affordance channels (``None`` without a model file)."""
    from torchrl.envs import TransformedEnv

    from imap.models.affordance import affordance_model_path, load_affordance_model
    from imap.transforms.affordance import LearnedAffordance

    if not affordance_model_path(model).is_file():
        print(f"  (no affordance model at {affordance_model_path(model)}: the learned-affordance env is skipped)")
        return None
    net, thresholds, _ = load_affordance_model(model)
    base = KitchenEnv(world, num_envs=1, seed=0)
    return TransformedEnv(base, LearnedAffordance(net, thresholds, channels=base.cfg.affordances))


if __name__ == "__main__":
    main()
