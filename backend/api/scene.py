"""The live 3D view of the patient, served by viser on its own port (loopback by default).

What it draws, from the channels of the live frames (the same stream the dashboard charts).  What a channel
is comes from the session's channel descriptors (the hub's first ``channels`` message: the producers'
``ChannelSpec`` role, side, part, axis and unit), never from its name; without them only the label is drawn.

* **Motion capture (gait trials).**  Helen Hayes markers (NDT paper section II: "four on the waist, two on the thighs,
  two on the knees, two on the shanks, two on the ankles, two on the toes, and two on the heels") from the channels
  of role ``marker`` (``part``: the marker, ``axis``: x/y/z, unit mm or m), and the leg segments between
  them (pelvis ASIS-ASIS-SACR/PSIS, thigh ASIS-KNE, shank KNE-ANK, foot ANK-HEE-TOE).  Millimetres become
  metres.  A tracker has its own axes (the
  NDT simulator's: y up, a random heading), so the scene does not assume them: it draws the walker in a *body
  frame* found from the markers themselves (:func:`body_frame`: up from the feet to the pelvis, left from RASI to
  LASI, forward = left x up, origin on the floor under the pelvis), smoothed over time by :class:`LiveScene`, so
  the walker stands upright in the middle of the view whatever the lab.  Without pelvis and foot markers the lab's
  own z is taken as up and the markers are only centred horizontally.  (The gait analysis finds its axes by a plane
  fit over a whole trial, backend/domain/analysis/gait_events.py; a live view needs an answer per frame, cheaply.)
* **Orthosis legs (work-rate tests).**  From the channels of role ``joint_angle`` (``part`` hip / knee, a side,
  unit rad or deg): thesis eqs. 4.15-4.16, ``theta_1 = 3 pi / 2 + theta_h``, ``theta_2 = theta_1 -
  theta_k``, the anticlockwise angles of thigh and shank from the walking direction (thesis Fig. 4.3), so a segment
  of length L ends at ``(L cos theta, L sin theta)`` in the sagittal plane (x forward, z up).  Segment lengths are ours
  (the thesis gives none): thigh and shank 0.43 m (0.245 of a 1.75 m body height, Winter's segment proportions),
  hip joints 0.92 m high and 0.18 m apart (the pelvis is held still over the treadmill by the Lokomat).
  The orthosis stream is slow (5 Hz) and a live frame carries only the streams that sampled since the frame before
  (the runner's ``_publish_live``, at most once per control tick: 10 Hz on the Lokomat protocols), so every other
  frame has no joint angle; drawing frames as they came hid the legs in those, replaced the nodes at every change
  (6 points, then none) and left a floor and a dot (issue 18, found 10).  So the scene holds each joint angle at
  its last value for up to :data:`HOLD_PERIODS` of its channel's sample periods (:func:`hold_joint_angles`,
  session time).
* **Rope forces (NDT trainer).**  The two ropes are attached at the ASIS (NDT paper section II), so each load cell's
  force is an arrow starting at the ASIS marker (or a default ASIS position without motion capture), 0.01 m per lb,
  at most 0.6 m.  The paper does not give the rope direction; we draw the pull forward (walking direction), which is
  how the therapist's pull motivates the step (NDT paper section III).  The forces are the channels of
  ``part`` ``rope`` with a side and role ``tared_force`` (aba_gait's ``force_ref.left_force_tared_lb``,
  device_check's ``tared.left_force_lb_tared``), preferred to role ``force`` (the raw load cell); slack
  (<= 0 lb) draws no arrow.

Left is the Okabe-Ito blue and right a darkened vermillion, the dashboard's colours (frontend_static/css/app.css).

Runtime: :meth:`LiveScene.on_frame` runs on the web service's asyncio loop for every published frame and only keeps
a reference to the newest one (O(1), never blocks).  A daemon thread turns the newest frame into geometry at most
``max_hz`` times per second and only while a browser is connected.  The scene follows one session at a time (the one
that published last, keeping it while it runs) and stops when that session ends (a final "ended" label).

Access (issue 11): viser has no authentication of its own, and any page in a browser on the machine could open a
WebSocket to its port and watch the patient move.  So the scene is served under a random secret path made at each
start (``/<secret>/``, 32 random bytes; everything else answers 404), and a WebSocket must come from the 3D view's
own origin (its port on this host's names; another page's ``Origin`` gets 403).  The secret is only handed out by
``GET /api/v1/scene`` to a logged-in user (audited).  viser has no hook for this: :func:`_guarded_serve` wraps the
``process_request`` it passes to ``websockets``' ``serve`` while the server starts (the only time it is called).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hmac
import logging
import math
import secrets
import threading
import time
from dataclasses import dataclass, field
from http import HTTPStatus
from typing import Any, Callable, Iterator, Mapping

import numpy as np

from backend.domain.runner.documents import ChannelInfo

log = logging.getLogger(__name__)

LEFT_RGB = (0, 114, 178)  # #0072b2
RIGHT_RGB = (184, 78, 0)  # #b84e00
CENTRE_RGB = (74, 85, 97)  # #4a5561
SIDE_RGB = {"left": LEFT_RGB, "right": RIGHT_RGB, None: CENTRE_RGB}

THIGH_M = 0.43
SHANK_M = 0.43
HIP_HEIGHT_M = 0.92
HIP_HALF_WIDTH_M = 0.09
ASIS_DEFAULT_M = {"left": (0.06, 0.12, 1.0), "right": (0.06, -0.12, 1.0)}
ARROW_M_PER_LB = 0.01
ARROW_MAX_M = 0.6
MAX_UPDATE_HZ = 30.0
#: an occluded marker is drawn at its last position for this long (a camera loses a marker for a few frames)
OCCLUSION_HOLD_S = 0.3
#: a joint angle absent from a frame is drawn at its last value for this many of its channel's sample periods
#: (at least OCCLUSION_HOLD_S): a frame carries only the streams that sampled since the previous frame
HOLD_PERIODS = 2.5
ENDED_STATES = frozenset({"completed", "aborted", "faulted", "interrupted"})

LB_PER_N = 1.0 / 4.4482216152605
#: a marker coordinate in this unit -> metres
METRES_PER = {"mm": 0.001, "m": 1.0}

#: Helen Hayes segments per side (``S`` = L or R); a segment is drawn when both markers are present
SIDE_SEGMENTS = (("ASI", "KNE"), ("KNE", "ANK"), ("ANK", "HEE"), ("HEE", "TOE"), ("ANK", "TOE"), ("THI", "KNE"),
                 ("TIB", "ANK"))
PELVIS_SEGMENTS = (("LASI", "RASI"), ("LASI", "SACR"), ("RASI", "SACR"), ("LASI", "LPSI"), ("RASI", "RPSI"),
                   ("LPSI", "RPSI"))
PELVIS_MARKERS = ("LASI", "RASI", "SACR", "LPSI", "RPSI")

Vec3 = tuple[float, float, float]
#: channel key (``"stream.channel"``) -> its descriptor
Channels = Mapping[str, ChannelInfo]
_DESCRIPTOR_FIELDS = ("stream", "name", "unit", "rate_hz", "column", "side", "role", "part", "axis")


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def channels_from_message(message: Mapping[str, Any]) -> dict[str, ChannelInfo]:
    """The hub's ``{"type": "channels", "channels": [...]}`` message -> ``{key: ChannelInfo}``."""
    out = {}
    for d in message.get("channels") or ():
        fields = {k: d[k] for k in _DESCRIPTOR_FIELDS if k in d}
        info = ChannelInfo(**{"unit": "", "rate_hz": 0.0, "column": 0, **fields})
        out[info.key] = info
    return out


