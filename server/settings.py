"""Server configuration: typed settings from flags and ``SEERL_``-prefixed environment variables.

``seerl serve`` turns its flags into these variables so that every uvicorn worker builds the same
app from ``create_app()``; tests pass a :class:`ServerSettings` directly.
"""

from __future__ import annotations

import hmac
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

MiB = 1024 * 1024
FLOAT32_MAX = 3.4028234663852886e38  # observations are served as float32


class ServerSettings(BaseSettings):
    """Everything the server reads at start-up; each field is also ``SEERL_<NAME>`` in the env."""

    model_config = SettingsConfigDict(env_prefix="SEERL_", extra="ignore", frozen=True)

    bundle: Path | None = Field(
        default=None, description="bundle directory; None serves the embedded default bundle"
    )
    host: str = Field(default="127.0.0.1", description="interface to listen on")
    port: int = Field(default=8000, ge=0, le=65535, description="TCP port")
    workers: int = Field(default=1, ge=1, description="uvicorn worker processes")
    strategy: str | None = Field(
        default=None, description="default strategy; None takes the bundle's default_strategy"
    )
    members: Literal["selected", "all"] = Field(
        default="selected", description="load the selected members or every member of the bundle"
    )
    backend: Literal["auto", "torch", "onnx"] = Field(
        default="auto",
        description="what runs the members' fused forward: torch, or ONNX Runtime on the same "
        "stack exported to ONNX at load (extra 'onnx'; faster on CPU, benchmarks/README.md); "
        "auto: onnx when the extra is installed, else torch. Strategies stay per request",
    )
    token: SecretStr | None = Field(
        default=None, description="bearer token of /admin/*; without one the admin routes are off"
    )
    api_key: SecretStr | None = Field(
        default=None, description="when set, /act, /act/ws and /info need the X-API-Key header"
    )
    max_body_bytes: int = Field(
        default=4 * MiB,
        ge=1024,
        description="largest request body (or WebSocket message); 413 beyond",
    )
    linger_s: float = Field(
        default=2.0,
        ge=0.0,
        le=60.0,
        description="after an answer sent before the body was read (413, 400, 503): keep reading "
        "and discarding the body this long before closing, so clients that write it all first "
        "still read the answer (RFC 9112 section 9.6)",
    )
    linger_max_bytes: int = Field(
        default=64 * MiB, ge=0, description="most body bytes discarded in such a lingering close"
    )
    max_batch: int = Field(default=1024, ge=1, description="most observations in one request")
    max_observation_abs: float = Field(
        default=1e12,
        gt=0.0,
        le=FLOAT32_MAX,
        description="largest magnitude of an observation value; 422 beyond (a float32 forward "
        "overflows to NaN long before float32's own limit)",
    )
    max_concurrency: int = Field(
        default=64, ge=1, description="requests processed at once; 503 + Retry-After beyond"
    )
    retry_after_s: int = Field(default=1, ge=0, description="Retry-After of a 503 when full")
    batching: bool = Field(
        default=True, description="micro-batch concurrent requests into one stacked forward"
    )
    batch_window_ms: float = Field(
        default=1.0,
        ge=0.0,
        le=100.0,
        description="how long a micro-batch waits for more requests while others are in flight",
    )
    batch_max_observations: int = Field(
        default=256, ge=1, description="most observations gathered into one micro-batch"
    )
    inline_forward_max_elements: int = Field(
        default=4096,
        ge=0,
        description="MLP forwards of at most this many input numbers run on the event loop "
        "(cheaper than a thread hop); larger ones and CNNs run in a worker thread; 0: always thread",
    )
    torch_threads: int = Field(
        default=1, ge=1, description="torch intra-op threads (1 is fastest for small MLPs)"
    )
    drain_timeout_s: float = Field(
        default=30.0, ge=0.0, description="graceful shutdown: wait this long for in-flight requests"
    )
    default_answer: Literal["decision", "auto"] = Field(
        default="decision",
        description="what a request naming neither strategy nor members gets: the decision's "
        "winner, or 'auto' (an /act body with an `episode` id, or a WebSocket session, is served "
        "by the candidate the conservative bandit assigned it; needs feedback_token)",
    )
    feedback_token: SecretStr | None = Field(
        default=None,
        description="bearer token of POST /episodes/{id} (reported returns), distinct from the "
        "admin token; without one strategy 'auto' is off",
    )
    auto_state: Path | None = Field(
        default=None,
        description="directory of the auto episodes' SQLite log (shared by the processes that "
        "serve it); None: $XDG_STATE_HOME/seerl (~/.local/state/seerl)",
    )
    auto_alpha: float = Field(
        default=0.05,
        ge=0.0,
        lt=1.0,
        description="auto's conservative budget: its cumulative return stays >= (1 - alpha) x "
        "always serving the decision's winner",
    )
    auto_floor: float | Literal["worst", "none"] = Field(
        default="worst",
        description="the return that counts as earning nothing in auto's budget, which is alpha "
        "x the winner's lead over it: 'worst' (the lowest mean the decision measured), 'none' "
        "(0: the budget is alpha x the winner's cumulative return) or a number",
    )
    auto_rank_by: Literal["mean", "cvar10"] = Field(
        default="mean",
        description="what auto ranks candidates by: the mean return, or the mean of the worst "
        "10 percent of episodes",
    )
    auto_episode_ttl_s: float = Field(
        default=3600.0, gt=0.0, description="an auto episode not reported this long after it "
        "opened expires (its report is then a 404)"
    )  # fmt: skip
    auto_reports_per_minute: float = Field(
        default=120.0, gt=0.0, description="reports a client (its address) may make per minute; "
        "429 beyond"
    )  # fmt: skip
    auto_return_bound: float | None = Field(
        default=None,
        gt=0.0,
        description="largest |return| a report may claim; None: 10x the largest the bundle's "
        "decision measured",
    )
    access_log: bool = Field(default=True, description="uvicorn access log")
    log_level: str = Field(default="info", description="uvicorn log level")

    @model_validator(mode="after")
    def _feedback_token_is_its_own(self) -> ServerSettings:
        feedback, admin = self.feedback_token_bytes(), self.token_bytes()
        if feedback is not None and admin is not None and hmac.compare_digest(feedback, admin):
            raise ValueError("the feedback token must differ from the admin token")
        if self.default_answer == "auto" and feedback is None:
            raise ValueError(
                "--default auto learns from reported returns, which need a feedback token: "
                "give --feedback-token (SEERL_FEEDBACK_TOKEN)"
            )
        return self

    def feedback_token_bytes(self) -> bytes | None:
        """The feedback token, or None when reports (and so strategy 'auto') are off."""
        return self.feedback_token.get_secret_value().encode() if self.feedback_token else None

    def token_bytes(self) -> bytes | None:
        """The admin token, or None when admin routes are off (unset or empty)."""
        return self.token.get_secret_value().encode() if self.token else None

    def api_key_bytes(self) -> bytes | None:
        """The API key, or None when /act needs none (unset or empty)."""
        return self.api_key.get_secret_value().encode() if self.api_key else None
