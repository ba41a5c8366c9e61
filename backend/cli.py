"""The ``rehabloop`` command line: serve, migrate, create-user, simulate (API_CONTRACT.md), device-emulator."""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any, Sequence


def _settings(db: str | None, host: str | None = None, port: int | None = None):  # noqa: ANN202
    from backend.core.settings import Settings

    overrides: dict[str, Any] = {}
    if db:
        overrides["database_url"] = db
    if host:
        overrides["host"] = host
    if port:
        overrides["port"] = port
    return Settings(**overrides)


def cmd_migrate(args: argparse.Namespace) -> int:
    from backend.storage.migrate import upgrade_to_head

    settings = _settings(args.db)
    upgrade_to_head(settings.resolved_database_url())
    print(f"database at head: {settings.resolved_database_url()}")
    return 0


def ensure_first_admin(settings) -> tuple[str, str] | None:  # noqa: ANN001
    """On an empty user table create ``admin`` with a random password (printed once by ``serve``)."""
    from sqlalchemy import func, select

    from backend.core.database import make_engine, make_session_factory
    from backend.core.security import hash_password, random_password
    from backend.storage.models import User

    engine = make_engine(settings.resolved_database_url())
    try:
        with make_session_factory(engine)() as db:
            if db.scalar(select(func.count()).select_from(User)):
                return None
            password = random_password()
            db.add(User(username="admin", password_hash=hash_password(password), role="admin"))
            db.commit()
            return "admin", password
    finally:
        engine.dispose()


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from backend.api.app import create_app
    from backend.storage.migrate import upgrade_to_head

    settings = _settings(args.db, args.host, args.port)
    upgrade_to_head(settings.resolved_database_url())
    first = ensure_first_admin(settings)
    url = f"http://{settings.host}:{settings.port}/"
    print("=" * 64)
    print(f"RehabLoop {_version()} - dashboard at {url}  (API docs at {url}docs)")
    print(f"database: {settings.resolved_database_url()}")
    print(f"stations: {', '.join(f'{k}={v}' for k, v in sorted(settings.stations.items()))}")
    if first:
        print(f"first run: created user '{first[0]}' with password  {first[1]}")
        print("           (shown once; create named users and change it)")
    print("=" * 64, flush=True)
    uvicorn.run(create_app(settings), **uvicorn_options(settings))
    return 0


#: uvicorn's WebSocket options of ``serve`` (see :func:`uvicorn_options`), for the servers the benches and the
#: browser tests run in-process
WS_OPTIONS: dict[str, Any] = {"ws_max_size": 1 << 20, "ws_per_message_deflate": False}


def uvicorn_options(settings) -> dict[str, Any]:  # noqa: ANN001
    """How ``serve`` runs uvicorn.  ``proxy_headers=False``: uvicorn would otherwise take the client address and
    scheme from X-Forwarded-For/-Proto of any peer on loopback (its default ``forwarded_allow_ips``), and every local
    process could forge the audit log's client; the service reads them itself, only from
    ``REHABLOOP_TRUSTED_PROXIES`` (``backend.api.deps.client_of``).

    ``ws_per_message_deflate=False``: browsers offer permessage-deflate, and uvicorn would then compress every live
    frame once for every viewer on its event loop (1.8-2.5x the event loop's CPU per frame with 20 viewers, issue
    19, ``bench/bench_ws_latency.py``); the frames are a few kB of JSON at 30 per second, on loopback or a clinic's
    network."""
    return {"host": settings.host, "port": settings.port, "log_level": "info", "proxy_headers": False,
            **WS_OPTIONS}


def _version() -> str:
    from backend import __version__

    return __version__


def cmd_create_user(args: argparse.Namespace) -> int:
    from sqlalchemy import select

    from backend.core.database import make_engine, make_session_factory
    from backend.core.security import hash_password
    from backend.storage.migrate import upgrade_to_head
    from backend.storage.models import User

    if args.password_stdin or not sys.stdin.isatty():
        password = sys.stdin.readline().rstrip("\n")
    else:
        import getpass

        password = getpass.getpass("password: ")
    # the API's own schema: the same whitespace handling (stripped, as at login) and the same rules
    from pydantic import ValidationError

    from backend.api.schemas.auth import UserIn

    try:
        new = UserIn(username=args.name, password=password, role=args.role)
    except ValidationError as exc:
        for e in exc.errors():
            print(f"error: {'.'.join(map(str, e['loc']))}: {e['msg']}", file=sys.stderr)
        return 2
    password = new.password
    settings = _settings(args.db)
    upgrade_to_head(settings.resolved_database_url())
    engine = make_engine(settings.resolved_database_url())
    with make_session_factory(engine)() as db:
        if db.scalar(select(User).where(User.username == args.name)) is not None:
            print(f"error: user {args.name} exists", file=sys.stderr)
            return 2
        db.add(User(username=args.name, password_hash=hash_password(password), role=args.role))
        db.commit()
    engine.dispose()
    print(f"created {args.role} {args.name}")
    return 0


