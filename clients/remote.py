"""SB3-style policies over a served ensemble (:class:`RemotePolicy`) or a bundle (:class:`BundlePolicy`).

Both have ``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, None)``
for a single observation or a vectorised batch, so Stable-Baselines3's ``evaluate_policy`` and
other gymnasium tooling drive an ensemble unchanged::

    from stable_baselines3.common.evaluation import evaluate_policy
    mean, std = evaluate_policy(RemotePolicy("http://127.0.0.1:8000"), env, n_eval_episodes=10)
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from clients.client import ActBatchResult, ActOptions, SeerlClient
from clients.local import LocalEnsemble
from seerl.spaces import BoxSpace, space_from_json

if TYPE_CHECKING:
    from typing import Unpack


class Backend(Protocol):
    """What answers act requests: a :class:`SeerlClient` or a :class:`LocalEnsemble`."""

    def info(self) -> dict: ...

    def act_batch(self, observations: Any, **opts: Unpack[ActOptions]) -> ActBatchResult: ...


class EnsemblePolicy:
    """``predict`` over any :class:`Backend`, with a fixed strategy, members and params.

    ``seed`` (optional) makes vote tie breaks reproducible: call k uses ``seed + k``.
    """

    def __init__(
        self,
        backend: Backend,
        *,
        strategy: str | None = None,
        members: Sequence[int] | None = None,
        params: dict | None = None,
        seed: int | None = None,
    ) -> None:
        self.backend = backend
        self.info = backend.info()
        self.strategy = strategy  # None: the backend's default answer (the decision's)
        self.members = None if members is None else [int(k) for k in members]
        self.params = params
        self.seed, self._calls = seed, 0
        self.episode: str | None = None  # the open episode under strategy auto (ReportingEnv)
        self._obs_space = space_from_json(self.info["observation_space"])
        self._action_space = space_from_json(self.info["action_space"])
        self.last_agreement: np.ndarray | None = None  # (N,) of the last predict call

    @property
    def observation_space(self):
        """The observation space as a gymnasium space (SB3 tooling reads it)."""
        from clients.envs import to_gym_space

        return to_gym_space(self.info["observation_space"])

    @property
    def action_space(self):
        from clients.envs import to_gym_space

        return to_gym_space(self.info["action_space"])

    def _is_single(self, obs: np.ndarray) -> bool:
        shape = self._obs_space.shape if isinstance(self._obs_space, BoxSpace) else ()
        return tuple(obs.shape) == tuple(shape)

    def act_batch(self, observations: Any, **opts: Unpack[ActOptions]) -> ActBatchResult:
        """The backend's answer with this policy's strategy, members, params and seed, unless
        ``opts`` names them."""
        request: ActOptions = {
            "strategy": self.strategy,
            "members": self.members,
            "params": self.params,
        }
        request.update(opts)
        if request.get("seed") is None and self.seed is not None:
            request["seed"] = self.seed + self._calls
        self._calls += 1
        if self.episode is not None:  # a SeerlClient: the step belongs to that episode
            return self.backend.act_batch(observations, episode=self.episode, **request)  # type: ignore[call-arg]
        return self.backend.act_batch(observations, **request)

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """SB3's signature: one observation -> one action, a batch (N, ...) -> (N, ...) actions.

        ``state`` and ``episode_start`` exist for recurrent policies and are ignored here.
        """
        obs = np.asarray(observation)
        single = self._is_single(obs)
        batch = obs[None] if single else obs
        result = self.act_batch(batch, deterministic=deterministic)
        self.last_agreement = result.agreement
        return (result.actions[0] if single else result.actions), None


class RemotePolicy(EnsemblePolicy):
    """An SB3-style policy answered by a SEERL server (a URL or a :class:`SeerlClient`).

    ``local=True``: the server's ensemble is fetched once as an ONNX graph (``GET /model.onnx``)
    and ``predict`` runs it in this process with ONNX Runtime, fetching it again when the
    server's bundle changes (checked every ``refresh_s`` seconds); see :class:`SeerlClient`.

    ``report_returns=True`` (strategy ``auto``, docs/auto.md): step the env through
    ``policy.reporting(env)``; each of its episodes is one ``auto`` episode whose return is
    reported at its end with ``feedback_token`` (or ``SEERL_FEEDBACK_TOKEN``). Local acting is
    outside that loop, so the two do not combine.
    """

    def __init__(
        self,
        url_or_client: str | SeerlClient,
        strategy: str | None = None,
        members: Sequence[int] | None = None,
        *,
        codec: str = "json",
        params: dict | None = None,
        seed: int | None = None,
        local: bool = False,
        refresh_s: float = 1.0,
        report_returns: bool = False,
        **client_kwargs: Any,
    ) -> None:
        if report_returns and local:
            raise ValueError(
                "report_returns=True reports to the server's strategy auto, which local=True "
                "acting bypasses: choose one"
            )
        self.report_returns = report_returns
        if isinstance(url_or_client, SeerlClient):
            self.client, self._owns_client = url_or_client, False
            if local and self.client.local is None:
                raise ValueError("local=True needs a client made with SeerlClient(url, local=True)")
        else:
            self.client = SeerlClient(
                url_or_client, codec=codec, local=local, refresh_s=refresh_s, **client_kwargs
            )
            self._owns_client = True
        super().__init__(self.client, strategy=strategy, members=members, params=params, seed=seed)
        if self.client.local is not None:  # fetched now, so the first predict pays no download
            self.client.local.policy(self.strategy, self.members, self.params)

    def reporting(self, env: Any) -> Any:
        """``env`` wrapped so that each episode is reported to the server (``report_returns``);
        one env at a time: an episode is one id."""
        if not self.report_returns:
            raise ValueError("reporting() needs RemotePolicy(..., report_returns=True)")
        from clients.feedback import ReportingEnv

        return ReportingEnv(env, self)

    def close(self) -> None:
        if self._owns_client:
            self.client.close()

    def __enter__(self) -> RemotePolicy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class BundlePolicy(EnsemblePolicy):
    """The same policy in-process from a bundle directory (no server), via the core's ensemble.

    ``load`` chooses the loaded members like ``seerl serve --members``: "selected" or "all".
    """

    def __init__(
        self,
        bundle_dir: str | os.PathLike,
        strategy: str | None = None,
        members: Sequence[int] | None = None,
        *,
        load: str | Iterable[int] = "selected",
        params: dict | None = None,
        seed: int | None = None,
    ) -> None:
        self.local = LocalEnsemble(bundle_dir, members=load)
        super().__init__(self.local, strategy=strategy, members=members, params=params, seed=seed)

    def close(self) -> None:
        """Nothing to release; here so both policies can be closed alike."""
