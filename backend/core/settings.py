"""All configuration in one pydantic ``BaseSettings`` (environment ``REHABLOOP_*`` and an optional ``.env``)."""

from __future__ import annotations

import os
import secrets
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

PROJECT_ROOT = Path(__file__).resolve().parents[2]
DeviceMode = Literal["sim", "real"]


#: the default device mode of every station kind
_ALL_SIMULATED: dict[str, DeviceMode] = {"bench": "sim", "ndt": "sim", "lokomat": "sim", "lokomat_vo2": "sim"}


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="REHABLOOP_", env_file=".env", extra="ignore")

    var_dir: Path = Field(default=PROJECT_ROOT / "var", description="where the database, secret key and logs live")
    database_url: str = Field(default="", description="SQLAlchemy URL; default sqlite file var/rehabloop.db")
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)

    #: device mode per station kind; everything simulated unless configured otherwise
    stations: dict[str, DeviceMode] = Field(default_factory=lambda: _ALL_SIMULATED.copy())

    secret_key: str = Field(default="", description="generated and kept under var/ on first run")
    session_idle_timeout_s: int = Field(default=30 * 60, ge=60, le=24 * 3600)
    session_absolute_timeout_s: int = Field(default=12 * 3600, ge=300, le=7 * 24 * 3600)
    display_token_lifetime_s: int = Field(default=4 * 3600, ge=60, le=48 * 3600)
    login_max_failures: int = Field(default=5, ge=1, le=100)
    login_window_s: int = Field(default=300, ge=10, le=86400)
    max_body_bytes: int = Field(default=20 * 1024 * 1024, ge=1024)
    cookie_secure: bool = False  # set true behind TLS
    #: failed logins per client address (any username) in ``login_window_s`` before that client is refused
    login_max_failures_per_client: int = Field(default=20, ge=1, le=10_000)
    #: reverse proxies whose X-Forwarded-For (and X-Forwarded-Proto) is believed: addresses or networks, comma
    #: separated or a JSON list (``REHABLOOP_TRUSTED_PROXIES=127.0.0.1,10.0.0.0/8``); empty: the peer address is
    #: the client, whatever the headers say
    trusted_proxies: Annotated[list[str], NoDecode] = Field(default_factory=list)

    #: live stream coalescing (frames per second per client, at most)
    live_max_fps: float = Field(default=30.0, gt=0, le=60)
    #: recorder batch window; kill -9 loses at most this much of the time series
    record_batch_s: float = Field(default=0.5, gt=0, le=1.0)

    #: realtime sessions run in a child process ("process", measured: bench/bench_loop_lateness.py) or in a
    #: thread of the web process ("thread": simpler to debug, misses deadlines under load)
    realtime_runner: Literal["process", "thread"] = "process"
    #: SCHED_FIFO priority of a session process's loop (its helper threads run one below); the top one by default,
    #: measured: docs/realtime_loop.md.  Lower it where other real-time processes must come first.
    realtime_priority: int = Field(default=99, ge=2, le=99)
    #: keep one warm session process waiting (imports done), so that Start answers with data in well under a
    #: second (``backend/services/process_runner.py`` SparePool; ``python -m bench.bench_session_start``)
    spare_session_process: bool = True

    #: database pool: sized above the request concurrency (a request may hold two connections) plus the
    #: background writers; a checkout that waits longer than ``db_pool_timeout_s`` answers 503 with Retry-After
    db_pool_size: int = Field(default=40, ge=1, le=500)
    db_max_overflow: int = Field(default=10, ge=0, le=500)
    db_pool_timeout_s: float = Field(default=3.0, gt=0, le=60)
    #: worker threads for blocking request handlers (anyio's default is 40); a reserve above ``api_max_concurrent``
    #: keeps /health and the WebSocket handshakes served while the admitted requests use theirs
    api_threads: int = Field(default=16, ge=4, le=512)
    #: HTTP requests handled at once; more wait in a bounded queue, and are answered 503 with Retry-After when the
    #: queue is full or after ``api_queue_timeout_s`` (``/estop`` and ``/health`` never wait here).  Few: on two
    #: cores more Python threads add no throughput, only GIL convoys that delay the event loop (and the e-stop)
    api_max_concurrent: int = Field(default=8, ge=1, le=512)
    api_max_queued: int = Field(default=400, ge=0, le=100_000)
    api_queue_timeout_s: float = Field(default=1.0, gt=0, le=60)
    #: validated login tokens are trusted from memory this long before the database is read again (logout,
    #: revocation and user changes through the service invalidate at once; this bounds out-of-process changes)
    auth_cache_ttl_s: float = Field(default=5.0, ge=0, le=300)
    #: the sliding idle clock is written to the database in batches this often (off the request path)
    auth_touch_flush_s: float = Field(default=5.0, gt=0, le=60)
    #: per client address, on the expensive routes (limits syntax, e.g. "30/minute"): control design, gait
    #: analysis, sample exports; and session creation.  429 with Retry-After beyond it.
    rate_limit_expensive: str = "30/minute"
    rate_limit_session_create: str = "60/minute"

    viser_host: str = "127.0.0.1"
    viser_port: int = Field(default=8081, ge=1, le=65535)
    viser_enabled: bool = True

    @field_validator("trusted_proxies", mode="before")
    @classmethod
    def _proxy_list(cls, v: object) -> object:
        """``"a, b"`` or ``'["a", "b"]'`` -> ``["a", "b"]``; each an IP address or network (checked here)."""
        import ipaddress
        import json

        if isinstance(v, str):
            v = json.loads(v) if v.strip().startswith("[") else [p for p in v.split(",")]
        if isinstance(v, list):
            v = [str(p).strip() for p in v if str(p).strip()]
            for p in v:
                try:
                    ipaddress.ip_network(p, strict=False)
                except ValueError:
                    raise ValueError(f"not an IP address or network: {p!r}") from None
        return v

    @field_validator("host", "viser_host")
    @classmethod
    def _loopback_default_warning(cls, v: str) -> str:
        return v.strip()

    @field_validator("rate_limit_expensive", "rate_limit_session_create")
    @classmethod
    def _rate_limit_syntax(cls, v: str) -> str:
        from limits import parse

        try:
            parse(v)
        except ValueError as exc:
            raise ValueError(f"not a rate limit such as '30/minute': {exc}") from None
        return v

    @model_validator(mode="after")
    def _thread_reserve(self) -> "Settings":
        if self.api_threads <= self.api_max_concurrent:
            raise ValueError("api_threads must be above api_max_concurrent (a reserve for /health and handshakes)")
        return self

    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        self.var_dir.mkdir(parents=True, exist_ok=True)
        return f"sqlite:///{self.var_dir / 'rehabloop.db'}"

    def resolved_secret_key(self) -> str:
        """The configured secret, else one generated once and kept in ``var/secret_key`` (mode 0600)."""
        if self.secret_key:
            return self.secret_key
        self.var_dir.mkdir(parents=True, exist_ok=True)
        path = self.var_dir / "secret_key"
        if not path.exists():
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w") as fh:
                fh.write(secrets.token_urlsafe(48))
        return path.read_text().strip()


@lru_cache
def get_settings() -> Settings:
    return Settings()
