"""backend/api/scene.py without a browser: the geometry it draws, checked against hand computations, and the viser
server it runs (loopback only, HTTP page served, frames applied at most 30 times a second, O(1) on the event loop).

These need no browser and are not marked ``browser`` (they run in ``make test-fast``).
"""

from __future__ import annotations

import dataclasses
import math
import urllib.request

import pytest

from backend.api import scene as sc
from backend.domain.protocols.aba_gait import AbaGait
from backend.domain.protocols.device_check import DeviceCheck
from backend.domain.runner.documents import ChannelInfo, channels_message, describe_streams
from sim_devices.bench_station.station import BENCH_INFO
from sim_devices.lokomat.presets import make_lokomat_station
from sim_devices.ndt.station import NDT_INFO
from sim_devices.ndt.walker import HELEN_HAYES_MARKERS
from tests.browser.live_server import free_port


# ------------------------------------------------------------------------------------------------ pure geometry
def test_orthosis_leg_hand_computed_poses() -> None:
    hip = (0.0, 0.09, 0.92)
    # standing: thigh and shank hang straight down (theta_1 = 3 pi / 2, thesis eq. 4.15)
    _, knee, ankle = sc.orthosis_leg(hip, 0.0, 0.0, thigh_m=0.4, shank_m=0.5)
    assert knee == pytest.approx((0.0, 0.09, 0.52), abs=1e-12)
    assert ankle == pytest.approx((0.0, 0.09, 0.02), abs=1e-12)
    # sitting: hip flexed 90 deg puts the thigh forward, knee flexed 90 deg puts the shank straight down (eq. 4.16)
    _, knee, ankle = sc.orthosis_leg(hip, math.pi / 2, math.pi / 2, thigh_m=0.4, shank_m=0.5)
    assert knee == pytest.approx((0.4, 0.09, 0.92), abs=1e-12)
    assert ankle == pytest.approx((0.4, 0.09, 0.42), abs=1e-12)


@pytest.mark.parametrize("theta_h, theta_k", [(0.3, 0.6), (-0.2, 0.05), (0.44, 1.12)])
def test_orthosis_leg_matches_angles_from_the_vertical(theta_h: float, theta_k: float) -> None:
    """Independent formulation: the thigh is theta_h forward of the downward vertical, the shank theta_h - theta_k."""
    hip = (0.1, -0.09, 0.9)
    _, knee, ankle = sc.orthosis_leg(hip, theta_h, theta_k)
    kx = hip[0] + sc.THIGH_M * math.sin(theta_h)
    kz = hip[2] - sc.THIGH_M * math.cos(theta_h)
    ax = kx + sc.SHANK_M * math.sin(theta_h - theta_k)
    az = kz - sc.SHANK_M * math.cos(theta_h - theta_k)
    assert knee == pytest.approx((kx, hip[1], kz), abs=1e-12)
    assert ankle == pytest.approx((ax, hip[1], az), abs=1e-12)
    assert math.dist(hip, knee) == pytest.approx(sc.THIGH_M) and math.dist(knee, ankle) == pytest.approx(sc.SHANK_M)


# --------------------------------------------------------------------------------------------- the producers' specs
# The channels come from the producers' own declarations (the NDT and bench stations' streams, the protocols'
# derived_streams(), the Lokomat's orthosis stream), described as the runner describes them in its start
# document and the hub sends them: the scene must understand exactly what the producers emit.
def _descriptors(streams) -> dict[str, ChannelInfo]:  # noqa: ANN001
    message = channels_message(1, describe_streams(streams))
    return sc.channels_from_message(message)


def aba_gait_streams() -> list:
    """The NDT station's streams and the derived streams aba_gait's run declares (what a session records)."""
    d = AbaGait()
    run = d.create_run(d.parse_params({}), NDT_INFO, {"paretic_side": "left"})
    return [*NDT_INFO.streams, *run.derived_streams()]


def device_check_bench_streams() -> list:
    d = DeviceCheck()
    run = d.create_run(d.parse_params({}), BENCH_INFO, {})
    return [*BENCH_INFO.streams, *run.derived_streams()]


NDT = _descriptors(aba_gait_streams())
BENCH = _descriptors(device_check_bench_streams())
LOKOMAT = _descriptors(make_lokomat_station("lokomat_s1", 0).info.streams)