def marker_sides(channels: Channels) -> dict[str, str | None]:
    """``{"LASI": "left", "SACR": None, ...}``: each marker's side as its producer declared it."""
    return {c.part: c.side for c in channels.values() if c.role == "marker" and c.part}


def markers_from_values(values: Mapping[str, Any], channels: Channels) -> dict[str, Vec3]:
    """``{"mocap.LHEE_x_mm": 10.0, ...}`` -> ``{"LHEE": (x, y, z)}`` in metres, from the ``marker`` channels'
    descriptors (part, axis, unit); incomplete or NaN markers dropped."""
    parts: dict[str, dict[str, float]] = {}
    for key, v in values.items():
        c = channels.get(key)
        if c is None or c.role != "marker" or not c.part or c.axis not in ("x", "y", "z") or not _finite(v):
            continue
        scale = METRES_PER.get(c.unit)
        if scale is not None:
            parts.setdefault(c.part, {})[c.axis] = float(v) * scale
    return {name: (p["x"], p["y"], p["z"]) for name, p in parts.items() if len(p) == 3}


def centre_horizontally(markers: Mapping[str, Vec3]) -> dict[str, Vec3]:
    """Shift x and y so that the pelvis markers (or all markers) are centred on the origin; z is kept."""
    ref = [markers[n] for n in PELVIS_MARKERS if n in markers] or list(markers.values())
    if not ref:
        return {}
    cx = sum(p[0] for p in ref) / len(ref)
    cy = sum(p[1] for p in ref) / len(ref)
    return {n: (p[0] - cx, p[1] - cy, p[2]) for n, p in markers.items()}


