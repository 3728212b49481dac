"""The training collector of a config: env factories per worker (each with its own share of the
scenes and its own seed), in-process for one worker, ``MultiSyncCollector`` over worker processes
otherwise, TorchRL's ``RayCollector`` over Ray actors with ``collector.backend: ray``."""

from __future__ import annotations

import torch
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.weight_update import SharedMemWeightSyncScheme

from imap.config import to_container
from imap.factory import TRAINING_EXCLUDE, env_factory
from imap.rl.checks import collector_backend
from imap.rl.stops import _workers_ignore_sigint


def make_collector(cfg, policy, batches: int, total_frames: int, threads: int):
    """A collector of ``env.num_envs * train.steps_per_env`` frames per batch running ``policy``.

    ``batches`` (those trained so far) picks the episode seeds, so a resumed run does not replay the
    episodes already seen; ``threads``: the learner's torch threads, restored after a multi-process
    collector lowered them."""
    t = cfg.train
    n_envs, n_workers = int(cfg.env.num_envs), int(cfg.env.num_workers)
    per = n_envs // n_workers  # validated: a multiple (imap.config.validate)
    frames_per_batch = n_envs * int(t.steps_per_env)
    base_seed = int(cfg.seed) * 100_003 + batches * 1_009
    # each worker, and each kitchen in it, cycles through its own share of the scenes, so that
    # scene caches hold them all (a rebuild costs ~0.2 s); together they cover every scene
    from imap.mapping import REWARD_ONLY  # workers map only what the reward reads (same voxel_gain)
    from imap.sim.scenes import resolve_scenes

    names = resolve_scenes(to_container(cfg.env)["scenes"])
    shares = [names[w::n_workers] if len(names) >= n_envs else names for w in range(n_workers)]
    factories = [env_factory(cfg, num_envs=per, seed=base_seed + 7919 * i, env={"scenes": shares[i]},
                             exclude=TRAINING_EXCLUDE, partition_scenes=True, mapper=REWARD_ONLY)
                 for i in range(n_workers)]
    if collector_backend(cfg) == "ray":
        # the same factories and policy as below, in Ray actors on any node; the learner stays here
        from imap.distributed import ImapRayCollector

        return ImapRayCollector(factories, policy, frames_per_batch=frames_per_batch, total_frames=total_frames,
                                address=cfg.collector.address, cpus=float(cfg.collector.cpus_per_worker))
    if n_workers == 1:
        return Collector(factories[0], policy, frames_per_batch=frames_per_batch, total_frames=total_frames)
    # atomic: workers copy the weights on update_policy_weights_(), never read them mid-step
    with _workers_ignore_sigint():
        collector = MultiSyncCollector(factories, policy, frames_per_batch=frames_per_batch,
                                       total_frames=total_frames, cat_results="stack",
                                       weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)})
    # the collector lowers this process's torch threads to leave cores to its workers; in a
    # synchronous collector the workers are idle while we update, so take the cores back
    torch.set_num_threads(threads)
    return collector