def test_the_3d_view_draws_aba_gaits_tared_rope_force() -> None:
    """The bug of issue 12: aba_gait emits force_ref.<side>_force_tared_lb, the scene's name pattern wanted
    <side>_force_lb_tared, so the tared rope force was never drawn (the raw load cell was, or nothing)."""
    tared = [k for k, c in NDT.items() if c.role == "tared_force"]
    assert sorted(tared) == ["force_ref.left_force_tared_lb", "force_ref.right_force_tared_lb"]
    values = {"load_cells.left_force_lb": 12.4, "load_cells.right_force_lb": 3.1,  # raw: tare 2.4 / 1.1 lb
              "force_ref.left_force_tared_lb": 10.0, "force_ref.right_force_tared_lb": 2.0,
              "force_ref.left_ref_lb": 30.0, "force_ref.right_ref_lb": 30.0,  # a set point: not drawn
              "load_cells.left_overload": 0.0}
    assert sc.rope_forces_from_values(values, NDT) == {"left": 10.0, "right": 2.0}
    model = sc.build_model(1, {"state": "running", "phase": "B", "values": values}, NDT)
    arrows = {side: math.dist(a, b) for a, b, side in model.arrows}
    assert arrows == pytest.approx({"left": 0.10, "right": 0.02})  # 0.01 m per tared lb, not per raw lb
    # before the tare phase ends there is no tared value yet: the raw load cell is drawn
    raw_only = {k: v for k, v in values.items() if not k.startswith("force_ref.")}
    assert sc.rope_forces_from_values(raw_only, NDT) == {"left": 12.4, "right": 3.1}


def test_device_checks_tared_channels_are_drawn_from_its_own_spec() -> None:
    assert {k for k, c in BENCH.items() if c.role == "tared_force"} == {"tared.left_force_lb_tared",
                                                                         "tared.right_force_lb_tared"}
    values = {"load_cells.left_force_lb": 12.0, "tared.left_force_lb_tared": 10.0,
              "load_cells.right_force_lb": 4.0, "tared.right_force_lb_tared": 80.0}
    forces = sc.rope_forces_from_values(values, BENCH)
    assert forces == {"left": 10.0, "right": 80.0}


def test_without_descriptors_names_alone_draw_nothing() -> None:
    """No name parsing left: a frame whose channels were not described draws no marker, force or leg."""
    m = sc.build_model(1, bench_frame(), {})
    assert m.points == [] and m.segments == [] and m.arrows == []


def test_markers_are_metres_centred_on_the_pelvis_and_incomplete_ones_dropped() -> None:
    values = {"mocap.LASI_x_mm": 1100.0, "mocap.LASI_y_mm": 2120.0, "mocap.LASI_z_mm": 950.0,
              "mocap.RASI_x_mm": 1100.0, "mocap.RASI_y_mm": 1880.0, "mocap.RASI_z_mm": 960.0,
              "mocap.LHEE_x_mm": 900.0, "mocap.LHEE_y_mm": 2100.0, "mocap.LHEE_z_mm": 60.0,
              "mocap.RHEE_x_mm": None, "mocap.RHEE_y_mm": 1900.0, "mocap.RHEE_z_mm": 60.0,  # occluded
              "mocap.LTOE_x_mm": float("nan"), "mocap.LTOE_y_mm": 1.0, "mocap.LTOE_z_mm": 1.0,
              "load_cells.left_force_lb": 3.0}
    m = sc.centre_horizontally(sc.markers_from_values(values, NDT))
    assert set(m) == {"LASI", "RASI", "LHEE"}
    assert m["LASI"] == pytest.approx((0.0, 0.12, 0.95))
    assert m["RASI"] == pytest.approx((0.0, -0.12, 0.96))
    assert m["LHEE"] == pytest.approx((-0.2, 0.1, 0.06))


def test_every_ndt_marker_is_described_with_its_side() -> None:
    sides = sc.marker_sides(NDT)
    assert len(sides) == 16 and set(sides) == set(HELEN_HAYES_MARKERS)
    assert sides["LASI"] == "left" and sides["RHEE"] == "right"


