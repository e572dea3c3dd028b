"""An evaluated episode as an MP4 for a slide: gymnasium's RecordVideo around
an rfsr environment rendering ``rgb_array`` frames (the staging drawing), the
shipped policy acting. Needs moviepy (``pip install "rfsr[video]"``)::

    python python/examples/record_video.py --policy tumbling --out videos [--seed 0] [--fps 60]

Writes ``videos/rfsr-episode-0.mp4``. One frame per step; ``--fps`` sets the
playback rate (the default plays in real time: 1 / physics.dt frames a
second). The test suite runs ``record`` (python/tests/test_deploy.py).
"""

import argparse
from pathlib import Path
from typing import Optional

from gymnasium.wrappers import RecordVideo

import rfsr


def record(policy: str, config: str, out: Path, seed: int = 0, fps: Optional[int] = None) -> dict:
    """Records one deterministic episode of ``policy`` on ``config`` into
    ``out``; returns its steps and success."""
    env = rfsr.Env(config, seed=seed, render_mode="rgb_array")
    if fps is not None:
        env.metadata = {**env.metadata, "render_fps": fps}
    env = RecordVideo(env, str(out), name_prefix="rfsr", episode_trigger=lambda _: True, disable_logger=True)
    act = rfsr.Policy.load(policy)
    obs, _ = env.reset(seed=seed)
    steps, done, info = 0, False, {}
    while not done:
        obs, _, terminated, truncated, info = env.step(act(obs))
        steps += 1
        done = terminated or truncated
    env.close()
    return {"steps": steps, "success": bool(info["is_success"])}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="paper", help="a shipped policy's name or a checkpoint file")
    p.add_argument("--config", help="the config (default: the shipped config of the policy's name)")
    p.add_argument("--out", type=Path, default=Path("videos"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fps", type=int)
    a = p.parse_args()
    r = record(a.policy, a.config or a.policy, a.out, a.seed, a.fps)
    print(f"{r['steps']} steps, success {r['success']}: {a.out}/rfsr-episode-0.mp4")


if __name__ == "__main__":
    main()
