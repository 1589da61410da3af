"""Play an Atari game with a served SEERL ensemble over one WebSocket, frames sent as msgpack.

    seerl serve runs/pong/bundle --port 8000             # in one shell
    python clients/examples/atari_loop.py --url http://127.0.0.1:8000 --episodes 1

The env is rebuilt from the server's /info with the training wrappers (SB3's Atari preprocessing,
frame stack), so the policy sees the (4, 84, 84) uint8 frames it was trained on; it plays whole
games (all lives, FIRE pressed after each lost life where the game needs it) with unclipped
scores. msgpack sends each frame as raw bytes (28 KB) instead of a JSON list.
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
    parser.add_argument("--episodes", type=int, default=1, help="episodes to play")
    parser.add_argument(
        "--strategy",
        default=None,
        help="majority_vote or soft_vote over the selected members (default: the bundle's "
        "default answer, the decision's winner)",
    )
    parser.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="cut an episode here (default: the whole game, at most ALE's 108,000 frames)",
    )
    parser.add_argument("--seed", type=int, default=0, help="episode i starts from seed SEED + i")
    args = parser.parse_args()

    with SeerlClient(args.url, codec="msgpack") as client:
        env = make_checked_env(client.info())
        with client.session() as session:  # one connection for every step of every episode
            for episode in range(args.episodes):
                obs, _ = env.reset(seed=args.seed + episode)
                total, steps, done = 0.0, 0, False
                while not done and (args.max_steps is None or steps < args.max_steps):
                    result = session.act(obs, strategy=args.strategy, seed=steps)
                    obs, reward, terminated, truncated, _ = env.step(int(result.action))
                    total, steps, done = total + float(reward), steps + 1, terminated or truncated
                print(f"episode {episode}: score {total:.0f} in {steps} steps by "
                      f"{result.strategy} over members {result.members} "
                      f"(last agreement {result.agreement:.2f})")  # fmt: skip
        env.close()


if __name__ == "__main__":
    try:
        main()
    except (SeerlError, ValueError) as exc:  # server refused or unreachable, env does not fit
        print(f"{Path(__file__).name}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    except KeyboardInterrupt:
        raise SystemExit(130) from None
