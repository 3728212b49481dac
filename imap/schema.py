"""The config schema: dataclasses, and nothing else states a default.

A run's config is a :class:`RunConfig`; the classes the sections configure extend their section's
options (:class:`imap.sim.world.WorldConfig` extends :class:`WorldOptions`,
:class:`imap.sim.agent.CameraConfig` :class:`CameraOptions`, :class:`imap.mapping.MappingConfig`
:class:`MapperOptions`; :class:`imap.transforms.InteractionNavigationReward` takes
:class:`RewardSection`'s defaults), so a default is written once, here, and a YAML file only
overrides (``conf/base.yaml`` is ``defaults: [imap_schema, _self_]`` and a ``name``). Hydra composes
on these classes (:mod:`imap.conf_compose` stores them in its ``ConfigStore``), so OmegaConf checks
every key and type; :func:`imap.config.load_config` turns its errors into one line.

A field's range check sits next to it (``metadata["check"]``: one of :data:`CHECKS`, or
``metadata["choices"]``); :func:`imap.config.validate` applies them, and the checks between fields.
What the library classes add beyond their options is internal: how the process runs the world
(:data:`imap.sim.world.INTERNAL_FIELDS`), the camera's clipping planes and shader, the mapper's
block sizes and stages (set in code, by tests and benchmarks).

Layering: the bottom layer (no imap import), so that the libraries can extend these classes and the
config loader can read them without importing SAPIEN or Open3D.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Optional

#: Range checks a field names in ``metadata["check"]``: (test, what is allowed).
CHECKS = {
    "positive_int": (lambda v: _is_int(v) and v >= 1, "a positive integer (>= 1)"),
    "non_negative_int": (lambda v: _is_int(v) and v >= 0, "an integer >= 0"),
    "unit": (lambda v: _is_num(v) and 0.0 <= v <= 1.0, "in [0, 1]"),
    "positive": (lambda v: _is_num(v) and v > 0, "a positive number (> 0)"),
    "non_negative": (lambda v: _is_num(v) and v >= 0, "a number >= 0"),
}


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _f(default, check: str | None = None, choices: tuple | None = None):
    """A field with its default and (optionally) its range check or its choices."""
    meta = {}
    if check is not None:
        assert check in CHECKS, check
        meta["check"] = check
    if choices is not None:
        meta["choices"] = choices
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


def _section(cls):
    return field(default_factory=cls)


# --------------------------------------------------------------------------- env
@dataclass
class CameraOptions:
    """The agent's camera (:class:`imap.sim.agent.CameraConfig` adds the clipping planes and shader)."""

    width: int = 80
    height: int = 80
    fovy_deg: float = 90.0
    eye_height: float = 1.5


@dataclass
class WorldOptions:
    """How the kitchens and the agent behave: every field of :class:`imap.sim.world.WorldConfig` but
    its internal ones. Each field is documented there; the ranges are checked there too
    (``WorldConfig.validate``, when an env is built or ``imap-train`` starts)."""

    scenes: Any = "train"  # a scene, a split (train | eval) or a list of them (str or list: OmegaConf has no Union)
    camera: CameraOptions = _section(CameraOptions)
    interaction: bool = True  # take / put
    open_close: bool = False  # open / close (beyond the paper)
    max_steps: int = _f(400, "positive_int")  # episode length (the original's 400)
    move_step: float = 0.25
    rotate_deg: float = 30.0
    look_deg: float = 15.0
    pitch_min_deg: float = -30.0  # camera pitch range (positive looks down; multiples of look_deg)
    pitch_max_deg: float = 60.0
    start_pitch_deg: float = 0.0  # pitch at the start of an episode
    reach: float = 1.5  # interaction distance (m); the original's AI2-THOR visibilityDistance is 1.0
    # objects placed inside closed cabinets/drawers/fridge (null: the scene's 0.25); 0 as the original
    # (InitialRandomSpawn forceVisible)
    enclosed_fraction: Optional[float] = 0.0
    affordance_in_reach: bool = False  # affordance channels only within reach (false: whole view, as the original)
    reward_puts: bool = True  # R_int also pays the first put onto each receptacle (the original's interaction_count)
    # take channel only for objects not yet taken (a reactive policy has no memory); not in the paper:
    # conf/interact_nav_novel.yaml
    affordance_novel: bool = False
    # spread: uniformly over the open surfaces; clutter: clusters against the back of a few surfaces, sinks
    # and high shelves favoured (imap/sim/clutter.py; conf/clutter/)
    placement: str = "spread"
    lying_fraction: float = 0.0  # share of the objects that can lie stably placed upside down / on their side
    put_yaw: str = "kept"  # kept: yaw relative to the agent kept from take to put (the original); turned: half round
    # what a put reward is keyed by: surface (each receptacle surface), counter_run (the original's
    # AI2-THOR CounterTop: a wall's counter-module tops are one) or object (each object's first put)
    put_receptacles: str = "surface"
    # imap (take: pickupable but not held; put: open receptacle surfaces) or original (envs/thor.py: take
    # incl. the held object; put: whole non-pickupable receptacles)
    affordance_channels: str = "imap"
    movement: str = "continuous"  # continuous, or grid: snap to the reached 0.25 m cell's centre (the original)
    # gt: the simulator's affordance channels (the paper); learned: a U-Net's from rgb + depth
    # (imap.transforms.affordance, docs/affordances.md)
    affordance: str = "gt"
    affordance_model: Optional[str] = None  # affordance: learned: the model file (null: the shipped U-Net)
    # affordance: learned: how the U-Net runs in the env workers: torch, or onnxruntime (the onnx extra,
    # ~4x faster at batch 1; probabilities equal to ~1e-6, not bitwise: imap.models.unet.OnnxRuntimeUNet)
    affordance_runtime: str = "torch"
    agent_radius: float = 0.2  # the agent's disc for collisions with furniture (m)
    # an id is the take target when it covers this fraction of the centre cell (or of its own pixels);
    # likewise for the put surface and the door or drawer to open/close
    take_threshold: float = 0.3
    put_threshold: float = 0.1
    open_threshold: float = 0.1