FOOT_MARKERS = ("LHEE", "RHEE", "LTOE", "RTOE", "LANK", "RANK")


def _sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit(a: Vec3) -> Vec3 | None:
    n = math.sqrt(_dot(a, a))
    return (a[0] / n, a[1] / n, a[2] / n) if n > 1e-9 else None


def _mean(ps: list[Vec3]) -> Vec3:
    k = len(ps)
    return (sum(p[0] for p in ps) / k, sum(p[1] for p in ps) / k, sum(p[2] for p in ps) / k)


#: a body frame: origin (on the floor under the pelvis) and the forward, left and up unit vectors, lab coordinates
Frame = tuple[Vec3, Vec3, Vec3, Vec3]


def body_frame(markers: Mapping[str, Vec3]) -> Frame | None:
    """The walker's frame from its markers: up = feet -> pelvis, left = RASI -> LASI (made orthogonal to up),
    forward = left x up; origin on the floor (the lowest foot marker's height) under the pelvis centroid.

    ``None`` without both ASIS and at least one foot marker.  Plain Python: it runs for every drawn frame.
    """
    if "LASI" not in markers or "RASI" not in markers:
        return None
    pelvis = [markers[n] for n in PELVIS_MARKERS if n in markers]
    feet = [markers[n] for n in FOOT_MARKERS if n in markers]
    if not feet:
        return None
    centre = _mean(pelvis)
    up = _unit(_sub(centre, _mean(feet)))
    if up is None:
        return None
    lat = _sub(markers["LASI"], markers["RASI"])
    left = _unit(_sub(lat, tuple(_dot(lat, up) * u for u in up)))  # type: ignore[arg-type]
    if left is None:
        return None
    forward = _cross(left, up)
    floor = min(_dot(_sub(f, centre), up) for f in feet)  # <= 0: the lowest foot marker below the pelvis
    origin = tuple(c + floor * u for c, u in zip(centre, up))
    return origin, forward, left, up  # type: ignore[return-value]


def to_body(markers: Mapping[str, Vec3], frame: Frame) -> dict[str, Vec3]:
    """Lab coordinates -> (forward, left, up) coordinates of ``frame``."""
    origin, fx, fy, fz = frame
    out = {}
    for n, p in markers.items():
        d = _sub(p, origin)
        out[n] = (_dot(d, fx), _dot(d, fy), _dot(d, fz))
    return out


