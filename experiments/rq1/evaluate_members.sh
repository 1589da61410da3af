#!/usr/bin/env bash
# Per-strategy and per-member evaluation of the SEERL runs of experiments/rq1/cartpole_a2c.toml:
# every strategy over the 3 selected members, each selected member alone, the last snapshot, on
# the grid's 20 episode seeds (10000..10019). Run from the repo root after the grid:
#   bash experiments/rq1/evaluate_members.sh runs/rq1-cartpole   # writes experiments/rq1/members_seed*.json
set -euo pipefail
out=${1:-runs/rq1-cartpole}
for seed in 0 1 2; do
  run="$out/CartPole-v1__a2c__seerl__seed$seed"
  if [[ ! -d "$run/bundle" ]]; then
    echo "error: $run/bundle not found; expected the --out directory of" \
      "'seerl experiment experiments/rq1/cartpole_a2c.toml --out $out'" >&2
    exit 2
  fi
  .venv/bin/seerl evaluate --bundle "$run/bundle" --episodes 20 --seed 10000 \
    --n-envs 4 --quiet --json "experiments/rq1/members_seed$seed.json"
done
