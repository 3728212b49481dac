# Weights & Biases beside metrics.csv and TensorBoard (imap/rl/trackers.py; needs the trackers extra):
#   imap-train conf/interact_nav.yaml +logger=wandb [logger.wandb.offline=true]
backends: [csv, tensorboard, wandb]
