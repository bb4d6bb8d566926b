# TorchRL's TensorboardLogger (pip install "wnepo[tensorboard]"): RUN_DIR/logs/
backend: tensorboard