def test_helen_hayes_segments_connect_the_markers_present() -> None:
    names = ["LASI", "RASI", "SACR", "LKNE", "LANK", "LHEE", "LTOE", "RKNE"]
    markers = {n: (float(i), 0.0, 0.0) for i, n in enumerate(names)}
    sides = {**sc.marker_sides(NDT), "SACR": None}  # the NDT set has no SACR: a centre marker
    segs = {(a[0], b[0], side) for a, b, side in sc.marker_segments(markers, sides)}
    idx = {n: float(i) for i, n in enumerate(names)}
    expected = {(idx["LASI"], idx["RASI"], None), (idx["LASI"], idx["SACR"], None), (idx["RASI"], idx["SACR"], None),
                (idx["LASI"], idx["LKNE"], "left"), (idx["LKNE"], idx["LANK"], "left"),
                (idx["LANK"], idx["LHEE"], "left"), (idx["LHEE"], idx["LTOE"], "left"),
                (idx["LANK"], idx["LTOE"], "left"), (idx["RASI"], idx["RKNE"], "right")}
    assert segs == expected


def test_rope_arrows_at_the_asis_scaled_by_force_slack_hidden() -> None:
    forces = {"left": 10.0, "right": 80.0}
    asis = {"LASI": (0.0, 0.12, 0.95)}
    arrows = {side: (a, b) for a, b, side in sc.rope_arrows(forces, asis)}
    assert arrows["left"][0] == (0.0, 0.12, 0.95)
    assert arrows["left"][1] == pytest.approx((0.10, 0.12, 0.95))  # 10 lb x 0.01 m/lb
    assert arrows["right"][0] == sc.ASIS_DEFAULT_M["right"]  # no RASI marker: the default ASIS
    assert math.dist(*arrows["right"]) == pytest.approx(sc.ARROW_MAX_M)  # 80 lb is capped at 0.6 m
    assert sc.rope_arrows({"left": 0.0, "right": -1.0}, asis) == []


def test_joint_angles_of_the_lokomat_per_side_and_in_degrees() -> None:
    angles = {c.key: c for c in LOKOMAT.values() if c.role == "joint_angle"}
    assert len(angles) == 4 and {(c.side, c.part) for c in angles.values()} == {
        ("left", "hip"), ("left", "knee"), ("right", "hip"), ("right", "knee")}
    values = {k: 0.2 if c.part == "hip" else 0.5 for k, c in angles.items()}
    values.update({k: 100.0 for k, c in LOKOMAT.items() if c.role == "force"})  # drive forces: not angles
    legs = sc.joint_angles_from_values(values, LOKOMAT)
    assert legs == {"left": {"hip": 0.2, "knee": 0.5}, "right": {"hip": 0.2, "knee": 0.5}}
    # a device declaring degrees: converted (the unit comes from the descriptor, not from the name)
    in_deg = {k: dataclasses.replace(c, unit="deg") for k, c in LOKOMAT.items()}
    legs = sc.joint_angles_from_values({k: 30.0 for k in angles}, in_deg)
    assert legs["right"] == pytest.approx({"hip": math.radians(30), "knee": math.radians(30)})


def test_build_model_colours_and_label() -> None:
    frame = {"state": "running", "phase": "B", "values": {
        k: 0.0 for k, c in LOKOMAT.items() if c.role == "joint_angle"}}
    m = sc.build_model(7, frame, LOKOMAT)
    assert m.label == "session 7 · running · B"
    assert len(m.segments) == 4 and {s for _, _, s in m.segments} == {"left", "right"}
    left_hip = [p for p, s in zip(m.points, m.point_sides) if s == "left"][0]
    assert left_hip == (0.0, sc.HIP_HALF_WIDTH_M, sc.HIP_HEIGHT_M)
    assert sc.SIDE_RGB["left"] == (0, 114, 178) and sc.SIDE_RGB["right"] == (184, 78, 0)  # = css/app.css


# ------------------------------------------------------------------------------------------------ the viser server
@pytest.fixture(scope="module")
def viser_scene():  # noqa: ANN201 - one viser server for the module: starting and stopping one takes ~1.5 s
    s = sc.LiveScene("127.0.0.1", free_port())
    yield s
    s.stop()


@pytest.fixture
def live_scene(viser_scene: sc.LiveScene) -> sc.LiveScene:
    viser_scene.session_id, viser_scene.ended, viser_scene._latest = None, False, None
    for sid in (1, 2, 3):  # what the hub hands every listener when a run starts: the bench's descriptors
        viser_scene.on_frame(sid, channels_message(sid, describe_streams(device_check_bench_streams())))
    return viser_scene


