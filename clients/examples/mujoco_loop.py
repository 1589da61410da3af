"""Drive a MuJoCo env (or any box-action env) with a served SEERL ensemble.

    seerl serve runs/halfcheetah/bundle --port 8000      # in one shell
    python clients/examples/mujoco_loop.py --url http://127.0.0.1:8000 --episodes 3

The env is rebuilt from the server's /info (same id, kwargs and wrappers as training), and each
step asks POST /act for the ensemble's action under the chosen strategy.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from clients.client import SeerlClient, SeerlError
from clients.envs import make_checked_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="the seerl server")
    parser.add_argument("--episodes", type=int, default=3, help="episodes to run")
    parser.add_argument(
        "--strategy", default=None, help="e.g. average, density (default: server's)"
    )
    parser.add_argument("--seed", type=int, default=0, help="episode i starts from seed SEED + i")
    args = parser.parse_args()

    with SeerlClient(args.url, codec="msgpack") as client:
        info = client.info()
        env = make_checked_env(info)
        print(
            f"bundle {info['bundle']} on {info['env']['id']}, members {[m['index'] for m in info['members']]}"
        )
        for episode in range(args.episodes):
            obs, _ = env.reset(seed=args.seed + episode)
            total, steps, agreement, done = 0.0, 0, 0.0, False
            while not done:
                result = client.act(obs, strategy=args.strategy)
                obs, reward, terminated, truncated, _ = env.step(result.action)
                total, steps, agreement = (
                    total + float(reward),
                    steps + 1,
                    agreement + result.agreement,
                )
                done = terminated or truncated
            print(f"episode {episode}: return {total:.1f} in {steps} steps, "
                  f"strategy {result.strategy}, mean agreement {agreement / steps:.3f}")  # fmt: skip
        env.close()


if __name__ == "__main__":
    try:
        main()
    except (SeerlError, ValueError) as exc:  # server refused or unreachable, env does not fit
        print(f"{Path(__file__).name}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    except KeyboardInterrupt:
        raise SystemExit(130) from None