@dataclass
class EnvSection(WorldOptions):
    """``env``: the world, and how many envs run in how many worker processes."""

    num_envs: int = _f(12, "positive_int")  # parallel envs (the original's 12)
    num_workers: int = _f(2, "positive_int")  # worker processes the envs are spread over


# --------------------------------------------------------------------------- reward, mapping
@dataclass
class RewardSection:
    """``reward``: :class:`imap.transforms.InteractionNavigationReward`, the one place the reward is weighted."""

    alpha: float = 1.0  # weight of R_int (new interactions)
    beta: float = 0.2  # weight of R_nav (new cells)
    voxel_gain: float = 0.0  # weight of newly observed voxels (needs mapping)
    # which: voxel_gain (objects and furniture parts) or object_voxel_gain (movable objects only)
    voxel_key: str = _f("voxel_gain", choices=("voxel_gain", "object_voxel_gain"))


@dataclass
class MapperOptions:
    """``mapping.mapper``: the options of :class:`imap.mapping.MappingConfig` a config sets (the class
    documents them and adds its internal ones)."""

    frame: str = _f("object", choices=("object", "world"))
    """Where object and part submaps live. ``"object"``: in the object's own frame, so a carried or
    moved object keeps one consistent reconstruction. ``"world"``: in the world frame, the
    behaviour of the paper's baseline (a moved object leaves a trail)."""

    object_voxel_size: float = 0.02
    """Voxel edge of object and part submaps (m). 0.01-0.04 is the intended range."""

    background_voxel_size: float = 0.05
    """Voxel edge of background (room, furniture) submaps (m); must be >= ``object_voxel_size``."""

    min_distance_world: float = 0.5
    """World mode only: object pixels whose camera-ray range is below this are dropped (the paper's
    workaround that keeps a carried object, close to the camera, out of the world-frame map)."""


@dataclass
class MappingSection:
    """``mapping``: per-object TSDF mapping as a transform (:class:`imap.transforms.PanopticMapping`)."""

    enabled: bool = False  # run it (it also runs whenever reward.voxel_gain > 0)
    # steps between completeness evaluations against ground truth (0: never)
    completeness_every: int = _f(0, "non_negative_int")
    # where the mapper's instance ids come from: "gt" the simulator's masks; "learned" a segmentation
    # network's (imap.models.segmentation; needs mapper.frame: world, docs/mapping.md)
    segmentation: str = _f("gt", choices=("gt", "learned"))
    segmentation_model: Optional[str] = None  # its model file (null: the shipped one)
    # how its network runs: torch, or onnxruntime (the onnx extra; imap.models.unet.OnnxRuntimeUNet)
    segmentation_runtime: str = _f("torch", choices=("torch", "onnxruntime"))
    mapper: MapperOptions = _section(MapperOptions)


