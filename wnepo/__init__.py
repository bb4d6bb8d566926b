"""wnepo: weighted near-optimal experiences policy optimization (WNEPO) as a TorchRL pipeline.

Subpackages:
    envs      the paper's 3D biped as a dm_control domain, and the TorchRL env factory
    buffers   weighted (Eq. 6) and FIFO trajectory storage for TorchRL replay buffers
    control   linear-Gaussian controllers, dynamics fitting, KL-constrained LQR
    policies  actor and critic networks
    gps       guided policy search by BADMM: imitation targets and loss (Eq. 24-25), duals, policy linearisation
    algos     the seven methods of the paper's §4.1.3, behind a registry

The most used names are re-exported here, imported on first use so that ``import wnepo`` stays light:

    >>> import wnepo
    >>> env = wnepo.make_env("biped", seed=0)
    >>> rb = wnepo.weighted_replay_buffer(capacity=10)
"""

from importlib import import_module

from wnepo._gl import configure_gl as _configure_gl

_configure_gl()

__version__ = "0.1.0"

_LAZY = {
    "make_env": "wnepo.envs",
    "TrajectoryScore": "wnepo.buffers",
    "TrajectoryScoreWriter": "wnepo.buffers",
    "weighted_replay_buffer": "wnepo.buffers",
    "fifo_replay_buffer": "wnepo.buffers",
    "LinearGaussianController": "wnepo.control",
    "LinearGaussianDynamics": "wnepo.control",
    "QuadraticCost": "wnepo.control",
    "fit_dynamics": "wnepo.control",
    "lqr_backward": "wnepo.control",
    "lqr_step": "wnepo.control",
    "evaluate_policy": "wnepo.evaluate",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'wnepo' has no attribute {name!r}")
