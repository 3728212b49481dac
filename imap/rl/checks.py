"""The training config's checks that need no simulator (:func:`preflight`): run before a run
directory exists, so a bad config leaves nothing behind."""

from __future__ import annotations

from omegaconf import OmegaConf

from imap.config import ConfigError, to_container, validate
from imap.factory import world_options

MASK_CORRECTIONS = ("none", "vtrace")
COLLECTOR_BACKENDS = ("local", "ray")


def preflight(cfg) -> None:
    """Every check that needs no simulator.

    Raises:
        ConfigError: a value out of range or inconsistent, a bad env/mapping option, an unknown scene.
    """
    validate(cfg)
    learner_device(cfg)
    mask_correction(cfg)
    collector_backend(cfg)
    from imap.rl.trackers import check_backends

    check_backends(OmegaConf.select(cfg, "logger.backends", default=["csv", "tensorboard"]))
    from imap.envs.kitchen_env import world_config
    from imap.factory import mapping_options
    from imap.sim.scenes import resolve_scenes
    from imap.transforms.mapping import mapping_config

    for section, check in (("env", lambda: world_config(world_options(cfg.env))),
                           ("train.eval_scenes", lambda: resolve_scenes(to_container(cfg.train)["eval_scenes"])),
                           ("mapping", lambda: mapping_config(mapping_options(cfg.mapping)["mapper"]))):
        try:
            check()
        except (ValueError, TypeError) as err:
            raise ConfigError(f"config section {section}: {str(err).splitlines()[0]}") from None
    if OmegaConf.select(cfg, "env.affordance", default="gt") == "learned":  # the model file, before any worker
        from imap.models.affordance import load_affordance_model
        from imap.models.unet import require_runtime

        try:
            load_affordance_model(OmegaConf.select(cfg, "env.affordance_model"))
            require_runtime(OmegaConf.select(cfg, "env.affordance_runtime", default="torch"))
        except ValueError as err:
            raise ConfigError(f"env.affordance: learned: {err}") from None
    if OmegaConf.select(cfg, "mapping.segmentation", default="gt") == "learned":
        from imap.models.segmentation import load_segmentation_model
        from imap.models.unet import require_runtime

        if OmegaConf.select(cfg, "mapping.mapper.frame", default="object") != "world":
            raise ConfigError("mapping.segmentation: learned needs mapping.mapper.frame: world (a predicted "
                              "segment has no object pose)")
        try:
            load_segmentation_model(OmegaConf.select(cfg, "mapping.segmentation_model"))
            require_runtime(OmegaConf.select(cfg, "mapping.segmentation_runtime", default="torch"))
        except ValueError as err:
            raise ConfigError(f"mapping.segmentation: learned: {err}") from None


def learner_device(cfg):
    """The learner's ``torch.device`` of ``device``: ``cpu``, ``cuda`` / ``cuda:N`` (refused in one line
    where there is none), or ``auto`` (``cuda`` when one is available, else ``cpu``)."""
    import torch

    name = str(OmegaConf.select(cfg, "device", default="cpu"))
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(f"device={name}: torch sees no CUDA device (torch {torch.__version__}, "
                              f"cuda build {torch.version.cuda}); use device=cpu or device=auto")
        index = torch.device(name).index
        if index is not None and index >= torch.cuda.device_count():
            raise ConfigError(f"device={name}: there are {torch.cuda.device_count()} CUDA devices")
    return torch.device(name)


def mask_correction(cfg) -> str:
    """``loss.mask_correction`` of ``cfg``, checked: ``none`` or ``vtrace`` (which needs masking)."""
    corr = str(OmegaConf.select(cfg, "loss.mask_correction", default="none"))
    if corr not in MASK_CORRECTIONS:
        raise ConfigError(f"loss.mask_correction must be one of {', '.join(MASK_CORRECTIONS)}, got {corr!r}")
    if corr == "vtrace" and not bool(cfg.model.masked_actions):
        raise ConfigError("loss.mask_correction=vtrace corrects for sampling from the masked policy, so it needs "
                          "model.masked_actions=true (without masking, behaviour and target policy are the same: "
                          "use loss.mask_correction=none)")
    for key in ("rho_bar", "c_bar"):
        if corr == "vtrace" and not float(cfg.loss[key]) > 0:
            raise ConfigError(f"loss.{key} must be positive, got {cfg.loss[key]}")
    return corr


def collector_backend(cfg) -> str:
    """``collector.backend`` of ``cfg``, checked: ``local``, or ``ray`` (which needs the dist extra)."""
    backend = str(OmegaConf.select(cfg, "collector.backend", default="local"))
    if backend not in COLLECTOR_BACKENDS:
        raise ConfigError(f"collector.backend must be one of {', '.join(COLLECTOR_BACKENDS)}, got {backend!r}")
    if backend == "ray":
        from imap.distributed import require_ray

        require_ray("collector.backend=ray")
        if not float(cfg.collector.cpus_per_worker) > 0:
            raise ConfigError(f"collector.cpus_per_worker must be positive, got {cfg.collector.cpus_per_worker}")
    return backend
