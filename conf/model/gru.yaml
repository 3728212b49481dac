# A recurrent policy: the paper's CNN, then a GRU (TorchRL GRUModule, 256 units) that carries what the
# agent has seen and done from step to step, reset at each episode start (InitTracker's is_init), then
# the actor and critic heads. PPO trains it on sequences of train.sequence steps (docs/architecture.md).
# Use: imap-train conf/interact_nav.yaml +model=gru (or model=gru where a config lists the model group).
memory: gru