# --------------------------------------------------------------------------- model, training
@dataclass
class ModelSection:
    """``model``: the policy network (:func:`imap.models.policy.make_policy`)."""

    channels: list[int] = _f([32, 64, 32])
    kernels: list[int] = _f([8, 4, 3])
    strides: list[int] = _f([4, 2, 1])
    hidden: int = _f(512, "positive_int")
    head_hidden: int = _f(512, "positive_int")
    masked_actions: bool = False  # sample from MaskedCategorical over action_mask
    # imap: ReLU after every conv, ReLU heads; original: the original code's SB3 network (no ReLU after conv3,
    # a shared 512 Tanh layer, Tanh heads, orthogonal init; imap/models/policy.py)
    arch: str = _f("imap", choices=("imap", "original"))
    # none: the paper's reactive CNN; gru: a GRU (TorchRL GRUModule) between the CNN and the heads, its state
    # carried from step to step and reset at episode start (conf/model/gru.yaml)
    memory: str = _f("none", choices=("none", "gru"))
    memory_size: int = _f(256, "positive_int")  # the GRU's hidden state (memory: gru)


@dataclass
class TrainSection:
    """``train``: PPO (:mod:`imap.rl.trainer`)."""

    frames: int = _f(1000000, "positive_int")
    steps_per_env: int = _f(256, "positive_int")  # rollout length per env per batch
    epochs: int = _f(4, "positive_int")
    minibatch: int = _f(128, "positive_int")
    # memory: gru: PPO trains on sequences of this many steps of one env (a divisor of steps_per_env and of
    # minibatch), the GRU started from the state stored at collection
    sequence: int = _f(32, "positive_int")
    lr: float = _f(1.0e-4, "positive")
    entropy_coef: float = _f(0.01, "non_negative")
    critic_coef: float = _f(0.5, "non_negative")
    gamma: float = _f(0.99, "unit")
    lmbda: float = _f(0.95, "unit")
    clip: float = _f(0.2, "positive")
    max_grad_norm: float = _f(0.5, "positive")
    anneal_lr: bool = False  # true: lr decays linearly from train.lr to 0 over train.frames
    # frames between evaluations: the original's SB3 EvalCallback ran every 2,560 vectorised steps of 12 envs
    # = 30,720 frames; 0: only at the end of the run
    eval_every: int = _f(30720, "non_negative_int")
    eval_episodes: int = _f(8, "positive_int")
    eval_scenes: Any = "eval"  # a scene, a split or a list
    eval_video: bool = False  # true: each evaluation films its first episode (runs/<run>/videos/, W&B / MLflow)
    checkpoint_every: int = _f(1, "positive_int")  # batches between checkpoints
    # true: each update uses only the cores other processes left free (faster on a shared machine), but
    # PyTorch's results depend on its thread count, so the run is then not bitwise reproducible and a
    # resume need not repeat it exactly; false: every update uses the same threads (docs/run_safety.md)
    adapt_threads: bool = False


@dataclass
class LossSection:
    """``loss``: the PPO loss (:mod:`imap.rl.ppo`, :mod:`imap.rl.vtrace`, docs/masked_ppo.md)."""

    # none: GAE, ratio over the policy that sampled (masked or not); vtrace: with model.masked_actions, train
    # the unmasked policy pi from masked samples with V-trace targets and the ratio pi_theta / pi_old_mask
    mask_correction: str = "none"
    rho_bar: float = _f(1.0, "positive")  # V-trace: truncation of rho = pi / pi_mask in the TD terms
    c_bar: float = _f(1.0, "positive")  # V-trace: truncation of c = pi / pi_mask in the trace


@dataclass
class CollectorSection:
    """``collector``: where the env workers run (docs/scaling.md); the learner stays in this process."""

    # local: env.num_workers processes here; ray: env.num_workers Ray actors (TorchRL's RayCollector), anywhere
    # on a Ray cluster (`+collector=ray` selects conf/collector/ray.yaml)
    backend: str = "local"
    # ray: the cluster to join (auto: the one `ray start` made here; or host:port); null: start a private
    # local one on 127.0.0.1 for this run
    address: Optional[str] = None
    cpus_per_worker: float = _f(1.0, "positive")  # ray: CPUs each env worker reserves


@dataclass
class WandbOptions:
    offline: bool = False  # true: W&B offline mode (sync later with `wandb sync`)


@dataclass
class MlflowOptions:
    tracking_uri: Optional[str] = None  # null: a file store in <run>/mlruns


@dataclass
class LoggerSection:
    """``logger``: experiment trackers (:mod:`imap.rl.trackers`); metrics.csv (the record) and tb/ always."""

    # add wandb and/or mlflow (the trackers extra): `+logger=wandb`, `+logger=mlflow`, or
    # logger.backends=[csv,tensorboard,wandb,mlflow]
    backends: list[str] = _f(["csv", "tensorboard"])
    project: str = "imap"  # W&B project / MLflow experiment
    wandb: WandbOptions = _section(WandbOptions)
    mlflow: MlflowOptions = _section(MlflowOptions)


@dataclass
class RolloutSection:
    """``rollout``: ``imap-train`` without a trainer: a random-policy rollout that writes images."""

    steps: int = _f(60, "positive_int")
    image_every: int = _f(10, "positive_int")


