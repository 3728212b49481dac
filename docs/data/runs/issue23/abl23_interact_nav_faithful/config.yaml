name: abl23_interact_nav_faithful
seed: 0
device: cpu
run_dir: /work/main/runs/issue23
resume: null
env:
  scenes: train
  camera:
    width: 80
    height: 80
    fovy_deg: 90.0
    eye_height: 1.5
  interaction: true
  open_close: false
  max_steps: 400
  move_step: 0.25
  rotate_deg: 30.0
  look_deg: 15.0
  pitch_min_deg: -30.0
  pitch_max_deg: 60.0
  start_pitch_deg: 0.0
  reach: 1.5
  enclosed_fraction: 0.0
  affordance_in_reach: false
  reward_puts: true
  affordance_novel: false
  placement: spread
  lying_fraction: 0.0
  put_yaw: kept
  put_receptacles: surface
  affordance_channels: imap
  movement: continuous
  affordance: gt
  affordance_model: null
  affordance_runtime: torch
  agent_radius: 0.2
  take_threshold: 0.3
  put_threshold: 0.1
  open_threshold: 0.1
  num_envs: 12
  num_workers: 2
reward:
  alpha: 1.0
  beta: 0.2
  voxel_gain: 0.0
  voxel_key: voxel_gain
mapping:
  enabled: false
  completeness_every: 0
  segmentation: gt
  segmentation_model: null
  segmentation_runtime: torch
  mapper:
    frame: object
    object_voxel_size: 0.02
    background_voxel_size: 0.05
    min_distance_world: 0.5
model:
  channels:
  - 32
  - 64
  - 32
  kernels:
  - 8
  - 4
  - 3
  strides:
  - 4
  - 2
  - 1
  hidden: 512
  head_hidden: 512
  masked_actions: false
  arch: imap
  memory: none
  memory_size: 256
train:
  frames: 307200
  steps_per_env: 256
  epochs: 4
  minibatch: 128
  sequence: 32
  lr: 0.0001
  entropy_coef: 0.01
  critic_coef: 0.5
  gamma: 0.99
  lmbda: 0.95
  clip: 0.2
  max_grad_norm: 0.5
  anneal_lr: false
  eval_every: 30720
  eval_episodes: 8
  eval_scenes: eval
  eval_video: false
  checkpoint_every: 1
  adapt_threads: false
loss:
  mask_correction: none
  rho_bar: 1.0
  c_bar: 1.0
collector:
  backend: local
  address: null
  cpus_per_worker: 1.0
logger:
  backends:
  - csv
  - tensorboard
  project: imap
  wandb:
    offline: false
  mlflow:
    tracking_uri: null
rollout:
  steps: 60
  image_every: 10
