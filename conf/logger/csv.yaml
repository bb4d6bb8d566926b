# TorchRL's CSVLogger: RUN_DIR/logs/train/scalars/<name>.csv
backend: csv
