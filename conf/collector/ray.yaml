# Env workers as Ray actors (TorchRL's RayCollector); `+collector=ray` on any config, or
# `+collector=ray collector.address=auto` to join the cluster of `ray start --head` (docs/scaling.md).
backend: ray