def smooth_frame(old: Frame | None, new: Frame | None, alpha: float = 0.1) -> Frame | None:
    """Exponential smoothing of a body frame (the feet move at every step; the view should not sway with them).

    The origin follows the pelvis quickly (the walker stays centred), the axes slowly; they are re-orthonormalised.
    """
    if new is None or old is None:
        return new
    mix = lambda a, b, k: tuple((1 - k) * x + k * y for x, y in zip(a, b))  # noqa: E731
    up = _unit(mix(old[3], new[3], alpha))  # type: ignore[arg-type]
    left0 = mix(old[2], new[2], alpha)
    if up is None:
        return new
    left = _unit(_sub(left0, tuple(_dot(left0, up) * u for u in up)))  # type: ignore[arg-type]
    if left is None:
        return new
    return mix(old[0], new[0], 0.5), _cross(left, up), left, up  # type: ignore[return-value]


def marker_segments(markers: Mapping[str, Vec3],
                    sides: Mapping[str, str | None]) -> list[tuple[Vec3, Vec3, str | None]]:
    """Leg and pelvis segments between the markers present: ``(start, end, side)``; ``sides``: each marker's
    declared side (:func:`marker_sides`)."""
    out: list[tuple[Vec3, Vec3, str | None]] = []
    for a, b in PELVIS_SEGMENTS:
        if a in markers and b in markers:
            side = sides.get(a) if sides.get(a) == sides.get(b) else None
            out.append((markers[a], markers[b], side))
    for s, side in (("L", "left"), ("R", "right")):
        for a, b in SIDE_SEGMENTS:
            if s + a in markers and s + b in markers:
                out.append((markers[s + a], markers[s + b], side))
    return out


def joint_angles_from_values(values: Mapping[str, Any],
                             channels: Channels) -> dict[str | None, dict[str, float]]:
    """``{"left": {"hip": rad, "knee": rad}, ...}`` from the ``joint_angle`` channels (part hip / knee, unit
    rad or deg: degrees converted)."""
    legs: dict[str | None, dict[str, float]] = {}
    for key, v in values.items():
        c = channels.get(key)
        if c is None or c.role != "joint_angle" or c.part not in ("hip", "knee") or not _finite(v):
            continue
        if c.unit not in ("rad", "deg"):
            continue
        angle = float(v) if c.unit == "rad" else math.radians(float(v))
        legs.setdefault(c.side, {})[c.part] = angle
    return {s: a for s, a in legs.items() if "hip" in a and "knee" in a}


def hold_s(channel: ChannelInfo) -> float:
    """How long (session s) a value of ``channel`` stays drawn without a newer one: :data:`HOLD_PERIODS` sample
    periods from its declared rate, at least :data:`OCCLUSION_HOLD_S`."""
    rate = channel.rate_hz
    return max(OCCLUSION_HOLD_S, HOLD_PERIODS / rate) if rate and rate > 0 else OCCLUSION_HOLD_S


def hold_joint_angles(held: dict[str, tuple[float, float]], values: Mapping[str, Any], channels: Channels,
                      t_s: float) -> dict[str, Any]:
    """``values`` with each ``joint_angle`` channel missing from this frame (or NaN) filled in with its last value
    in ``held``, if that is at most :func:`hold_s` old at session time ``t_s``.  ``held`` (key -> (value, t_s))
    is updated with this frame's finite joint angles.  Sample-and-hold: a frame carries only the streams that
    sampled since the previous frame, and the orthosis samples at 5 Hz while frames go out at 10 Hz or more."""
    out = dict(values)
    for key, c in channels.items():
        if c.role != "joint_angle":
            continue
        v = values.get(key)
        if v is not None and _finite(v):
            held[key] = (float(v), t_s)
            continue
        last = held.get(key)
        if last is not None and 0.0 <= t_s - last[1] <= hold_s(c):
            out[key] = last[0]
    return out


