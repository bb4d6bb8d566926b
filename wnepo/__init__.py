"""wnepo: weighted near-optimal experiences policy optimization (WNEPO) as a TorchRL pipeline.

Subpackages:
    envs      the paper's 3D biped as a dm_control domain, and the TorchRL env factory
    buffers   weighted (Eq. 6) and FIFO trajectory storage for TorchRL replay buffers
    control   linear-Gaussian controllers, dynamics fitting, KL-constrained LQR
    policies  actor and critic networks, imitation loss
    algos     the seven methods of the paper's §4.1.3, behind a registry
"""

from wnepo._gl import configure_gl as _configure_gl

_configure_gl()

__version__ = "0.1.0"
