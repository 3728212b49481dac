# @package _global_
# Issue 26: the take and put channels from the shipped U-Net instead of the simulator
# (docs/affordances.md).
env:
  affordance: learned
  # the U-Net through ONNX Runtime (the onnx extra): ~4x faster per frame than PyTorch's eager forward
  # at batch 1, probabilities equal to ~1e-6 (imap/models/unet.py OnnxRuntimeUNet)
  affordance_runtime: onnxruntime
