# TorchRL's WandbLogger (pip install "wnepo[wandb]"). offline: true needs no account; `wandb sync` later.
backend: wandb
project: wnepo
offline: true