def orthosis_leg(hip_m: Vec3, theta_h_rad: float, theta_k_rad: float,
                 thigh_m: float = THIGH_M, shank_m: float = SHANK_M) -> tuple[Vec3, Vec3, Vec3]:
    """Hip, knee and ankle of one orthosis leg from the Lokomat's joint angles (thesis eqs. 4.15-4.16, Fig. 4.3).

    ``theta_1 = 3 pi / 2 + theta_h`` and ``theta_2 = theta_1 - theta_k`` are the anticlockwise angles of thigh and
    shank from the walking direction x, in the sagittal plane x-z (z up).
    """
    theta1 = 1.5 * math.pi + theta_h_rad
    theta2 = theta1 - theta_k_rad
    hx, hy, hz = hip_m
    knee = (hx + thigh_m * math.cos(theta1), hy, hz + thigh_m * math.sin(theta1))
    ankle = (knee[0] + shank_m * math.cos(theta2), hy, knee[2] + shank_m * math.sin(theta2))
    return hip_m, knee, ankle


def rope_forces_from_values(values: Mapping[str, Any], channels: Channels) -> dict[str, float]:
    """``{"left": lb, "right": lb}`` from the rope channels (``part == "rope"``, a side, unit lb or N); a
    ``tared_force`` channel wins over the raw ``force`` one."""
    raw: dict[str, float] = {}
    tared: dict[str, float] = {}
    for key, v in values.items():
        c = channels.get(key)
        if c is None or c.part != "rope" or c.side not in ("left", "right") or not _finite(v):
            continue
        if c.role not in ("force", "tared_force") or c.unit not in ("lb", "N"):
            continue
        lb = float(v) if c.unit == "lb" else float(v) * LB_PER_N
        (tared if c.role == "tared_force" else raw)[c.side] = lb
    return {**raw, **tared}


def rope_arrows(forces: Mapping[str, float], markers: Mapping[str, Vec3]) -> list[tuple[Vec3, Vec3, str]]:
    """Arrows at the ASIS: ``(start, end, side)``, forward, 0.01 m per lb up to 0.6 m; slack ropes draw nothing."""
    out = []
    for side, f in sorted(forces.items()):
        if f <= 0.0:
            continue
        start = markers.get("LASI" if side == "left" else "RASI", ASIS_DEFAULT_M[side])
        length = min(ARROW_MAX_M, ARROW_M_PER_LB * f)
        out.append((start, (start[0] + length, start[1], start[2]), side))
    return out


@dataclass
class SceneModel:
    """Everything the scene shows for one frame (metres, viser's z-up world)."""

    points: list[Vec3] = field(default_factory=list)
    point_sides: list[str | None] = field(default_factory=list)
    segments: list[tuple[Vec3, Vec3, str | None]] = field(default_factory=list)
    arrows: list[tuple[Vec3, Vec3, str]] = field(default_factory=list)
    label: str = ""


