"""Offscreen videos of a policy's deterministic episodes, with the goal visible and a caption.

MuJoCo renders headless through EGL (Mesa works on a CPU-only machine); set
``MUJOCO_GL=osmesa`` to use OSMesa instead. Frames: one per env step, so a
video has ``episodes x T`` frames; each episode's frames carry its outcome.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from herkit.policy import Policy

BACKEND_PACKAGES = {
    "egl": "libegl1 and libgl1-mesa-dri (Debian: apt-get install libegl1 libgl1-mesa-dri)",
    "osmesa": "libosmesa6 (Debian: apt-get install libosmesa6)",
    "glfw": "a display (GLFW needs X11); headless, use MUJOCO_GL=egl",
}


class RenderError(RuntimeError):
    """Rendering is not possible here (missing backend) or the output is unsupported (user-facing)."""


def _caption(frame: np.ndarray, text: str, ok: bool) -> np.ndarray:
    from PIL import Image, ImageDraw

    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    width = max(8 * len(text), 120)
    draw.rectangle([0, 0, width, 22], fill=(0, 0, 0))
    draw.text((6, 5), text, fill=(120, 255, 120) if ok else (255, 140, 140))
    return np.asarray(image)


def render_episodes(policy: Policy, episodes: int, seed: int = 0) -> tuple[list[np.ndarray], list[bool]]:
    """Frames of ``episodes`` deterministic episodes and their success (is_success at the last step)."""
    from herkit.envs import make_env

    backend = os.environ.setdefault("MUJOCO_GL", "egl")
    env = make_env(policy.env_id, render_mode="rgb_array", fast_obs=True)
    rng = np.random.default_rng([seed, 0xF11A])
    frames: list[np.ndarray] = []
    outcomes: list[bool] = []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=int(rng.integers(0, 2**31 - 1)))
            episode_frames, success = [], False
            horizon = env.spec.max_episode_steps if env.spec else 50
            for _ in range(horizon or 50):
                obs, _, _, _, info = env.step(policy(obs))
                frame = env.render()
                if frame is None:
                    raise RenderError(f"{policy.env_id} returned no frame in rgb_array mode")
                episode_frames.append(np.asarray(frame))
                success = bool(info.get("is_success", 0.0))
            text = f"{policy.env_id}  episode {i + 1}/{episodes}: {'success' if success else 'failure'}"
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