def _parse_param(items: Sequence[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise SystemExit(f"error: --param needs KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def cmd_simulate(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from backend.services.simulate import simulate_session

    settings = _settings(args.db)
    try:
        result = simulate_session(settings, args.protocol, preset=args.preset, params=_parse_param(args.param),
                                  seed=args.seed, patient_code=args.patient)
    except ValidationError as exc:
        for err in exc.errors(include_url=False):
            print(f"error: param {'.'.join(map(str, err['loc']))}: {err['msg']}", file=sys.stderr)
        return 2
    except (ValueError, KeyError) as exc:
        print(f"error: {exc.args[0] if exc.args else exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result, indent=2, default=str))
    else:
        print(f"session {result['session_id']} {result['state']} ({result['protocol']}, preset "
              f"{result['preset']}, seed {result['seed']}) in {result['wall_s']:.2f} s wall")
    return 0 if result["state"] == "completed" else 1


def cmd_device_emulator(args: argparse.Namespace) -> int:
    """A simulated station behind LSL, as a device app (sim_devices/emulator.py, docs/device_apps.md)."""
    from sim_devices.emulator import main as emulator_main
    from sim_devices.emulator_faults import faults_from_args

    try:
        return emulator_main(args.kind, args.preset, args.seed, name=args.name, faults=faults_from_args(args),
                             time_scale=args.time_scale, duration_s=args.duration, tick_ms=args.tick_ms,
                             safe_after_ms=args.safe_after_ms)
    except (ValueError, KeyError) as exc:
        print(f"error: {exc.args[0] if exc.args else exc}", file=sys.stderr)
        return 2


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rehabloop", description="RehabLoop rehabilitation session service")
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("serve", help="migrate and start the service")
    s.add_argument("--host", default=None)
    s.add_argument("--port", type=int, default=None)
    s.add_argument("--db", default=None, help="SQLAlchemy URL")
    s.set_defaults(fn=cmd_serve)
    m = sub.add_parser("migrate", help="Alembic upgrade to head")
    m.add_argument("--db", default=None)
    m.set_defaults(fn=cmd_migrate)
    c = sub.add_parser("create-user", help="create a user (password from stdin)")
    c.add_argument("name")
    c.add_argument("--role", required=True, choices=["admin", "clinician", "researcher"])
    c.add_argument("--password-stdin", action="store_true")
    c.add_argument("--db", default=None)
    c.set_defaults(fn=cmd_create_user)
    sim = sub.add_parser("simulate", help="run one whole session in fast simulated time")
    sim.add_argument("protocol")
    sim.add_argument("--preset", default=None)
    sim.add_argument("--param", action="append", default=[], metavar="KEY=VALUE")
    sim.add_argument("--seed", type=int, default=None)
    sim.add_argument("--patient", default=None, help="patient code (default: one per preset, created if missing)")
    sim.add_argument("--db", default=None)
    sim.add_argument("--json", action="store_true")
    sim.set_defaults(fn=cmd_simulate)
    emu = sub.add_parser("device-emulator", help="a simulated station behind LSL outlets, as a device app")
    emu.add_argument("kind")
    emu.add_argument("--preset", required=True)
    emu.add_argument("--seed", type=int, default=0)
    emu.add_argument("--name", default=None, help="the source id of its streams (default emulator-KIND)")
    emu.add_argument("--time-scale", type=float, default=1.0, help="session seconds per wall second (tests)")
    emu.add_argument("--duration", type=float, default=None, help="exit after this many seconds")
    emu.add_argument("--tick-ms", type=float, default=None)
    emu.add_argument("--safe-after-ms", type=float, default=250.0,
                     help="safe state when the host's heartbeat stops this long")
    from sim_devices.emulator_faults import add_fault_arguments

    add_fault_arguments(emu)
    emu.set_defaults(fn=cmd_device_emulator)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    args = build_parser().parse_args(argv)
    return int(args.fn(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