def bench_frame(state: str = "running", x_mm: float = 100.0) -> dict:
    v = {}
    for name, (x, y, z) in {"LASI": (x_mm, 120.0, 950.0), "RASI": (x_mm, -120.0, 950.0),
                            "LHEE": (x_mm - 200, 100.0, 60.0), "RHEE": (x_mm + 150, -100.0, 60.0)}.items():
        v[f"mocap.{name}_x_mm"], v[f"mocap.{name}_y_mm"], v[f"mocap.{name}_z_mm"] = x, y, z
    v["tared.left_force_lb_tared"] = 15.0
    v["tared.right_force_lb_tared"] = 5.0
    return {"state": state, "phase": "stream", "values": v}


def test_viser_serves_its_page_on_loopback_only(live_scene: sc.LiveScene) -> None:
    assert live_scene.host == "127.0.0.1"
    assert live_scene.url == f"http://127.0.0.1:{live_scene.port}{live_scene.path}"  # behind the secret path
    with urllib.request.urlopen(live_scene.url, timeout=5) as r:
        body = r.read(4000).decode("utf-8", "replace")
        assert r.status == 200 and "<html" in body.lower()


def test_on_frame_only_hands_the_frame_over_and_follows_one_session(live_scene: sc.LiveScene) -> None:
    frames = [bench_frame(x_mm=float(i)) for i in range(5)]
    for f in frames:
        live_scene.on_frame(1, f)
    # on the event loop it only keeps the newest frame for the scene thread (_apply draws it); speed: bench/
    assert live_scene._latest == (1, frames[-1])
    live_scene.on_frame(2, bench_frame(x_mm=900.0))  # another session while session 1 streams: ignored
    assert live_scene.session_id == 1
    live_scene._apply(1, bench_frame("aborted"))  # what the scene thread does with the last frame
    assert live_scene.ended and live_scene.model.label.endswith("view stopped")
    live_scene.on_frame(1, bench_frame())  # frames of the ended session do not restart the view
    assert live_scene.ended
    live_scene.on_frame(2, bench_frame())  # a new session does
    assert live_scene.session_id == 2 and not live_scene.ended


def test_apply_builds_the_nodes_and_updates_them_in_place(live_scene: sc.LiveScene) -> None:
    live_scene._apply(3, bench_frame(x_mm=100.0))
    pts = live_scene._handles["points"]
    assert pts.points.shape == (4, 3) and pts.visible
    assert live_scene._handles["arrows"].points.shape == (2, 2, 3)
    first = pts
    for _ in range(30):  # the walker moved 0.3 m in the lab: the smoothed body frame follows it
        live_scene._apply(3, bench_frame(x_mm=400.0))  # same markers: the same node, new positions
    assert live_scene._handles["points"] is first
    lab = sc.markers_from_values(bench_frame(x_mm=400.0)["values"], BENCH)
    expected = sc.to_body(lab, sc.body_frame(lab))
    for p, n in zip(live_scene.model.points, sorted(lab)):
        assert p == pytest.approx(expected[n], abs=1e-6)


STANDING = {"LASI": (0.05, 0.12, 0.95), "RASI": (0.05, -0.12, 0.95), "LPSI": (-0.1, 0.05, 1.0),
            "RPSI": (-0.1, -0.05, 1.0), "LKNE": (0.06, 0.1, 0.5), "RKNE": (0.06, -0.1, 0.5),
            "LHEE": (-0.05, 0.1, 0.05), "RHEE": (-0.05, -0.1, 0.05),
            "LTOE": (0.15, 0.1, 0.0), "RTOE": (0.15, -0.1, 0.0)}


def _tracker(p: tuple[float, float, float], heading_rad: float) -> tuple[float, float, float]:
    """A right-handed tracker frame like the NDT simulator's: y up, a heading about the vertical, its own origin."""
    x, y, z = p
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    xh, yh = c * x - s * y, s * x + c * y  # heading about the vertical
    return (1.7 + xh, 0.4 + z, -2.2 - yh)  # (x_lab, y_lab = up, z_lab): det = +1, a rotation, not a mirror


