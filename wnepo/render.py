"""Videos of a policy walking, and the ``wnepo-render`` command.

MuJoCo renders offscreen through OpenGL: on a CPU machine install Debian's ``libosmesa6`` and use
``MUJOCO_GL=osmesa``; on a GPU use ``MUJOCO_GL=egl``. :func:`wnepo._gl.default_gl_backend` picks one when
``MUJOCO_GL`` is unset. Without GL, :class:`GLUnavailableError` says what to install, and training and
``wnepo-render`` draw a schematic video from the model's geoms instead (:mod:`wnepo.schematic`,
``walk_schematic.mp4`` or ``.gif``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import mujoco
import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from wnepo._gl import configure_gl

GL_HELP = ("no OpenGL for offscreen rendering: on a CPU machine `apt-get install libosmesa6` and set "
           "MUJOCO_GL=osmesa; on a GPU machine set MUJOCO_GL=egl")


class GLUnavailableError(RuntimeError):
    """MuJoCo could not create an offscreen GL context."""


def _physics(env):
    return env.base_env._env.physics


def tracking_camera(physics) -> int:
    """The first camera that follows the robot (MuJoCo ``trackcom``/``track`` mode), else camera 0.

    A fixed camera loses a walking robot after a couple of seconds; the biped's ``track`` and the walker's
    ``side`` camera follow the torso.
    """
    following = {int(mujoco.mjtCamLight.mjCAMLIGHT_TRACK), int(mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM)}
    for camera in range(physics.model.ncam):
        if int(physics.model.cam_mode[camera]) in following:
            return camera
    return 0


def _caption(frame: np.ndarray, text: str) -> np.ndarray:
    """``frame`` with ``text`` drawn in its top-left corner (Pillow's default font)."""
    from PIL import Image, ImageDraw

    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    draw.rectangle((0, 0, 8 + 6 * len(text), 14), fill=(0, 0, 0))
    draw.text((4, 2), text, fill=(255, 255, 255))
    return np.asarray(image)


def record_walk(env, policy, *, max_steps: int = 400, render: bool = True, height: int = 240, width: int = 320,
                camera: int | str | None = None, frame_every: int = 2,
                schematic: bool = False) -> tuple[list[dict], list[np.ndarray]]:
    """Run one deterministic episode; trace it step by step and, if ``render``, film it.

    The trace is what the report's Figures 6 and 7 and its touchdown count need, one dict per control step:
    ``t`` (s, after the step), ``action_0..5`` (normalised), ``torque_0..5`` (N·m, action × motor gear),
    ``y``, ``z`` (root body CoM, m), ``x`` (m), ``vx`` (m/s, finite difference of x over the step), and
    on the biped ``contact_right``, ``contact_left`` (normal force on each foot, N).

    Returns:
        ``(trace, frames)``; ``frames`` holds ``(height, width, 3)`` uint8 images after the reset and after
        every ``frame_every``-th step (software GL takes tens of milliseconds per frame), empty if not
        ``render``; each is filmed by ``camera`` (default: :func:`tracking_camera`) and captioned with the
        time and the distance walked. ``schematic``: drawn by :class:`~wnepo.schematic.SchematicCamera`
        instead (no GL needed).

    Raises:
        GLUnavailableError: ``render`` and no offscreen GL context can be made.
    """
    physics = _physics(env)
    td = env.reset()
    if schematic:
        from wnepo.schematic import SchematicCamera

        drawer = SchematicCamera(physics, height=height, width=width)
        draw = drawer.frame
    else:
        camera = tracking_camera(physics) if camera is None else camera

        def draw(physics, caption):
            return _caption(physics.render(height, width, camera_id=camera), caption)

    try:
        return _film(env, policy, physics, td, max_steps=max_steps, draw=draw if render else None,
                     frame_every=frame_every)
    finally:
        _free_render_contexts(physics)


def _free_render_contexts(physics) -> None:
    """Frees the GL and MuJoCo render contexts now (they are remade on the next render): left to dm_control's
    exit hook, freeing them after the interpreter shut its thread pools down prints three tracebacks."""
    with physics._contexts_lock:
        if physics._contexts:
            physics._free_rendering_contexts()


def _film(env, policy, physics, td, *, max_steps: int, draw, frame_every: int) -> tuple[list[dict], list[np.ndarray]]:
    """:func:`record_walk`'s episode from the reset state ``td``; ``draw(physics, caption)`` makes a frame
    (None: no frames)."""
    dt = env.base_env._env.control_timestep()
    gear = physics.model.actuator_gear[:, 0].copy()
    frames = []
    x_start = float(physics.data.xipos[1, 0])
    render = draw is not None
    if render:
        try:
            frames.append(draw(physics, "t = 0.0 s   x = 0.00 m"))
        except Exception as err:  # dm_control raises several types when no GL context can be made
            raise GLUnavailableError(f"{GL_HELP} ({type(err).__name__}: {err})") from err
    trace = []
    x_before = x_start
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for step in range(1, max_steps + 1):
            td = env.step(policy(td))
            action = td.get("action").clamp(-1, 1).tolist()
            x, y, z = (float(v) for v in physics.data.xipos[1])
            row = {"t": step * dt, **{f"action_{i}": a for i, a in enumerate(action)},
                   **{f"torque_{i}": a * g for i, (a, g) in enumerate(zip(action, gear, strict=True))},
                   "x": x, "y": y, "z": z, "vx": (x - x_before) / dt}
            if hasattr(physics, "foot_contact_forces"):
                right, left = physics.foot_contact_forces()
                row.update(contact_right=float(right), contact_left=float(left))
            trace.append(row)
            x_before = x
            if render and step % frame_every == 0:
                caption = f"t = {step * dt:.1f} s   x = {x - x_start:.2f} m"
                frames.append(draw(physics, caption))
            if bool(td.get(("next", "done")).any()):
                break
            td = step_mdp(td)
    return trace, frames


def write_trace_csv(trace: list[dict], path: Path) -> Path:
    """``walk.csv``: one row per control step of :func:`record_walk`'s trace."""
    import csv

    path = Path(path)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(trace[0]))
        writer.writeheader()
        writer.writerows(trace)
    return path