def build_model(session_id: int, frame: Mapping[str, Any], channels: Channels, axes: Frame | None = None,
                lab_markers: Mapping[str, Vec3] | None = None) -> SceneModel:
    """A frame of the live stream -> the geometry of the scene (pure function, unit-tested).

    ``channels``: the session's channel descriptors (:func:`channels_from_message`): which value is what.
    ``axes``: the body frame to draw the markers in (the caller's smoothed one); by default this frame's own.
    ``lab_markers``: the markers to draw (the caller's, with short occlusions bridged); by default this frame's.
    """
    values = frame.get("values") or {}
    model = SceneModel()
    sides = marker_sides(channels)
    lab = dict(lab_markers) if lab_markers is not None else markers_from_values(values, channels)
    axes = axes or body_frame(lab)
    markers = to_body(lab, axes) if axes is not None else centre_horizontally(lab)
    for name, p in sorted(markers.items()):
        model.points.append(p)
        model.point_sides.append(sides.get(name))
    model.segments.extend(marker_segments(markers, sides))
    for side, a in sorted(joint_angles_from_values(values, channels).items(), key=lambda kv: str(kv[0])):
        y = {"left": HIP_HALF_WIDTH_M, "right": -HIP_HALF_WIDTH_M}.get(side, 0.0)  # type: ignore[arg-type]
        hip, knee, ankle = orthosis_leg((0.0, y, HIP_HEIGHT_M), a["hip"], a["knee"])
        model.segments.append((hip, knee, side))
        model.segments.append((knee, ankle, side))
        model.points.extend((hip, knee, ankle))
        model.point_sides.extend((side, side, side))
    model.arrows = rope_arrows(rope_forces_from_values(values, channels), markers)
    state = frame.get("state", "")
    phase = frame.get("phase")
    model.label = f"session {session_id} · {state}" + (f" · {phase}" if phase and state not in ENDED_STATES else "")
    return model


_serve_patch_lock = threading.Lock()
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "[::1]")


def allowed_origins(host: str, port: int) -> set[str]:
    """The origins the 3D view's own page can have: its port on the loopback names (and its host, if named)."""
    names = set(LOOPBACK_NAMES)
    if host not in ("", "0.0.0.0", "::"):
        names.add(f"[{host}]" if ":" in host else host)
    return {f"{scheme}://{n}:{port}".lower() for n in names for scheme in ("http", "https")}


def make_guard(secret: str, origins: Callable[[], set[str]]) -> Callable[[Any, Any, Any], Any]:
    """A ``process_request`` for websockets' ``serve`` that admits only ``/<secret>`` paths (the prefix is removed
    before viser's own handler sees an HTTP request) and only WebSockets from ``origins()`` (or without Origin:
    not a browser)."""
    prefix = f"/{secret}"

    def guard(inner: Any, connection: Any, request: Any) -> Any:
        path, sep, query = request.path.partition("?")
        head, rest = path[: len(prefix)], path[len(prefix):]
        if not hmac.compare_digest(head.encode(), prefix.encode()) or (rest and not rest.startswith("/")):
            return connection.respond(HTTPStatus.NOT_FOUND, "not found\n")
        if request.headers.get("Upgrade", "").lower() == "websocket":
            origin = request.headers.get("Origin")
            if origin is not None and origin.lower() not in origins():
                return connection.respond(HTTPStatus.FORBIDDEN, "origin not allowed\n")
            return inner(connection, request) if inner is not None else None
        if inner is None:
            return None
        return inner(connection, dataclasses.replace(request, path=(rest or "/") + sep + query))

    return guard


@contextlib.contextmanager
def _guarded_serve(guard: Callable[[Any, Any, Any], Any]) -> Iterator[None]:
    """While the block runs, ``websockets.asyncio.server.serve`` wraps the ``process_request`` it is given with
    ``guard`` (viser calls it once, from its server thread, before its constructor returns)."""
    import websockets.asyncio.server as ws_server

    with _serve_patch_lock:
        real = ws_server.serve

        def serve(*args: Any, process_request: Any = None, **kwargs: Any) -> Any:
            return real(*args, process_request=lambda c, r: guard(process_request, c, r), **kwargs)

        ws_server.serve = serve  # type: ignore[assignment, misc]
        try:
            yield
        finally:
            ws_server.serve = real  # type: ignore[misc]


