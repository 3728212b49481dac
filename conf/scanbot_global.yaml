# ScanBot's global (ROI) policy, trained with PPO on the macro env imap.scanbot.global_env.GlobalScanEnv.
#   python -m imap.scanbot.train_global conf/scanbot_global.yaml [key=value ...]
# This file is its own schema (not conf/base.yaml): only the keys below are valid.
name: scanbot_global
seed: 0
out: runs/scanbot_global        # the run directory: checkpoints/latest.pt and metrics.csv go here
resume: false                   # true: continue the run in out (exactly); false: out must hold no run
progress: true                  # a tqdm bar over the updates
env:
  scenes: train                 # scenes of the low-level KitchenEnv
  num_envs: 2                   # macro envs (each one KitchenEnv), stepped in turn
  blocks: 8                     # ROI blocks per side of the 6 m quality-map crop: 8 x 8 = 64 actions
  macro_steps: 80               # low-level step budget of one ROI (NAVIGATE + LOCAL)
  max_low_steps: 400            # low-level steps per episode (the eval budget)
  w_e: 0.01                     # reward per newly explored 0.125 m map cell (ScanBot's exploration term)
  w_q: 0.005                    # reward per unit of view-quality gain, summed over the 8 bins (quality term)
  w_t: 0.01                     # penalty per low-level step used (time term)
ppo:
  updates: 50                   # PPO updates (each: one rollout, then epochs of minibatches)
  rollout: 8                    # macro steps per env per update
  epochs: 4
  minibatch: 8
  lr: 3.0e-4
  gamma: 0.95                   # per macro step
  lmbda: 0.9
  clip: 0.2
  entropy_coeff: 0.01
  critic_coeff: 0.5
model:
  width: 32                     # conv channels of GlobalNet
