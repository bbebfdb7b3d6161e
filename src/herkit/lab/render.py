"""Offscreen videos of a policy's deterministic episodes, with the goal visible and a caption.

MuJoCo renders headless through EGL (Mesa works on a CPU-only machine); set
``MUJOCO_GL=osmesa`` to use OSMesa instead. Frames: one per env step, so a
video has ``episodes x T`` frames; each episode's frames carry its outcome.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from herkit.agents.policy import Policy
from herkit.core.errors import HerkitError
from herkit.core.spec import success_of

BACKEND_PACKAGES = {
    "egl": "libegl1 and libgl1-mesa-dri (Debian: apt-get install libegl1 libgl1-mesa-dri)",
    "osmesa": "libosmesa6 (Debian: apt-get install libosmesa6)",
    "glfw": "a display (GLFW needs X11); headless, use MUJOCO_GL=egl",
}


# Closer and steeper than gymnasium-robotics' default (distance 2.5, elevation -14), so that the block,
# the gripper and the red goal sphere are visible on the table top in a small GIF.
FETCH_CAMERA = {"distance": 1.4, "azimuth": 135.0, "elevation": -45.0, "lookat": np.array([1.3, 0.75, 0.45])}


class RenderError(HerkitError, RuntimeError):
    """Rendering is not possible here (missing backend) or the output is unsupported (user-facing)."""


def _caption(frame: np.ndarray, text: str, ok: bool) -> np.ndarray:
    from PIL import Image, ImageDraw, ImageFont

    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    size = max(12, frame.shape[0] // 22)  # still legible in a half-resolution GIF
    font = ImageFont.load_default(size=size)
    right = draw.textbbox((6, 4), text, font=font)[2]
    draw.rectangle([0, 0, right + 6, size + 10], fill=(0, 0, 0))
    draw.text((6, 4), text, fill=(120, 255, 120) if ok else (255, 140, 140), font=font)
    return np.asarray(image)


def render_episodes(policy: Policy, episodes: int, seed: int = 0) -> tuple[list[np.ndarray], list[bool]]:
    """Frames of ``episodes`` deterministic episodes and their success (is_success at the last step)."""
    from herkit.core.envs import make_env

    backend = os.environ.setdefault("MUJOCO_GL", "egl")
    camera = {"default_camera_config": FETCH_CAMERA} if policy.env_id.split(":")[-1].startswith("Fetch") else {}
    env = make_env(policy.env_id, {**policy.spec.env_kwargs, **camera}, render_mode="rgb_array", fast_obs=True)
    rng = np.random.default_rng([seed, 0xF11A])
    frames: list[np.ndarray] = []
    outcomes: list[bool] = []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=int(rng.integers(0, 2**31 - 1)))
            episode_frames, success = [], False
            horizon = env.spec.max_episode_steps if env.spec else 50
            for _ in range(horizon or 50):
                obs, _, terminated, truncated, info = env.step(policy(obs))
                frame = env.render()
                if frame is None:
                    raise RenderError(f"{policy.env_id} returned no frame in rgb_array mode")
                episode_frames.append(np.asarray(frame))
                success = bool(success_of(info))
                if terminated or truncated:  # an env that ends its episodes on success (PointMaze)
                    break
            text = f"{policy.env_id} episode {i + 1}/{episodes}: {'success' if success else 'failure'}"
            frames += [_caption(f, text, success) for f in episode_frames]
            outcomes.append(success)
    except RenderError:
        raise
    except Exception as exc:  # mujoco.FatalError, ImportError of the GL backend, ...
        need = BACKEND_PACKAGES.get(backend, "an OpenGL backend for MuJoCo")
        detail = f"{type(exc).__name__}: {exc}".replace("\n", " ")
        raise RenderError(f"offscreen rendering failed with MUJOCO_GL={backend} ({detail}); install {need}") from None
    finally:
        env.close()
    return frames, outcomes


def write_video(frames: list[np.ndarray], out: Path, fps: int = 25) -> Path:
    """Write .mp4 (H.264 through imageio-ffmpeg) or .gif; a .png writes the first frame."""
    import imageio.v2 as imageio

    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".gif":
        small = [f[::2, ::2] for f in frames]  # half resolution keeps GIFs small; every frame kept
        imageio.mimsave(out, small, duration=1.0 / fps, loop=0)  # type: ignore[arg-type]
    elif out.suffix == ".mp4":
        imageio.mimsave(out, frames, fps=fps, macro_block_size=16)  # type: ignore[arg-type]
    elif out.suffix == ".png":
        imageio.imwrite(out, frames[0])
    else:
        raise RenderError(f"video must be .mp4, .gif or .png, got {out.name}")
    return out