@pytest.mark.parametrize("heading_rad", [0.0, 0.6, 2.5, -1.9])
def test_body_frame_is_the_same_whatever_the_trackers_axes(heading_rad: float) -> None:
    """Rigid motions of the lab frame (rotation, y-up relabelling, translation) do not change the drawn walker."""
    lab = {n: _tracker(p, heading_rad) for n, p in STANDING.items()}
    ref = sc.to_body(STANDING, sc.body_frame(STANDING))
    got = sc.to_body(lab, sc.body_frame(lab))
    for n in STANDING:
        assert got[n] == pytest.approx(ref[n], abs=1e-9)
    # and it is upright: the feet on the floor, the pelvis ~0.95 m above it, left markers on the left
    assert min(got[n][2] for n in ("LTOE", "RTOE", "LHEE", "RHEE")) == pytest.approx(0.0, abs=1e-9)
    assert 0.9 < got["LASI"][2] < 1.0 and got["LASI"][1] > 0 > got["RASI"][1]
    assert got["LTOE"][0] > got["LHEE"][0]  # toes in front of the heels: forward is forward


def test_smoothed_frame_stays_orthonormal() -> None:
    a = sc.body_frame(STANDING)
    tilted = {n: _tracker(p, 0.3) for n, p in STANDING.items()}
    b = sc.body_frame(tilted)
    f = sc.smooth_frame(a, b, alpha=0.5)
    _, fx, fy, fz = f
    for u in (fx, fy, fz):
        assert sc._dot(u, u) == pytest.approx(1.0)
    assert sc._dot(fx, fy) == pytest.approx(0.0, abs=1e-12) and sc._dot(fy, fz) == pytest.approx(0.0, abs=1e-12)


# ------------------------------------------------------------------ issue 18, found 10: the Lokomat's orthosis legs
def test_build_model_draws_both_orthosis_legs_at_hand_computed_points() -> None:
    """Known hip and knee angles -> known knee and ankle points per leg, the pelvis fixed over the treadmill."""
    angles = {"left": (0.3, 0.6), "right": (-0.2, 0.1)}  # (hip, knee) rad: one leg in swing, one in stance
    values = {k: angles[c.side][0 if c.part == "hip" else 1] for k, c in LOKOMAT.items() if c.role == "joint_angle"}
    m = sc.build_model(1, {"state": "running", "phase": "rest", "values": values}, LOKOMAT)
    segs = {(side, round(a[2], 6)): (a, b) for a, b, side in m.segments}
    assert len(m.segments) == 4
    for side, y in (("left", sc.HIP_HALF_WIDTH_M), ("right", -sc.HIP_HALF_WIDTH_M)):
        th, tk = angles[side]
        knee = (sc.THIGH_M * math.sin(th), y, sc.HIP_HEIGHT_M - sc.THIGH_M * math.cos(th))  # thigh th from vertical
        ankle = (knee[0] + sc.SHANK_M * math.sin(th - tk), y, knee[2] - sc.SHANK_M * math.cos(th - tk))
        thigh = segs[(side, sc.HIP_HEIGHT_M)]
        assert thigh[0] == pytest.approx((0.0, y, sc.HIP_HEIGHT_M)) and thigh[1] == pytest.approx(knee, abs=1e-12)
        shank = segs[(side, round(knee[2], 6))]
        assert shank[0] == pytest.approx(knee, abs=1e-12) and shank[1] == pytest.approx(ankle, abs=1e-12)


def test_joint_angles_are_held_between_the_orthosis_samples() -> None:
    """A frame carries only the streams that sampled since the frame before: the 5 Hz orthosis is in one frame in
    two at the Lokomat protocols' 10 Hz ticks.  Its angles are held for 2.5 sample periods (0.5 s at 5 Hz) of
    session time, no longer."""
    keys = [k for k, c in LOKOMAT.items() if c.role == "joint_angle"]
    assert {LOKOMAT[k].rate_hz for k in keys} == {5.0}
    held: dict[str, tuple[float, float]] = {}
    sample = {k: 0.25 for k in keys}
    assert sc.hold_joint_angles(held, {"commands.gait_speed_m_s": 0.5, **sample}, LOKOMAT, 10.0) == {
        "commands.gait_speed_m_s": 0.5, **sample}
    between = sc.hold_joint_angles(held, {"commands.gait_speed_m_s": 0.5}, LOKOMAT, 10.1)
    assert {k: between[k] for k in keys} == sample  # held
    assert len(sc.build_model(1, {"values": between}, LOKOMAT).segments) == 4
    assert sc.hold_joint_angles(held, {LOKOMAT[keys[0]].key: None}, LOKOMAT, 10.5)[keys[0]] == 0.25  # NaN: held
    stale = sc.hold_joint_angles(held, {}, LOKOMAT, 10.51)  # the orthosis stopped sampling: nothing is made up
    assert not any(k in stale for k in keys)