def write_video(frames: list[np.ndarray], path: Path, fps: int = 20) -> Path:
    """MP4 through imageio-ffmpeg when installed (``pip install "wnepo[video]"``), else a GIF through Pillow.

    Returns the path written (its suffix says which format was used).
    """
    path = Path(path)
    try:
        import imageio.v2 as imageio

        mp4 = path.with_suffix(".mp4")
        with imageio.get_writer(mp4, fps=fps, macro_block_size=8) as writer:
            for frame in frames:
                writer.append_data(frame)
        return mp4
    except (ImportError, RuntimeError, OSError):
        from PIL import Image

        gif = path.with_suffix(".gif")
        images = [Image.fromarray(f) for f in frames]
        images[0].save(gif, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
        return gif


def record_walk_any_gl(env, policy, **kwargs) -> tuple[list[dict], list[np.ndarray], GLUnavailableError | None]:
    """:func:`record_walk` with MuJoCo's render, or with the schematic one where no GL context can be made.

    Returns:
        ``(trace, frames, gl_error)``: ``gl_error`` is None when MuJoCo rendered, else why it could not (the
        frames are then schematic).
    """
    try:
        return (*record_walk(env, policy, **kwargs), None)
    except GLUnavailableError as err:
        return (*record_walk(env, policy, schematic=True, **kwargs), err)


def schematic_path(path: Path) -> Path:
    """Where the schematic video of ``path`` goes: ``walk.mp4`` -> ``walk_schematic.mp4``."""
    path = Path(path)
    return path.with_name(f"{path.stem}_schematic{path.suffix}")


def render_policy(env, policy, path: Path, *, max_steps: int = 400, frame_every: int = 2,
                  schematic: bool = False) -> Path:
    """One deterministic episode of ``policy`` in ``env`` as a real-time video at ``path``.

    The returned path says what was written: its suffix the format, a ``_schematic`` stem a video drawn from the
    model's geoms (:mod:`wnepo.schematic`), asked for by ``schematic`` or because no GL context could be made
    (a warning then says why). The frame rate follows from the env's control step (25 ms on the biped and
    walker) and ``frame_every``.
    """
    if schematic:
        _, frames = record_walk(env, policy, max_steps=max_steps, frame_every=frame_every, schematic=True)
    else:
        _, frames, gl_error = record_walk_any_gl(env, policy, max_steps=max_steps, frame_every=frame_every)
        if gl_error is not None:
            print(f"wnepo-render: {gl_error}; drawing a schematic video instead", file=sys.stderr)
        schematic = gl_error is not None
    control_timestep = env.base_env._env.control_timestep()
    return write_video(frames, schematic_path(path) if schematic else path,
                       fps=video_fps(control_timestep, frame_every))


def video_fps(control_timestep: float, frame_every: int) -> int:
    """Frames per second that play a walk filmed every ``frame_every`` control steps in real time."""
    return max(1, round(1.0 / (control_timestep * frame_every)))


def main(argv: list[str] | None = None) -> int:
    """``wnepo-render RUN_DIR [--out FILE]`` or ``wnepo-render --env biped --algo zero``: one episode as video."""
    configure_gl()
    parser = argparse.ArgumentParser(prog="wnepo-render", description=main.__doc__)
    parser.add_argument("run_dir", type=Path, nargs="?", help="a finished run (uses its final checkpoint)")
    parser.add_argument("--env", default="biped", help="env name when no run_dir is given")
    parser.add_argument("--algo", default="zero", choices=["zero", "random"], help="policy when no run_dir")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="output file (default: RUN_DIR/walk.mp4)")
    parser.add_argument("--schematic", action="store_true",
                        help="draw the model's geoms with matplotlib instead of MuJoCo's GL render (as without GL)")
    args = parser.parse_args(argv)

    from wnepo.algos import ZeroPolicy
    from wnepo.envs import make_env

    try:
        if args.run_dir is not None:
            from omegaconf import OmegaConf

            from wnepo.algos import build_algorithm

            cfg = OmegaConf.load(args.run_dir / ".hydra" / "config.yaml")
            algo = build_algorithm(cfg, args.run_dir, recorder=None)
            checkpoint = args.run_dir / "checkpoints" / "final.pt"
            if checkpoint.is_file():
                algo.load_checkpoint(checkpoint)
            policy, extra = algo.evaluation_policy(0)
            env = make_env(cfg.env.name, seed=args.seed, **{**(OmegaConf.to_container(cfg.env.options) or {}),
                                                          **extra})
            out = args.out or args.run_dir / "walk.mp4"
        else:
            from torchrl.envs.utils import RandomPolicy

            env = make_env(args.env, seed=args.seed)
            policy = ZeroPolicy(env.action_spec) if args.algo == "zero" else RandomPolicy(env.action_spec)
            out = args.out or Path(f"{args.env}_{args.algo}.mp4")
        written = render_policy(env, policy, out, max_steps=10_000, schematic=args.schematic)
    except (FileNotFoundError, ValueError) as err:
        print(f"wnepo-render: {err}", file=sys.stderr)
        return 2
    print(written)
    return 0


if __name__ == "__main__":
    sys.exit(main())
