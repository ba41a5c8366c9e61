"""Session manager: creates sessions, starts their runners, routes lifecycle commands, e-stop and re-arm.

It is the glue between the API (or the CLI) and the domain runner: sessions live in the database; a started
session has a :class:`SessionRunner` in its own thread; storage and the live hub are subscribers of its documents.
Station faults, e-stops and station stops latch per configured station until a person re-arms (``rearm``).

A session runs on a named, configured station (``backend/services/stations.py``; a session that names none gets
the default station of its protocol's kind).  One running session per station: a realtime session holds its
station from its start until it has ended, paused included; starting a second realtime session on the same
station is a :class:`Conflict` (409) naming the session and the user that hold it, and two stations run their
sessions at once.  The check and the claim are made under one lock, so parallel starts cannot both pass.
Fast-clock (SimClock) sessions build their own simulated station in memory and hold none: any number of them may
run beside each other and beside a realtime session.  The lock is per process: one service process owns the
stations.  ``stop_station`` is a station's own stop: its actuators safe, its session ended, the station latched.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any, Callable, Mapping

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from backend.domain.devices.registry import StationRegistry, StationUnavailable, build_configured
from backend.domain.devices.station_config import (StationConfig, StationHealth, StreamHealth, assess,
                                                    driver_probe)
from backend.domain.protocols.base import ProtocolRegistry, SetpointRejected, check_setpoint
from backend.domain.runner.clocks import RealClock, SimClock
from backend.domain.runner.documents import Document, RunStop, Subscriber
from backend.domain.runner.components import check_claims
from backend.domain.runner.lifecycle import LifecycleError, SessionState
from backend.domain.runner.runner import SessionRunner
from backend.services.live_wire import EncodedFrame
from backend.services.process_runner import ProcessRunner
from backend.services.stations import StationStore, kind_info, kind_protocols, preset_for
from backend.storage.models import Patient, SessionEvent, TrainingSession, User
from backend.storage.recorder import Recorder
from sim_devices import presets as sim_presets

log = logging.getLogger(__name__)

#: a running session's stream health older than this (wall s; it comes about once a second) is not answered with
SESSION_HEALTH_STALE_S = 5.0


class NotFound(Exception):
    pass


class Conflict(Exception):
    """The request is valid but the current state does not allow it (HTTP 409)."""


class Invalid(Exception):
    """The request names something that does not fit (HTTP 422), with the field it concerns."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field
        self.message = message


def patient_dict(p: Patient) -> dict[str, Any]:
    return {
        "id": p.id, "code": p.code, "paretic_side": p.paretic_side, "body_mass_kg": p.body_mass_kg,
        "body_weight_support_pct": p.body_weight_support_pct, "max_work_rate_w": p.max_work_rate_w,
        "vo2_peak_ml_min": p.vo2_peak_ml_min, "rope_force_limit_lb": p.rope_force_limit_lb,
        "models": dict(p.models or {}),
    }


@dataclass
class Latch:
    reason: str
    at: datetime
    session_id: int | None


@dataclass(frozen=True)
class Holder:
    """The realtime session that holds a station, and the user who started it."""

    session_id: int
    user_id: int | None