def lokomat_live_frames(monkeypatch: pytest.MonkeyPatch, protocol: str = "set", preset_id: str = "lokomat_s1",
                        seconds: float = 6.0, fps: float = 30.0) -> list[dict]:
    """A ``protocol`` session on a simulated Lokomat preset run by the real runner, its live frames made as they
    are in real time: at most ``fps`` frames per second of session time and one per control tick (the runner
    paces them by ``time.monotonic``, here the simulated clock's time), aborted after ``seconds``; the hub's
    channels message first."""
    import types

    from backend.domain.protocols.registry import default_registry
    from backend.domain.runner import runner as runner_mod
    from backend.domain.runner.clocks import SimClock
    from backend.domain.runner.documents import LiveDoc, RunStart
    from sim_devices.presets import get

    clock = SimClock()
    fake_time = types.SimpleNamespace(**{n: getattr(runner_mod.time, n) for n in dir(runner_mod.time)
                                         if not n.startswith("_")})
    fake_time.monotonic = clock.now
    monkeypatch.setattr(runner_mod, "time", fake_time)
    d = default_registry().get(protocol)
    preset = get(preset_id)
    patient = {**preset.patient, "code": preset_id}
    out: list[dict] = []
    runner: runner_mod.SessionRunner

    def subscriber(doc: object) -> None:
        if isinstance(doc, RunStart):
            out.append(channels_message(1, doc.channels))
        elif isinstance(doc, LiveDoc):
            out.append(doc.to_json())
            if doc.t_s >= seconds and doc.state == "running":
                runner.command("abort")

    runner = runner_mod.SessionRunner(session_id=1, definition=d, params=d.parse_params({}),
                                      station=preset.make_station(1, patient), clock=clock, patient=patient,
                                      subscribers=[subscriber], live_fps=fps)
    runner.run_blocking()
    return out


@pytest.mark.parametrize("protocol, preset_id", [("set", "lokomat_s1"), ("vo2_identification", "vo2_sa")])
def test_a_lokomat_sessions_live_frames_draw_both_legs_in_every_frame(
        live_scene: sc.LiveScene, monkeypatch: pytest.MonkeyPatch, protocol: str, preset_id: str) -> None:
    """The bug: the legs were drawn only from the frames that carried an orthosis sample (one in two), the nodes
    replaced at each change: the view showed a floor and a dot."""
    messages = lokomat_live_frames(monkeypatch, protocol, preset_id)
    live_scene.on_frame(9, messages[0])
    frames = messages[1:]
    assert len(frames) > 50
    carrying = [f for f in frames if "orthosis.left_hip_angle_rad" in f["values"]]
    assert len(carrying) < 0.6 * len(frames)  # the 5 Hz orthosis is in one frame in two (10 Hz ticks)
    first = frames.index(carrying[0])
    drawn, node = 0, None
    for f in frames[first:]:
        if f["state"] != "running":
            continue
        live_scene._apply(9, f)
        segs = live_scene._handles["segments"]
        assert segs.visible and segs.points.shape == (4, 2, 3), f["t_s"]  # thigh and shank of both legs
        assert {s for _, _, s in live_scene.model.segments} == {"left", "right"}
        assert live_scene._handles["points"].points.shape == (6, 3)  # hip, knee, ankle per leg
        node = node or segs
        assert segs is node  # updated in place, never replaced
        drawn += 1
    assert drawn > 50
    # the legs are where the held angles put them: the newest orthosis sample of the last frame drawn
    last = [f for f in frames[first:] if f["state"] == "running" and "orthosis.left_hip_angle_rad" in f["values"]][-1]
    _, knee, _ = sc.orthosis_leg((0.0, sc.HIP_HALF_WIDTH_M, sc.HIP_HEIGHT_M),
                                 last["values"]["orthosis.left_hip_angle_rad"],
                                 last["values"]["orthosis.left_knee_angle_rad"])
    assert knee in live_scene.model.points
