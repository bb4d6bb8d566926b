"""Pick MuJoCo's offscreen GL backend before dm_control is imported (it reads ``MUJOCO_GL`` at import).

Kept free of heavy imports: ``wnepo/__init__.py`` runs it first.
"""

from __future__ import annotations

import ctypes.util
import os
from pathlib import Path


def default_gl_backend() -> str | None:
    """``MUJOCO_GL`` if set, else ``egl`` where libEGL and an NVIDIA driver exist, else ``osmesa`` if found."""
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    if ctypes.util.find_library("EGL") and Path("/proc/driver/nvidia").exists():
        return "egl"
    if ctypes.util.find_library("OSMesa"):
        return "osmesa"
    return None


def configure_gl() -> None:
    """Set ``MUJOCO_GL`` (and PyOpenGL's platform) when unset and a headless backend exists.

    Without one, ``MUJOCO_GL=disable`` keeps dm_control from trying GLFW (which warns without a display);
    rendering then reports what to install (:mod:`wnepo.render`).
    """
    if os.environ.get("MUJOCO_GL"):
        return
    backend = default_gl_backend()
    os.environ["MUJOCO_GL"] = backend or "disable"
    if backend:
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
