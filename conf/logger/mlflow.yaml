# MLflow beside metrics.csv and TensorBoard (imap/rl/trackers.py; needs the trackers extra); a file store
# in <run>/mlruns unless logger.mlflow.tracking_uri says where:
#   imap-train conf/interact_nav.yaml +logger=mlflow
backends: [csv, tensorboard, mlflow]
