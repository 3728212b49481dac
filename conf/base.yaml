# Shared defaults of every imap config: the schema. A key that is not here is an error.
name: base
seed: 0
device: cpu              # the learner's: cpu, cuda (cuda:N) or auto (cuda when there is one); collection stays on the CPU
run_dir: runs            # runs go to ${run_dir}/<name>__<seed>__<timestamp>/
resume: null             # a run directory to resume from

env:
  scenes: train          # a scene, a split (train | eval) or a list
  interaction: true      # take / put
  open_close: false      # open / close (beyond the paper)
  max_steps: 400         # episode length (the original's 400)
  num_envs: 12           # parallel envs (the original's 12)
  num_workers: 2         # worker processes the envs are spread over
  camera:
    width: 80
    height: 80
    fovy_deg: 90.0
    eye_height: 1.5
  reach: 1.5             # interaction distance (m); the original's AI2-THOR visibilityDistance is 1.0
  enclosed_fraction: 0.0 # objects placed inside closed cabinets/drawers/fridge (null: the scene's 0.25);
                         # 0 as the original (InitialRandomSpawn forceVisible)
  affordance_in_reach: false  # affordance channels only within reach (false: whole view, as the original)
  reward_puts: true      # R_int also pays the first put onto each receptacle (the original's interaction_count)
  affordance_novel: false  # take channel only for objects not yet taken (the policy has no memory);
                           # not in the paper: conf/interact_nav_novel.yaml
  placement: spread       # spread: uniformly over the open surfaces (as before); clutter: clusters against the
                           # back of a few surfaces, sinks and high shelves favoured (imap/sim/clutter.py; conf/clutter/)
  lying_fraction: 0.0      # share of the objects that can lie stably placed upside down / on their side
  put_yaw: kept            # kept: yaw relative to the agent kept from take to put (the original); turned: half round
  put_receptacles: surface # what a put reward is keyed by: surface (each receptacle surface) or counter_run
                           # (the original's AI2-THOR CounterTop: a wall's counter-module tops are one)
  affordance_channels: imap  # imap (take: pickupable but not held; put: open receptacle surfaces) or original
                           # (envs/thor.py: take incl. the held object; put: whole non-pickupable receptacles)
  movement: continuous     # continuous, or grid: snap to the reached 0.25 m cell's centre after move_ahead (the original)
  affordance: gt           # gt: the simulator's affordance channels (the paper); learned: a U-Net's from rgb + depth
                           # (imap.transforms.affordance, docs/affordances.md)
  affordance_model: null   # affordance: learned: the model file (null: imap/checkpoints/affordance_unet.pt)
  move_step: 0.25
  rotate_deg: 30.0
  look_deg: 15.0
  pitch_min_deg: -30.0     # camera pitch range (positive looks down; multiples of look_deg)
  pitch_max_deg: 60.0
  start_pitch_deg: 0.0     # pitch at the start of an episode
  agent_radius: 0.2        # the agent's disc for collisions with furniture (m)
  take_threshold: 0.3      # an id is the take target when it covers this fraction of the centre cell (or of
  put_threshold: 0.1       # its own pixels); likewise for the put surface and the door or drawer to open/close
  open_threshold: 0.1
                           # (imap.sim.world.WorldConfig's other fields are internal: INTERNAL_FIELDS)

reward:                  # imap.transforms.InteractionNavigationReward: the one place the reward is weighted
  alpha: 1.0             # weight of R_int (new interactions)
  beta: 0.2              # weight of R_nav (new cells)
  voxel_gain: 0.0        # weight of newly observed voxels (needs mapping)
  voxel_key: voxel_gain  # which: voxel_gain (objects and furniture parts) or object_voxel_gain (movable objects only)

