"""Hydra configuration of wnepo, shipped inside the wheel as ``wnepo.conf``."""