class SessionManager:
    def __init__(
        self,
        factory: sessionmaker[Session],
        protocols: ProtocolRegistry,
        stations: StationRegistry,
        *,
        batch_s: float = 0.5,
        live_fps: float = 30.0,
        live_publish: Callable[[int, Mapping[str, Any]], None] | None = None,
        realtime_in_process: bool = True,
        realtime_priority: int = 99,
        station_store: StationStore | None = None,
    ) -> None:
        self.realtime_priority = realtime_priority
        #: realtime sessions run in their own process (see process_runner.py for the measurements)
        self.realtime_in_process = realtime_in_process
        self.factory = factory
        self.protocols = protocols
        self.stations = stations
        #: the configured stations (names, kinds, drivers); latches and holders are per station name
        self.station_store = station_store if station_store is not None else StationStore(factory)
        self.batch_s = batch_s
        self.live_fps = live_fps
        self.live_publish = live_publish
        #: a session process sends its live frames as JSON text encoded there (backend/services/live_wire.py), not
        #: as pickled documents the web process encodes (False: as before; bench_ws_latency compares the two)
        self.live_encoded = True
        self.recorder = Recorder(factory)
        self.runners: dict[int, SessionRunner] = {}
        self.latches: dict[str, Latch] = {}
        #: per station, the running session's own stream health (its live frames, about 1 Hz): session id, wall
        #: time (monotonic) and the assessed StationHealth; GET /stations/{name}/health answers from it
        self.session_health: dict[str, tuple[int, float, StationHealth]] = {}
        self.session_station: dict[int, str] = {}
        #: station name -> the realtime session holding it (released when that session's runner is done)
        self.holders: dict[str, Holder] = {}
        self._lock = threading.RLock()
        #: hooks run with (session_id, stop document) after a session ended and its stop was written
        self.on_end: list[Callable[[int, RunStop], None]] = []

    # -- start-up ------------------------------------------------------------------------------------
    def mark_interrupted(self) -> int:
        """Sessions found running or paused at start-up were cut off (crash, kill -9): mark them interrupted."""
        with self.factory() as db, db.begin():
            ids = list(db.scalars(select(TrainingSession.id).where(
                TrainingSession.state.in_([SessionState.RUNNING.value, SessionState.PAUSED.value]))))
            now = datetime.now(timezone.utc)
            for sid in ids:
                db.execute(update(TrainingSession).where(TrainingSession.id == sid).values(
                    state=SessionState.INTERRUPTED.value, reason="service stopped during the session", ended_at=now))
                db.add(SessionEvent(session_id=sid, kind="end", message="session interrupted: found unfinished at "
                                    "start-up", data={"state": "interrupted"}))
        return len(ids)

    # -- creation --------------------------------------------------------------------------------------
    def create(self, db: Session, *, patient_id: int, protocol: str, params: dict[str, Any], clock: str,
               preset: str | None, seed: int | None, user_id: int | None,
               station: str | None = None) -> TrainingSession:
        patient = db.get(Patient, patient_id)
        if patient is None:
            raise Invalid("patient_id", f"no patient {patient_id}")
        try:
            definition = self.protocols.get(protocol)
        except KeyError as exc:
            raise Invalid("protocol", str(exc.args[0])) from None
        parsed = definition.parse_params(params)  # pydantic ValidationError -> 422 with field paths
        try:
            definition.check_patient(parsed, patient_dict(patient))
        except ValueError as exc:
            raise Invalid("patient_id", str(exc)) from None
        config = self._station_for(definition.id, preset, station, clock)
        if config.driver == "sim" and preset is None:
            preset = self.default_preset(definition.id) if station is None else preset_for(config, definition.id)
        if clock == "fast" and config.driver != "sim":
            raise Invalid("clock", f"station {config.name} is a real station ({config.driver}): it runs only in "
                          "realtime")
        seed = seed if seed is not None else secrets.randbelow(2**31)
        if config.driver == "sim" and preset is not None:
            self._dry_run(definition, parsed, preset, seed, patient_dict(patient))
        session = TrainingSession(
            patient_id=patient_id, protocol=definition.id, params=parsed.model_dump(mode="json"), clock=clock,
            preset=preset, seed=seed, state="created", created_by=user_id, station=config.name,
        )
        db.add(session)
        db.flush()
        db.add(SessionEvent(session_id=session.id, kind="command", message="created", user_id=user_id,
                            data={"protocol": definition.id, "params": session.params, "preset": preset,
                                  "clock": clock, "seed": session.seed, "station": config.name}))
        return session

    def _station_for(self, protocol: str, preset: str | None, name: str | None, clock: str) -> StationConfig:
        """The configured station a new session runs on: the one named (422 at ``station`` when it does not exist,
        is disabled or does not run the protocol; 422 at ``preset`` for a preset of another kind; 409 when it is
        latched or, for a realtime session, in use), or the default station of the protocol's kind (the kind of
        its preset, or of its first preset)."""
        if name is None:
            kind = self._station_kind(protocol, preset)
            config = self.station_store.default_for_kind(kind)
            if config is None:
                raise Invalid("station", f"no enabled station of kind {kind}: an admin configures one on the "
                              "Stations page")
            return config
        config = self.station_store.get(name)
        if config is None:
            raise Invalid("station", f"no station named {name!r}")
        if not config.enabled:
            raise Invalid("station", f"station {name} is disabled")
        if protocol not in kind_protocols(config.kind):
            raise Invalid("station", f"station {name} is a {config.kind} station: it does not run {protocol} "
                          f"(it runs {', '.join(kind_protocols(config.kind))})")
        if preset is not None and self._station_kind(protocol, preset) != config.kind:
            raise Invalid("preset", f"preset {preset} is a virtual patient of a "
                          f"{sim_presets.get(preset).station} station, not of station {name} ({config.kind})")
        latch = self.latches.get(name)
        if latch is not None:
            raise Conflict(f"station {name} is latched ({latch.reason}); a person must re-arm it first")
        if clock == "realtime":
            self._check_free(name)
        return config

    @staticmethod
    def _dry_run(definition: Any, params: Any, preset_id: str, seed: int, patient: dict[str, Any]) -> None:
        """Build the simulated station and the run once, so that what only the run can check (the patient's
        maximal work rate, a stored model's vector margin...) is refused at creation (422), not at start.
        pydantic ValidationErrors (located at a parameter) pass through; other ValueErrors name the params."""
        from pydantic import ValidationError

        station = sim_presets.get(preset_id).make_station(seed, dict(patient))
        try:
            run = definition.create_run(params, station.info, patient)
            check_claims(run.components(), station.info)  # two claims on one actuator: refused at creation
        except ValidationError:
            raise
        except ValueError as exc:
            raise Invalid("params", str(exc)) from None
        finally:
            try:
                station.stop()
            except Exception:  # noqa: BLE001 - a dry-run station that cannot stop cleanly is simply dropped
                pass

    def default_preset(self, protocol: str) -> str:
        for p in sim_presets.all_presets():
            if protocol in p.protocols:
                return p.id
        raise Invalid("preset", f"no simulated patient offers protocol {protocol}")

    def _station_kind(self, protocol: str, preset: str | None) -> str:
        if preset is not None:
            try:
                p = sim_presets.get(preset)
            except KeyError as exc:
                raise Invalid("preset", str(exc.args[0])) from None
            if protocol not in p.protocols:
                raise Invalid("preset", f"preset {preset} does not offer protocol {protocol} "
                              f"(it offers {', '.join(p.protocols)})")
            return p.station
        return sim_presets.get(self.default_preset(protocol)).station

    # -- lifecycle -------------------------------------------------------------------------------------
    def start(self, session_id: int, user_id: int | None) -> SessionRunner:
        self._check_before_start(session_id)  # a real station's connection check: seconds, outside the lock
        with self._lock:
            with self.factory() as db:
                s = db.get(TrainingSession, session_id)
                if s is None:
                    raise NotFound(f"no session {session_id}")
                if s.state != SessionState.CREATED.value or session_id in self.runners:
                    raise Conflict(f"cannot start a session that is {s.state}")
                patient = patient_dict(s.patient)
                protocol, params_raw, clock, preset_id, seed = s.protocol, s.params, s.clock, s.preset, s.seed
                station_name = s.station
            config = self._station_of(protocol, preset_id, station_name)
            name = config.name
            latch = self.latches.get(name)
            if latch is not None:
                raise Conflict(f"station {name} is latched ({latch.reason}); a person must re-arm it first")
            if not config.enabled:
                raise Conflict(f"station {name} is disabled: an admin enables it on the Stations page")
            if clock == "realtime":
                self._check_free(name)
            definition = self.protocols.get(protocol)
            params = definition.parse_params(params_raw)
            subscribers: list[Subscriber] = [self.recorder, self._subscriber(session_id, name)]
            if clock == "realtime" and self.realtime_in_process:
                spec = {"session_id": session_id, "protocol": protocol, "params": params.model_dump(mode="json"),
                        "preset": preset_id, "seed": seed, "patient": patient, "station": config.kind,
                        "station_config": config.model_dump(mode="json"),
                        "modes": dict(self.stations.modes), "batch_s": self.batch_s, "live_fps": self.live_fps,
                        "priority": self.realtime_priority,
                        "live_encoded": self.live_encoded and self.live_publish is not None}
                proc_runner = ProcessRunner(spec, subscribers, on_live=self._live_sink(session_id, name))
                proc_runner.event("command", "start", {"station": name}, user_id=user_id)
                self.runners[session_id] = proc_runner  # type: ignore[assignment]
                self.session_station[session_id] = name
                self.holders[name] = Holder(session_id, user_id)
                proc_runner.command("start", user_id)
                return proc_runner  # type: ignore[return-value]
            preset = sim_presets.get(preset_id) if preset_id else None
            try:
                station = build_configured(config, kind_info(config.kind) if config.driver != "sim" else None,
                                           preset=preset, seed=seed, patient=patient)
            except StationUnavailable as exc:
                raise Conflict(str(exc)) from None
            runner = SessionRunner(
                session_id=session_id, definition=definition, params=params, station=station,
                clock=RealClock() if clock == "realtime" else SimClock(), patient=patient, seed=seed,
                subscribers=subscribers,
                batch_s=self.batch_s, live_fps=self.live_fps if self.live_publish is not None else 0.0,
            )
            runner.event("command", "start", {"station": name}, user_id=user_id)
            self.runners[session_id] = runner
            self.session_station[session_id] = name
            if clock == "realtime":
                self.holders[name] = Holder(session_id, user_id)
            runner.command("start", user_id)
            return runner

    def _station_of(self, protocol: str, preset: str | None, name: str | None) -> StationConfig:
        """The configured station of a created session: its stored name; a session created before revision 0004
        has none and runs on the default station of its preset's kind (409 when that is gone or disabled)."""
        if name is not None:
            config = self.station_store.get(name)
            if config is None:
                raise Conflict(f"station {name} is no longer configured")
            return config
        try:
            kind = self._station_kind(protocol, preset)
        except Invalid as exc:
            raise Conflict(exc.message) from None
        config = self.station_store.default_for_kind(kind)
        if config is None:
            raise Conflict(f"no enabled station of kind {kind}")
        return config

    def _check_before_start(self, session_id: int) -> None:
        """Before a start takes the lock: on a real station, the refusals a person can act on first (latched, in
        use), then the connection check (a probe resolves and measures the device's streams for seconds, which must
        not hold every other start and the station stops behind the lock).  The start checks again under it."""
        with self.factory() as db:
            s = db.get(TrainingSession, session_id)
            if s is None or s.state != SessionState.CREATED.value:
                return  # the start under the lock says why
            protocol, preset_id, station_name, clock = s.protocol, s.preset, s.station, s.clock
        try:
            config = self._station_of(protocol, preset_id, station_name)
        except Conflict:
            return
        if config.driver == "sim" or not config.enabled or config.name in self.latches:
            return
        if clock == "realtime":
            self._check_free(config.name)
        self._check_connected(config)

    def _check_connected(self, config: StationConfig) -> None:
        """Conflict naming the stream when a real station's connection check finds a missing or wrong stream (a
        driver that cannot report is not refused here: its own start and the runner's watchdogs judge it)."""
        health = self.station_store.health(config)
        if health.checked and not health.ready:
            raise Conflict(f"station {config.name} is not ready: {'; '.join(health.problems)}")

    def holder(self, name: str) -> Holder | None:
        """The realtime session holding station ``name``, or None when it is free (a holder whose runner is
        done is released here)."""
        with self._lock:
            h = self.holders.get(name)
            if h is None:
                return None
            runner = self.runners.get(h.session_id)
            if runner is None or runner.done or SessionState(runner.status()["state"]).ended:
                # ended: its loop has stopped and its actuators are safe (a session process may still be
                # computing its results, with the station no longer in use)
                del self.holders[name]
                return None
            return h

    def check_free(self, name: str) -> None:
        """:class:`Conflict` naming the holding session and its user when a realtime session holds ``name``."""
        self._check_free(name)

    def _check_free(self, name: str) -> None:
        """Conflict when another realtime session holds station ``name`` (called under the lock)."""
        h = self.holder(name)
        if h is None:
            return
        username = None
        if h.user_id is not None:
            with self.factory() as db:
                username = db.scalar(select(User.username).where(User.id == h.user_id))
        raise Conflict(f"station {name} is in use by session {h.session_id} (started by "
                       f"{username or 'nobody'}); one session runs on a station at a time")

    def _subscriber(self, session_id: int, name: str) -> Callable[[Document], None]:
        from backend.domain.runner.documents import LiveDoc, RunStart, channels_message

        def on_doc(doc: Document) -> None:
            if isinstance(doc, LiveDoc) and doc.station_health is not None:
                health = self._note_session_health(session_id, name, doc.station_health)
                if self.live_publish is not None:
                    frame = doc.to_json()
                    frame["station_health"] = health.model_dump(mode="json")
                    self.live_publish(session_id, frame)
            elif isinstance(doc, LiveDoc) and self.live_publish is not None:
                self.live_publish(session_id, doc.to_json())
            elif isinstance(doc, RunStart) and self.live_publish is not None:
                # the channel descriptors: the live hub keeps them and sends them first to every viewer
                self.live_publish(session_id, channels_message(session_id, doc.channels))
            elif isinstance(doc, RunStop):
                if doc.state == SessionState.FAULTED.value or doc.reason == "estop":
                    self.latches.setdefault(name, Latch(doc.reason or doc.state, datetime.now(timezone.utc),
                                                        session_id))
                for hook in self.on_end:
                    try:
                        hook(session_id, doc)
                    except Exception:
                        log.exception("on_end hook failed")

        return on_doc

    def _live_sink(self, session_id: int, name: str) -> Callable[[EncodedFrame], None]:
        """Where a session process's encoded live frames go: to the live hub as they are, but for the one frame a
        second that carries the driver's stream health, which is assessed here and added to the text."""

        def on_live(frame: EncodedFrame) -> None:
            if self.live_publish is None:
                return
            if frame.station_health is not None:
                health = self._note_session_health(session_id, name, frame.station_health)
                frame = frame.with_station_health(health.model_dump(mode="json"))
            self.live_publish(session_id, frame)

        return on_live

    def _note_session_health(self, session_id: int, name: str, reported: list[dict[str, Any]]) -> StationHealth:
        """A running session's stream health (from its live frame), assessed as the connection check assesses a
        probe's, kept for :meth:`running_health`."""
        config = self.station_store.get(name)
        try:
            streams = [StreamHealth.model_validate(h) for h in reported]
            health = (assess(config, kind_info(config.kind), streams) if config is not None
                      else StationHealth(ready=False, checked=False, driver="?", problems=[f"no station {name}"]))
        except (ValueError, KeyError) as exc:
            health = StationHealth(ready=False, checked=False, driver=config.driver if config else "?",
                                   problems=[f"session {session_id} reported unreadable stream health: {exc}"])
        health = health.model_copy(update={"session_id": session_id})
        self.session_health[name] = (session_id, time.monotonic(), health)
        return health

    def running_health(self, name: str) -> StationHealth | None:
        """The health of station ``name`` as the session running on it measures it (None: no realtime session
        holds it, or its driver neither reports health from the session nor probes: the store's own check then
        answers, e.g. a simulated station's).  For a driver that probes (``lsl``), until the session's first report
        (a second or so after the start) the answer says it is not checked yet: a second probe beside the session
        is not made, as it would open a second set of inlets."""
        h = self.holder(name)
        if h is None:
            return None
        got = self.session_health.get(name)
        if got is not None and got[0] == h.session_id and time.monotonic() - got[1] <= SESSION_HEALTH_STALE_S:
            return got[2]
        config = self.station_store.get(name)
        if config is None or driver_probe(config.driver) is None:
            return None
        age = "" if got is None or got[0] != h.session_id else f" for {time.monotonic() - got[1]:.0f} s"
        return StationHealth(ready=False, checked=False, driver=config.driver, session_id=h.session_id,
                             problems=[f"session {h.session_id} runs on station {name}; it has not reported its "
                                       f"streams' health{age}"])

    def command(self, session_id: int, name: str, user_id: int | None, **data: Any) -> None:
        runner = self.runners.get(session_id)
        if runner is None:
            with self.factory() as db:
                s = db.get(TrainingSession, session_id)
                if s is None:
                    raise NotFound(f"no session {session_id}")
                if name == "abort" and s.state == SessionState.CREATED.value:
                    s.state = SessionState.ABORTED.value
                    s.reason = data.get("reason") or "aborted before start"
                    s.ended_at = datetime.now(timezone.utc)
                    db.add(SessionEvent(session_id=session_id, kind="command", message="abort",
                                        user_id=user_id, data=data))
                    db.commit()
                    return
                raise Conflict(f"cannot {name} a session that is {s.state}")
        try:
            runner.command(name, user_id, **data)
        except LifecycleError as exc:
            raise Conflict(str(exc)) from None
        except SetpointRejected as exc:  # the runner's own check (the same declaration as setpoint()'s)
            raise Invalid(exc.field, exc.message) from None

    def setpoint(self, session_id: int, name: str, value: float, user_id: int | None) -> None:
        """A person changes a live set point of a running or paused session (``POST .../setpoint``).

        Checked here against what the protocol declares for the session's parameters (:class:`Invalid`, 422, at
        ``name`` or ``value``), then queued as the runner's ``setpoint`` command: a realtime session in its own
        process gets it down the same pipe as pause and advance, and its loop applies it at its next tick
        (recorded there as a ``command`` event with the user).  :class:`Conflict` when the session is not running
        or paused."""
        with self.factory() as db:
            s = db.get(TrainingSession, session_id)
            if s is None:
                raise NotFound(f"no session {session_id}")
            protocol, params_raw, state = s.protocol, s.params, s.state
        runner = self.runners.get(session_id)
        live_state = runner.status()["state"] if runner is not None else state
        if live_state not in (SessionState.RUNNING.value, SessionState.PAUSED.value):
            raise Conflict(f"cannot change a set point of a session that is {live_state}")
        definition = self.protocols.get(protocol)
        try:
            check_setpoint(definition.setpoints(definition.parse_params(params_raw)), name, value)
        except SetpointRejected as exc:
            raise Invalid(exc.field, exc.message) from None
        self.command(session_id, "setpoint", user_id, setpoint=name, value=float(value))

    def estop(self, user_id: int | None) -> list[int]:
        """Every actuator safe, every running session aborted with reason ``estop``, every station latched.

        Never waits for the manager's lock (a start holds it through database reads and a process spawn): the
        stations are latched first, then every runner known now is stopped.  A start already past its latch check
        registers its runner under the lock; the sweep under the lock (now if it is free, else in a thread as soon
        as it is) stops that one too.
        """
        now = datetime.now(timezone.utc)
        for name in set(self.station_store.names()) | set(self.session_station.values()):
            self.latches.setdefault(name, Latch("estop", now, None))
        stopped = self._estop_sweep(user_id, set())
        if self._lock.acquire(blocking=False):
            try:
                stopped += self._estop_sweep(user_id, set(stopped))
            finally:
                self._lock.release()
        else:
            def late_sweep(already: set[int]) -> None:
                with self._lock:
                    late = self._estop_sweep(user_id, already)
                if late:
                    log.warning("e-stop: %d session(s) started during the e-stop stopped too: %s", len(late), late)

            threading.Thread(target=late_sweep, args=(set(stopped),), name="estop-sweep", daemon=True).start()
        return stopped

    def _estop_sweep(self, user_id: int | None, already: set[int]) -> list[int]:
        stopped = []
        for sid, runner in list(self.runners.items()):
            if sid not in already and not runner.done:
                runner.estop(user_id)
                stopped.append(sid)
        return stopped

    def stop_station(self, name: str, user_id: int | None) -> list[int]:
        """One station's own stop: the station latched first (no new start passes), then every session running on
        it stopped as by the e-stop (actuators safe at once, the session ended within a control period).  Other
        stations and their sessions go on.  Returns the sessions stopped."""
        self.latches.setdefault(name, Latch("station stop", datetime.now(timezone.utc), None))
        stopped = self._station_sweep(name, user_id, set())
        # a start past its latch check registers its runner under the lock: the sweep under it stops that one
        # too, now if the lock is free, else in a thread as soon as it is (never waiting, as the e-stop)
        if self._lock.acquire(blocking=False):
            try:
                stopped += self._station_sweep(name, user_id, set(stopped))
            finally:
                self._lock.release()
        else:
            def late_sweep(already: set[int]) -> None:
                with self._lock:
                    late = self._station_sweep(name, user_id, already)
                if late:
                    log.warning("station %s stop: session(s) started during the stop stopped too: %s", name, late)

            threading.Thread(target=late_sweep, args=(set(stopped),), name="station-stop-sweep",
                             daemon=True).start()
        return stopped

    def _station_sweep(self, name: str, user_id: int | None, already: set[int]) -> list[int]:
        stopped = []
        for sid, runner in list(self.runners.items()):
            if sid not in already and self.session_station.get(sid) == name and not runner.done:
                runner.estop(user_id)
                stopped.append(sid)
        return stopped

    def running_on(self, name: str) -> list[int]:
        """The sessions whose runner on station ``name`` has not ended yet."""
        return [sid for sid, r in list(self.runners.items())
                if self.session_station.get(sid) == name and not r.done
                and not SessionState(r.status()["state"]).ended]

    def rearm(self, name: str) -> Latch | None:
        with self._lock:
            return self.latches.pop(name, None)

    def wait(self, session_id: int, timeout: float | None = None) -> bool:
        runner = self.runners.get(session_id)
        if runner is None:
            return True
        ok = runner.wait(timeout)
        self.recorder.flush()
        return ok

    def status(self, session_id: int) -> dict[str, Any] | None:
        runner = self.runners.get(session_id)
        return runner.status() if runner is not None else None

    def close(self) -> None:
        for runner in self.runners.values():
            if not runner.done:
                try:
                    runner.command("abort", None, reason="service shutting down")
                except LifecycleError:
                    pass
        for runner in self.runners.values():
            runner.wait(5)
        self.recorder.close()
