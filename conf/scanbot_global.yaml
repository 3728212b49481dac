# ScanBot's global (ROI) policy, trained with PPO on the macro env imap.scanbot.global_env.GlobalScanEnv.
#   python -m imap.scanbot.train_global conf/scanbot_global.yaml [key=value ...]
# Its schema (every key, type, default and range) is imap/schema.py's ScanBotGlobalConfig, stored in
# Hydra's ConfigStore as scanbot_global_schema (not conf/base.yaml's): only its keys are valid.
defaults:
  - scanbot_global_schema
  - _self_
name: scanbot_global
