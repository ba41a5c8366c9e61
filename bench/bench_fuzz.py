"""Schemathesis over the whole OpenAPI document, against the ASGI app (no network), authenticated as an admin.

Every operation gets ``--examples`` generated cases (valid and invalid ones: positive and negative
generation), each sent in-process and checked by Schemathesis's checks (server errors, response schema
conformance, status codes and content types documented, invalid data rejected...).  Prints the number of cases
and of failures by check.

    .venv/bin/python -m bench.bench_fuzz --examples 200 --scenarios 100 --steps 10

A stateful run follows: sequences of calls along the links Schemathesis infers (``run_stateful``).

``run_fuzz`` is also the short run of ``tests/api/test_schemathesis.py``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import hypothesis
import hypothesis.errors
from hypothesis import HealthCheck, Phase, given

#: operations left out: the e-stop latches every station (later starts are then 409 by design, which is right
#: but stops the fuzz from reaching the rest), logout ends the admin's own login, and the password change
#: would lock the fuzzer out (as would an admin's password reset of themself: such cases are skipped, see
#: ``_locks_out``)
SKIPPED = {("POST", "/api/v1/estop"), ("POST", "/api/v1/auth/logout"), ("POST", "/api/v1/users/me/password")}


def _locks_out(case: Any, admin_id: int | None) -> bool:
    """A case that would reset the fuzzing admin's own password (and so end its login)."""
    return (admin_id is not None and case.method.upper() == "PATCH" and "/users/{user_id}" in case.path
            and (case.path_parameters or {}).get("user_id") == admin_id)


@dataclass
class FuzzCounts:
    """What a run found: cases sent, answers by status class, failures by check title (one example each)."""

    cases: int = 0
    operations: int = 0
    statuses: Counter = field(default_factory=Counter)
    failures: Counter = field(default_factory=Counter)
    examples: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def server_errors(self) -> int:
        return self.statuses["5xx_unexpected"]

    def count(self, title_part: str) -> int:
        return sum(n for t, n in self.failures.items() if title_part.lower() in t.lower())

    def report(self) -> str:
        lines = [f"{self.cases} cases over {self.operations} operations in {self.seconds:.1f} s; answers "
                 + ", ".join(f"{k}: {v}" for k, v in sorted(self.statuses.items()))]
        if not self.failures:
            lines.append("no failures")
        for title, n in self.failures.most_common():
            lines.append(f"  {n:5d}  {title}: {self.examples[title][:300]}")
        return "\n".join(lines)


def _status_key(code: int) -> str:
    """Answers by class; 401 and 429 on their own (a run locked out or throttled would show here)."""
    if code in (401, 429):
        return str(code)
    return f"{code // 100}xx" if code < 500 or code == 503 else "5xx_unexpected"


def _failures_of(exc: BaseException) -> list[BaseException]:
    inner = getattr(exc, "exceptions", None)
    if inner:
        out: list[BaseException] = []
        for e in inner:
            out.extend(_failures_of(e))
        return out
    return [exc]