DEVICES = ("cpu", "cuda", "auto")
"""The learner's devices (and ``cuda:N``); collection renders with SAPIEN on the CPU."""


@dataclass
class RunConfig:
    """A training run's config (``imap-train``; a run's ``config.yaml``; a checkpoint's ``config``)."""

    name: str = "base"  # names the run directory: a plain name (letters, digits, '_', '-', '.', '+')
    seed: int = _f(0, "non_negative_int")
    device: str = "cpu"  # the learner's: cpu, cuda (cuda:N) or auto (cuda when there is one)
    run_dir: str = "runs"  # runs go to ${run_dir}/<name>__<seed>__<timestamp>/
    resume: Optional[str] = None  # a run directory to resume from
    env: EnvSection = _section(EnvSection)
    reward: RewardSection = _section(RewardSection)
    mapping: MappingSection = _section(MappingSection)
    model: ModelSection = _section(ModelSection)
    train: TrainSection = _section(TrainSection)
    loss: LossSection = _section(LossSection)
    collector: CollectorSection = _section(CollectorSection)
    logger: LoggerSection = _section(LoggerSection)
    rollout: RolloutSection = _section(RolloutSection)


# --------------------------------------------------------------------------- ScanBot's global policy
@dataclass
class ScanBotEnvSection:
    """``env`` of ScanBot's global (ROI) policy: the macro env :class:`imap.scanbot.global_env.GlobalScanEnv`."""

    scenes: Any = "train"  # scenes of the low-level KitchenEnv
    num_envs: int = _f(2, "positive_int")  # macro envs (each one KitchenEnv), stepped in turn
    blocks: int = _f(8, "positive_int")  # ROI blocks per side of the 6 m quality-map crop: 8 x 8 = 64 actions
    macro_steps: int = _f(80, "positive_int")  # low-level step budget of one ROI (NAVIGATE + LOCAL)
    max_low_steps: int = _f(400, "positive_int")  # low-level steps per episode (the eval budget)
    w_e: float = 0.01  # reward per newly explored 0.125 m map cell (ScanBot's exploration term)
    w_q: float = 0.005  # reward per unit of view-quality gain, summed over the 8 bins (quality term)
    w_t: float = 0.01  # penalty per low-level step used (time term)


@dataclass
class ScanBotPPOSection:
    updates: int = _f(50, "positive_int")  # PPO updates (each: one rollout, then epochs of minibatches)
    rollout: int = _f(8, "positive_int")  # macro steps per env per update
    epochs: int = _f(4, "positive_int")
    minibatch: int = _f(8, "positive_int")
    lr: float = _f(3.0e-4, "positive")
    gamma: float = _f(0.95, "unit")  # per macro step
    lmbda: float = _f(0.9, "unit")
    clip: float = _f(0.2, "positive")
    entropy_coeff: float = _f(0.01, "non_negative")
    critic_coeff: float = _f(0.5, "non_negative")


@dataclass
class ScanBotModelSection:
    width: int = _f(32, "positive_int")  # conv channels of GlobalNet


@dataclass
class ScanBotGlobalConfig:
    """ScanBot's global policy (``python -m imap.scanbot.train_global conf/scanbot_global.yaml``)."""

    name: str = "scanbot_global"
    seed: int = _f(0, "non_negative_int")
    out: str = "runs/scanbot_global"  # the run directory: checkpoints/latest.pt and metrics.csv go here
    resume: bool = False  # true: continue the run in out (exactly); false: out must hold no run
    progress: bool = True  # a tqdm bar over the updates
    env: ScanBotEnvSection = _section(ScanBotEnvSection)
    ppo: ScanBotPPOSection = _section(ScanBotPPOSection)
    model: ScanBotModelSection = _section(ScanBotModelSection)


#: The schemas by their ConfigStore name (a config file's ``defaults`` names one).
SCHEMAS = {"imap_schema": RunConfig, "scanbot_global_schema": ScanBotGlobalConfig}


def checked_fields(cls, prefix: str = ""):
    """``(dotted key, check name or None, choices or None)`` of every field of ``cls`` and its sections
    that names a check or choices."""
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        sub = _section_type(f)
        if sub is not None:
            yield from checked_fields(sub, key + ".")
        elif "check" in f.metadata or "choices" in f.metadata:
            yield key, f.metadata.get("check"), f.metadata.get("choices")


def choices(cls, name: str) -> tuple:
    """The choices the field ``name`` of ``cls`` names in its metadata."""
    return next(f.metadata["choices"] for f in dataclasses.fields(cls) if f.name == name)


def _section_type(f):
    """The dataclass a field holds (annotations are strings here: ``from __future__``)."""
    if f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(f.default_factory):
        return f.default_factory
    return None