class LiveScene:
    """The viser server and its scene.  ``LiveScene(host, port)``; ``on_frame(session_id, frame)``; ``stop()``.

    ``url`` (with the per-start secret path) is what a logged-in dashboard embeds; nothing else gets the scene."""

    def __init__(self, host: str, port: int, *, max_hz: float = MAX_UPDATE_HZ) -> None:
        import viser  # imported here: the service runs without the 3D view when viser is disabled

        self.secret = secrets.token_urlsafe(32)
        self.port = port
        self.host = host
        guard = make_guard(self.secret, lambda: allowed_origins(self.host, self.port))
        with _guarded_serve(guard):
            self.server = viser.ViserServer(host=host, port=port, label="RehabLoop 3D view", verbose=False)
        self.host = self.server.get_host()
        self.port = self.server.get_port()
        self.min_period_s = 1.0 / max_hz
        self.session_id: int | None = None
        self.ended = False
        self.updates = 0
        self.model: SceneModel | None = None
        self._latest: tuple[int, Mapping[str, Any]] | None = None
        #: channel descriptors per session (the hub's ``channels`` message), the newest few sessions
        self.channels: dict[int, dict[str, ChannelInfo]] = {}
        self._last_seen_wall = 0.0
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._handles: dict[str, Any] = {}
        self._axes: Frame | None = None
        self._axes_session: int | None = None
        self._seen: dict[str, tuple[Vec3, float]] = {}
        #: the session's last joint angles: key -> (value, session t_s) (:func:`hold_joint_angles`)
        self._held: dict[str, tuple[float, float]] = {}
        self._generation = 0
        self._shapes: dict[str, tuple[int, ...]] = {}
        scene = self.server.scene
        scene.set_up_direction("+z")
        scene.add_grid("/ground", width=3.0, height=3.0, cell_size=0.25, section_size=1.0)
        self._handles["label"] = scene.add_label("/label", "waiting for a session", position=(0.0, 0.0, 1.55),
                                                 font_size_mode="screen", font_screen_scale=1.6,
                                                 anchor="bottom-center")
        self.server.initial_camera.position = (1.7, -1.9, 1.3)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.7)
        gui = self.server.gui
        # no share button: it would open a tunnel to an outside server, and this view must stay on the machine
        gui.configure_theme(show_share_button=False, show_logo=False, brand_color=(11, 92, 171))
        gui.add_markdown("**RehabLoop live view.** Left side blue, right side vermillion; rope forces are arrows "
                         "at the ASIS (1 cm per lb).")
        gui.main_panel.minimize()
        self.server.on_client_connect(lambda _client: self._wake.set())
        self._thread = threading.Thread(target=self._run, name="viser-scene", daemon=True)
        self._thread.start()

    @property
    def path(self) -> str:
        """The secret path the scene is served under (``/<secret>/``)."""
        return f"/{self.secret}/"

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{host}:{self.port}{self.path}"

    # -- the asyncio loop calls this for every frame: keep it O(1) ------------------------------------------
    def on_frame(self, session_id: int, frame: Mapping[str, Any]) -> None:
        """A message of the live hub: a session's channel descriptors (once per run) or one of its frames."""
        if frame.get("type") == "channels":
            self.channels[session_id] = channels_from_message(frame)
            while len(self.channels) > 8:  # a long-running service sees many sessions: keep the newest
                del self.channels[next(iter(self.channels))]
            return
        now = time.monotonic()
        current = self.session_id
        if current is not None and session_id != current and not self.ended and now - self._last_seen_wall < 2.0:
            return  # keep following the running session
        if session_id == current and self.ended:
            return  # that session ended: the view stays stopped until another session streams
        if session_id != current:
            self.ended = False
        self.session_id = session_id
        self._last_seen_wall = now
        self._latest = (session_id, frame)
        self._wake.set()

    def stop(self) -> None:
        self._stopping.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        try:
            self.server.stop()
        except Exception:  # shutting down anyway
            log.exception("viser did not stop cleanly")

    # -- the scene thread -----------------------------------------------------------------------------------
    def _run(self) -> None:
        last = 0.0
        while not self._stopping.is_set():
            self._wake.wait(timeout=1.0)
            self._wake.clear()
            if self._stopping.is_set():
                break
            wait = self.min_period_s - (time.monotonic() - last)
            if wait > 0:
                time.sleep(wait)
            latest = self._latest
            if latest is None or not self.server.get_clients():
                continue  # nobody watches: do no work (a connecting browser wakes us)
            self._latest = None  # each frame is drawn once (viser replays the scene to browsers that join later)
            last = time.monotonic()
            try:
                self._apply(*latest)
            except Exception:  # the 3D view must never take the service down
                log.exception("3D view update failed")

    def _apply(self, session_id: int, frame: Mapping[str, Any]) -> None:
        if session_id != self._axes_session:
            self._axes, self._axes_session, self._seen, self._held = None, session_id, {}, {}
        now = time.monotonic()
        channels = self.channels.get(session_id, {})
        t_s = frame.get("t_s")
        if _finite(t_s):  # the orthosis samples slower than frames go out: hold its angles between samples
            frame = {**frame, "values": hold_joint_angles(self._held, frame.get("values") or {}, channels,
                                                          float(t_s))}  # type: ignore[arg-type]
        lab = markers_from_values(frame.get("values") or {}, channels)
        for name, p in lab.items():
            self._seen[name] = (p, now)
        for name, (p, at) in self._seen.items():  # a marker occluded for a moment keeps its last position
            if name not in lab and now - at <= OCCLUSION_HOLD_S:
                lab[name] = p
        self._axes = smooth_frame(self._axes, body_frame(lab))
        model = build_model(session_id, frame, channels, self._axes, lab)
        if frame.get("state") in ENDED_STATES:
            self.ended = True
            model.label += " · view stopped"
        self.model = model
        scene = self.server.scene
        self._handles["label"].text = model.label

        pts = np.array(model.points or [(0.0, 0.0, 0.0)], dtype=np.float32)
        cols = np.array([SIDE_RGB[s] for s in model.point_sides] or [CENTRE_RGB], dtype=np.uint8)
        self._put("points", (len(pts),), lambda name: scene.add_point_cloud(
            name, pts, cols, point_size=0.035, point_shape="circle"), points=pts, colors=cols,
            visible=bool(model.points))

        segs = np.array([(a, b) for a, b, _ in model.segments] or [((0, 0, 0), (0, 0, 0))], dtype=np.float32)
        seg_cols = np.array([(SIDE_RGB[s], SIDE_RGB[s]) for _, _, s in model.segments] or [(CENTRE_RGB, CENTRE_RGB)],
                            dtype=np.uint8)
        self._put("segments", (len(segs),), lambda name: scene.add_line_segments(
            name, segs, seg_cols, thickness=0.02), points=segs, colors=seg_cols,
            visible=bool(model.segments))

        arr = np.array([(a, b) for a, b, _ in model.arrows] or [((0, 0, 0), (0.001, 0, 0))], dtype=np.float32)
        arr_cols = np.array([SIDE_RGB[s] for _, _, s in model.arrows] or [CENTRE_RGB], dtype=np.uint8)
        self._put("arrows", (len(arr),), lambda name: scene.add_arrows(
            name, arr, arr_cols, shaft_radius=0.012, head_radius=0.03, head_length=0.06),
            points=arr, colors=arr_cols, visible=bool(model.arrows))
        self.updates += 1

    def _put(self, key: str, shape: tuple[int, ...], create: Any, *, points: np.ndarray, colors: np.ndarray,
             visible: bool) -> None:
        """Update a node in place, or replace it when its number of elements changed.

        The replacement gets a new name: viser keeps the latest message per node name, so removing and re-adding
        one name in quick succession can leave a client with the old geometry.
        """
        handle = self._handles.get(key)
        if handle is None or self._shapes.get(key) != shape:
            if handle is not None:
                handle.remove()
            self._generation += 1
            handle = create(f"/patient/{key}_{self._generation}")
            self._handles[key] = handle
            self._shapes[key] = shape
        else:
            handle.points = points
            handle.colors = colors
        handle.visible = visible