mapping:                 # per-object TSDF mapping as a transform (imap.transforms.PanopticMapping)
  enabled: false         # run it (it also runs whenever reward.voxel_gain > 0)
  completeness_every: 0  # steps between completeness evaluations against ground truth (0: never)
  mapper:                # the mapper itself: fields of imap.mapping.MappingConfig (the schema lists those a config sets)
    frame: object        # object: submaps in each object's frame; world: the paper's behaviour
    object_voxel_size: 0.02
    background_voxel_size: 0.05
    min_distance_world: 0.5

model:
  channels: [32, 64, 32]
  kernels: [8, 4, 3]
  strides: [4, 2, 1]
  hidden: 512
  head_hidden: 512
  masked_actions: false  # sample from MaskedCategorical over action_mask
  arch: imap             # imap: ReLU after every conv, ReLU heads; original: the original code's SB3 network (no ReLU
                         # after conv3, a shared 512 Tanh layer, Tanh heads, orthogonal init; imap/models/policy.py)
  memory: none           # none: the paper's reactive CNN; gru: a GRU (TorchRL GRUModule) between the CNN and the
                         # heads, its state carried from step to step and reset at episode start (conf/model/gru.yaml)
  memory_size: 256       # the GRU's hidden state (memory: gru)

train:
  frames: 1000000
  steps_per_env: 256     # rollout length per env per batch
  epochs: 4
  minibatch: 128
  sequence: 32           # memory: gru: PPO trains on sequences of this many steps of one env (a divisor of
                         # steps_per_env and of minibatch), the GRU started from the state stored at collection
  lr: 1.0e-4
  entropy_coef: 0.01
  critic_coef: 0.5
  gamma: 0.99
  lmbda: 0.95
  clip: 0.2
  max_grad_norm: 0.5
  anneal_lr: false       # true: lr decays linearly from train.lr to 0 over train.frames
  eval_every: 30720      # frames between evaluations: the original's SB3 EvalCallback ran every 2,560
                         # vectorised steps of 12 envs = 30,720 frames; 0: only at the end of the run

  eval_episodes: 8
  eval_scenes: eval
  eval_video: false      # true: each evaluation films its first episode (runs/<run>/videos/, and W&B / MLflow)
  checkpoint_every: 1    # batches between checkpoints

loss:                    # the PPO loss (imap/rl/trainer.py, imap/rl/vtrace.py, docs/masked_ppo.md)
  mask_correction: none  # none: GAE, ratio over the policy that sampled (masked or not); vtrace: with
                         # model.masked_actions, train the unmasked policy π from masked samples with
                         # V-trace targets and the ratio π_θ / π_old_mask
  rho_bar: 1.0           # V-trace: truncation of ρ = π / π_mask in the TD terms (which value is learnt)
  c_bar: 1.0             # V-trace: truncation of c = π / π_mask in the trace (how far it reaches)

collector:               # where the env workers run (docs/scaling.md); the learner stays in this process
  backend: local         # local: env.num_workers processes here; ray: env.num_workers Ray actors (TorchRL's
                         # RayCollector), anywhere on a Ray cluster (`+collector=ray` selects conf/collector/ray.yaml)
  address: null          # ray: the cluster to join (auto: the one `ray start` made here; or host:port);
                         # null: start a private local one on 127.0.0.1 for this run
  cpus_per_worker: 1.0   # ray: CPUs each env worker reserves (it steps env.num_envs / env.num_workers envs)

logger:                  # experiment trackers (imap/rl/trackers.py); metrics.csv (the record) and tb/ always
  backends: [csv, tensorboard]  # add wandb and/or mlflow (the trackers extra): `+logger=wandb`, `+logger=mlflow`,
                         # or logger.backends=[csv,tensorboard,wandb,mlflow]
  project: imap          # W&B project / MLflow experiment
  wandb:
    offline: false       # true: W&B offline mode (sync later with `wandb sync`)
  mlflow:
    tracking_uri: null   # null: a file store in <run>/mlruns

rollout:                 # `imap-train` without a trainer: a random-policy rollout that writes images
  steps: 60
  image_every: 10
