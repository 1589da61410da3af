"""SEERL training: cyclic cosine learning rate on base learners, snapshots, selection, export.

Run directory layout (the contract between training, selection and export; the names are defined
in ``seerl/rundir.py``)::

    RUN_DIR/
      config.json                 the full TrainConfig (env spec, algo, T, M, alpha0, seed, n_envs,
                                  hyperparameters, each setting's source: resolved_settings) and
                                  the SEERL version that wrote it
      progress.csv                SB3's CSV logger (time/total_timesteps, train/learning_rate, ...)
      snapshots/cycle-{i}/        i = 1..M, one per cycle end, each written atomically
        model.zip                 the learner's full SB3 state (trainer side only, never served)
        normalization.json        VecNormalize statistics at that moment (when used)
        snapshot.json             {"index": i-1, "cycle": i, "step": t, "train_return": ...,
                                  "lr": ..., "baseline": ..., "seed": the learner's seed (B1,
                                  B2: member i's), B2 also the member's "algo", B3 also
                                  "perturbation" (docs/baselines.md)}
      transitions.npz             the reservoir sample over the whole run: obs, actions, rewards,
                                  next_obs, dones (raw observations; each snapshot normalises them
                                  with its own statistics); compressed, stacked frames stored once
                                  (read it with trainer.snapshots.store.load_transitions)
      bundle/                     the exported bundle (seerl.bundle format)

Dependency direction: ``trainer`` imports ``seerl`` (never ``server`` or ``clients``). Inside,
one room per concern, each importing only the rooms below it: the modules here (config,
reservoir, envs, schedules, seeds, logs, types), then ``learners``, ``presets``, ``snapshots``,
``training``, ``selection``, ``importing``, ``experiments`` and ``cli`` (docs/architecture.md).
"""