def run_fuzz(app: Any, headers: dict[str, str], examples: int, *, seed: int = 0,
             include: Callable[[str, str], bool] | None = None) -> FuzzCounts:
    """Send ``examples`` generated cases per operation (half valid, half invalid); count the failures."""
    admin_id = getattr(app.state, "fuzz_admin_id", None)
    import schemathesis
    from schemathesis import GenerationMode

    schema = schemathesis.openapi.from_asgi("/api/v1/openapi.json", app)
    counts = FuzzCounts()
    start = time.perf_counter()
    for result in schema.get_all_operations():
        op = result.ok()
        method, path = op.method.upper(), op.path
        full = f"/api/v1{path}" if not path.startswith("/api/v1") else path
        if (method, full) in SKIPPED or (include is not None and not include(method, full)):
            continue
        counts.operations += 1
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            strategy = op.as_strategy(generation_mode=mode)

            @hypothesis.settings(max_examples=max(1, examples // 2), deadline=None, database=None,
                                 derandomize=False, phases=[Phase.generate],
                                 suppress_health_check=list(HealthCheck), print_blob=False)
            @hypothesis.seed(seed)
            @given(case=strategy)
            def one(case: Any) -> None:
                where = f"{method} {full}"  # noqa: B023 - one() runs within this iteration only
                if _locks_out(case, admin_id):
                    return
                counts.cases += 1
                try:
                    response = case.call(headers=headers)
                except Exception as exc:  # noqa: BLE001 - the in-process client re-raises what gave a 500
                    counts.statuses["5xx_unexpected"] += 1
                    title = f"Server error ({type(exc).__name__})"
                    counts.failures[title] += 1
                    counts.examples.setdefault(title, f"{where}: {exc}")
                    return
                code = response.status_code
                counts.statuses[_status_key(code)] += 1
                try:
                    case.validate_response(response, headers=headers)
                except BaseExceptionGroup as exc:  # every check failure is counted, none stops the run
                    for f in _failures_of(exc):
                        title = getattr(f, "title", None) or type(f).__name__
                        counts.failures[title] += 1
                        counts.examples.setdefault(
                            title, f"{where} -> {code}: {getattr(f, 'message', '') or f}")

            try:
                one()
            except hypothesis.errors.Unsatisfiable:  # nothing to make invalid (an operation without input)
                pass
    counts.seconds = time.perf_counter() - start
    return counts


def run_stateful(app: Any, headers: dict[str, str], scenarios: int, steps: int) -> FuzzCounts:
    """Schemathesis's stateful run: sequences of calls along the links it infers between operations (a created
    patient's id into ``GET /patients/{id}``, a session's into ``/start``...), every answer checked; counted
    like :func:`run_fuzz`.  "Schema-valid request rejected" is left out of the checks here (see the test's
    docstring): one such 422 would otherwise end each scenario."""
    import schemathesis
    from hypothesis.stateful import run_state_machine_as_test
    from schemathesis.specs.openapi.checks import positive_data_acceptance

    admin_id = getattr(app.state, "fuzz_admin_id", None)
    schema = schemathesis.openapi.from_asgi("/api/v1/openapi.json", app)
    for method, path in SKIPPED:
        schema = schema.exclude(method=method, path=path.removeprefix("/api/v1"))
    counts = FuzzCounts()
    start = time.perf_counter()

    class Workflow(schema.as_state_machine()):  # type: ignore[misc, valid-type]
        def get_call_kwargs(self, case: Any) -> dict[str, Any]:
            return {"headers": headers}

        def call(self, case: Any, **kwargs: Any) -> Any:
            if _locks_out(case, admin_id):
                case.path_parameters = {**case.path_parameters, "user_id": 2**62}
            counts.cases += 1
            return case.call(**kwargs)

        def validate_response(self, response: Any, case: Any, additional_checks: Any = None,
                              **kwargs: Any) -> None:
            code = response.status_code
            counts.statuses[_status_key(code)] += 1
            try:
                case.validate_response(response, excluded_checks=[positive_data_acceptance], headers=headers)
            except BaseExceptionGroup as exc:
                for f in _failures_of(exc):
                    title = getattr(f, "title", None) or type(f).__name__
                    counts.failures[title] += 1
                    counts.examples.setdefault(title, f"{case.method} {case.path} -> {code}: "
                                                      f"{getattr(f, 'message', '') or f}")

    # in rounds of a few scenarios: the database keeps what earlier scenarios created, so Hypothesis, which
    # expects the same choices to lead to the same draws, may stop a long run as "flaky"; a round that stops so
    # is counted (``flaky_rounds``) and the next one goes on
    done = 0
    while done < scenarios:
        n = min(10, scenarios - done)
        try:
            run_state_machine_as_test(Workflow, settings=hypothesis.settings(
                max_examples=n, stateful_step_count=steps, deadline=None, database=None,
                phases=[Phase.generate], suppress_health_check=list(HealthCheck), print_blob=False))
        except (hypothesis.errors.FlakyStrategyDefinition, hypothesis.errors.Flaky):
            counts.statuses["flaky_rounds"] += 1
        done += n
    counts.operations = len(list(schema.get_all_operations()))
    counts.seconds = time.perf_counter() - start
    return counts


def make_app(tmp: Path, **overrides: Any) -> tuple[Any, dict[str, str]]:
    """A fresh migrated database with an admin, a patient, and an app on it; returns (app, admin bearer
    headers).

    Rate limits are lifted (the fuzz is one client sending hundreds of requests a second)."""
    from fastapi.testclient import TestClient

    from backend.api.app import create_app
    from backend.core.database import make_engine, make_session_factory
    from backend.core.security import hash_password
    from backend.core.settings import Settings
    from backend.storage.migrate import upgrade_to_head
    from backend.storage.models import User

    url = f"sqlite:///{tmp / 'fuzz.db'}"
    upgrade_to_head(url)
    engine = make_engine(url)
    with make_session_factory(engine)() as db:
        admin = User(username="admin", password_hash=hash_password("admin-password-1"), role="admin")
        db.add(admin)
        db.commit()
        admin_id = admin.id
    engine.dispose()
    kwargs: dict[str, Any] = {"database_url": url, "var_dir": tmp / "var", "secret_key": "fuzz",
                              "viser_enabled": False, "realtime_runner": "thread"}
    for name, value in (("rate_limit_expensive", "100000/minute"),
                        ("rate_limit_session_create", "100000/minute"),
                        ("login_max_failures", 100)):
        if name in Settings.model_fields:
            kwargs[name] = value
    kwargs.update(overrides)
    app = create_app(Settings(**kwargs))
    client = TestClient(app)
    client.__enter__()
    r = client.post("/api/v1/auth/login", json={"username": "admin", "password": "admin-password-1"})
    r.raise_for_status()
    headers = {"Authorization": f"Bearer {r.json()['access_token']}"}
    client.post("/api/v1/patients", json={"code": "FUZZ1", "body_mass_kg": 70, "max_work_rate_w": 40},
                headers=headers).raise_for_status()
    app.state.fuzz_client = client  # keeps the lifespan running; closed by the caller
    app.state.fuzz_admin_id = admin_id
    return app, headers


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=200,
                    help="cases per operation (half valid, half invalid)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenarios", type=int, default=100, help="stateful scenarios (0: no stateful run)")
    ap.add_argument("--steps", type=int, default=10, help="calls per stateful scenario, at most")
    args = ap.parse_args()
    runs = [("stateless", lambda app, h: run_fuzz(app, h, args.examples, seed=args.seed))]
    if args.scenarios:
        runs.append(("stateful",
                     lambda app, h: run_stateful(app, h, args.scenarios, args.steps)))
    for name, run in runs:
        with tempfile.TemporaryDirectory() as tmp:
            app, headers = make_app(Path(tmp))
            try:
                counts = run(app, headers)
            finally:
                app.state.manager.estop(None)
                app.state.fuzz_client.__exit__(None, None, None)
        print(f"== {name}: {counts.report()}")
        print(f"server errors: {counts.server_errors}; response schema violations: "
              f"{counts.count('violates schema')}")


if __name__ == "__main__":
    main()
