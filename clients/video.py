"""``seerl evaluate --video DIR``: one recorded episode per strategy (gymnasium's ``RecordVideo``).

Each strategy's video replays the first episode of its evaluation row: the env starts from seed
``SEED`` and request ``i`` carries the same seed as step ``i`` of the row
(:func:`seerl.episodes.request_seed` of the reset seed and the step), so the video shows the
episode whose return the table reports. The env is rebuilt from the bundle (Atari wrappers included) with
``render_mode="rgb_array"`` and checked against the bundle's spaces; the frames come from the
unwrapped env's renderer (full-colour Atari screens, MuJoCo's offscreen camera). RecordVideo
keeps an episode's frames in memory until it writes the file, hence ``max_steps``.
"""

from __future__ import annotations

import os
import re
import warnings
from pathlib import Path
from typing import Any

from clients.envs import env_spec_for, make_checked_env
from clients.evaluate import EvalConfig, RowPlan, plan_rows
from clients.remote import Backend
from seerl.episodes import request_seed

VIDEO_MAX_STEPS = 3_000  # env steps recorded per video, at most (frames are held in memory)
ALE_FPS = 60  # the Atari emulator's frame rate: one env step shows `frame_skip` of its frames
VIDEO_EXTRA = (
    "--video needs moviepy (gymnasium's RecordVideo writes with it): pip install 'seerl[video]'"
)


def prepare_headless_rendering() -> None:
    """Pick renderers that need no display, unless the user chose: SDL's dummy video driver
    (classic control draws with pygame) and EGL for MuJoCo (its default GLFW needs a window).
    Call before MuJoCo is imported: it reads ``MUJOCO_GL`` once."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("MUJOCO_GL", "egl")


def check_video_support() -> None:
    """A ``ValueError`` naming the extra to install when RecordVideo cannot write files."""
    try:
        import moviepy  # noqa: F401
    except ImportError:
        raise ValueError(VIDEO_EXTRA) from None


def video_name(row: str) -> str:
    """A file-name prefix for a row label (``member 3`` -> ``member-3``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", row).strip("-") or "row"


def _fps(spec: dict) -> int | None:
    for wrapper in spec["wrappers"]:  # the Atari wrappers (SB3's, or gymnasium's earlier)
        if "frame_skip" in wrapper["kwargs"]:
            return max(1, round(ALE_FPS / int(wrapper["kwargs"]["frame_skip"])))
    return None  # RecordVideo uses the env's render_fps


def record_episode(
    backend: Backend,
    info: dict,
    plan: RowPlan,
    config: EvalConfig,
    video_dir: Path,
    *,
    max_steps: int = VIDEO_MAX_STEPS,
) -> tuple[Path, float, int]:
    """Record one episode of ``plan`` from env seed ``config.seed``; (mp4 path, return, steps)."""
    from gymnasium.wrappers import RecordVideo

    spec = env_spec_for(info, config.env_id)
    prefix = video_name(plan.name)
    env: Any = make_checked_env(info, config.env_id, render_mode="rgb_array")
    with warnings.catch_warnings():
        # RecordVideo warns whenever the folder exists; one video per strategy shares DIR, and
        # a video of the same name is replaced on purpose (the help says so).
        warnings.filterwarnings("ignore", message=".*Overwriting existing videos")
        env = RecordVideo(
            env,
            video_folder=str(video_dir),
            episode_trigger=lambda episode: episode == 0,
            name_prefix=prefix,
            fps=_fps(spec),
            disable_logger=True,
        )
    limit = min(max_steps, config.max_episode_steps or max_steps)
    total, steps = 0.0, 0
    try:
        obs, _ = env.reset(seed=config.seed)
        done = False
        while not done and steps < limit:
            result = backend.act_batch(
                obs[None],
                strategy=plan.strategy,
                members=plan.members,
                seed=request_seed(config.seed, steps),
            )
            obs, reward, terminated, truncated, _ = env.step(result.actions[0])
            total, steps = total + float(reward), steps + 1
            done = bool(terminated or truncated)
    finally:
        env.close()  # writes the video of an episode cut short too
    path = video_dir / f"{prefix}-episode-0.mp4"
    if not path.is_file() or path.stat().st_size == 0:
        raise ValueError(f"recording {plan.name!r} wrote no video at {path}")
    return path, total, steps


def record_videos(
    backend: Backend,
    config: EvalConfig,
    video_dir: str | os.PathLike,
    *,
    max_steps: int = VIDEO_MAX_STEPS,
) -> list[dict]:
    """One video per strategy row of ``config`` into ``video_dir``; what each one shows."""
    check_video_support()
    out = Path(video_dir)
    out.mkdir(parents=True, exist_ok=True)
    info = backend.info()
    plans, _ = plan_rows(info, config)
    videos = []
    for plan in (p for p in plans if p.kind == "strategy"):
        path, episode_return, steps = record_episode(
            backend, info, plan, config, out, max_steps=max_steps
        )
        videos.append(
            {
                "name": plan.name,
                "strategy": plan.strategy,
                "path": str(path),
                "seed": config.seed,
                "return": episode_return,
                "steps": steps,
            }
        )
    return videos
