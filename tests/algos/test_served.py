"""Each learner written here trains, selects, exports a bundle, and the server answers /act from it."""

import numpy as np
import pytest

from seerl.bundle import load_bundle
from tests.server.conftest import serve_in_process
from tests.trainer.helpers import tiny_config
from trainer.selection.select import select_and_export
from trainer.snapshots.store import list_snapshots, load_snapshot_model
from trainer.training.train import train


@pytest.mark.parametrize("algo", ["rainbow", "acer", "acktr"])
def test_tiny_run_is_served(tmp_path, algo):
    run_dir = tmp_path / algo
    train(tiny_config(algo, timesteps=600, cycles=2), run_dir)
    bundle_dir = select_and_export(run_dir, members=2, out_dir=run_dir / "bundle", progress=False)
    bundle = load_bundle(bundle_dir)
    obs = np.random.default_rng(0).normal(size=(6, 4)).astype(np.float32) * 0.1
    with serve_in_process(bundle_dir) as client:
        info = client.get("/info").json()
        assert info["algorithm"]["name"] == algo
        answer = client.post(
            "/act",
            json={
                "observations": obs.tolist(),
                "strategy": "majority_vote",
                "return_members": True,
            },
        ).json()
    assert answer["bundle"] == bundle.id
    # each served member acts like the learner's own greedy policy at that snapshot
    for row, index in enumerate(answer["members"]):
        cycle = next(r["cycle"] for r in list_snapshots(run_dir) if r["index"] == index)
        model, _ = load_snapshot_model(run_dir, cycle)
        expected, _ = model.predict(obs, deterministic=True)
        assert answer["member_actions"][row] == expected.tolist()
    assert all(a in (0, 1) for a in answer["actions"])
