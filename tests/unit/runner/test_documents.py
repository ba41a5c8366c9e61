"""The typed documents of issue 12: the live frame's JSON keeps the shape the dashboard and API_CONTRACT.md
rely on, the protocol's part round-trips, descriptors carry the producer's spec, and all of it crosses the
session process's pipe (pickle)."""

from __future__ import annotations

import pickle

import pytest

from backend.domain.devices.base import ChannelSpec, StreamSpec
from backend.domain.runner.documents import (
    ChannelInfo,
    LiveDoc,
    ProtocolLive,
    RunStart,
    channels_message,
    describe_streams,
)

#: the frame's keys before it was typed (the runner built this dict by hand), in order
FRAME_KEYS = ["type", "session_id", "t_s", "sample_t_s", "sample_wall_time_s", "wall_time_s", "state",
              "reason", "phase", "phase_index", "phase_elapsed_s", "phase_duration_s", "patient_view",
              "values", "series", "live", "alarms"]


def live_doc(parts: dict) -> LiveDoc:
    return LiveDoc(session_id=3, t_s=1.5, sample_t_s=1.49, sample_wall_time_s=None, wall_time_s=1e9,
                   state="running", reason=None, phase="B", phase_index=2, phase_elapsed_s=0.5,
                   phase_duration_s=60.0,
                   patient_view="target", values={"s.a_lb": 1.0}, series={"s.a_lb": [[1.49], [1.0]]},
                   live=ProtocolLive.of(parts), alarms=[])


def test_live_doc_json_keeps_the_frame_shape() -> None:
    parts = {"display": {"target": 10.0, "unit": "W"}, "advance_blocked": "calibrating", "cycles": 4}
    frame = live_doc(parts).to_json()
    assert list(frame) == FRAME_KEYS
    assert frame["type"] == "frame" and frame["live"] == parts  # every key the protocol set, as set
    assert live_doc({}).to_json()["live"] == {}  # typed parts left unset are not invented


def test_protocol_live_types_the_parts_viewers_rely_on() -> None:
    p = ProtocolLive.of({"display": {"estimate": 3.0}, "advance_blocked": None, "vo2": {"avg": 1.0}})
    assert p.display == {"estimate": 3.0} and p.advance_blocked is None and p.other == {"vo2": {"avg": 1.0}}


def test_descriptors_carry_the_producers_spec_in_column_order() -> None:
    stream = StreamSpec("load_cells", 60.0, (
        ChannelSpec("left_force_lb", "lb", -5, 55, side="left", role="force", part="rope"),
        ChannelSpec("LASI_x_mm", "mm", -5000, 5000, side="left", role="marker", part="LASI", axis="x")))
    infos = describe_streams([stream])
    keys = [(c.key, c.column) for c in infos]
    assert keys == [("load_cells.left_force_lb", 0), ("load_cells.LASI_x_mm", 1)]
    msg = channels_message(3, infos)
    assert msg["type"] == "channels" and msg["session_id"] == 3
    assert msg["channels"][1] == {"key": "load_cells.LASI_x_mm", "stream": "load_cells",
                                  "name": "LASI_x_mm", "unit": "mm", "side": "left", "role": "marker",
                                  "part": "LASI", "axis": "x", "rate_hz": 60.0}


def test_a_spec_with_an_unknown_role_or_side_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown role"):
        ChannelSpec("x", "lb", 0, 1, role="forse")
    with pytest.raises(ValueError, match="side"):
        ChannelSpec("x", "lb", 0, 1, side="L")  # type: ignore[arg-type]  # the wrong value is the point


def test_documents_cross_the_session_process_pipe() -> None:
    doc = live_doc({"display": {"target": 1.0}, "cycles": 2})
    assert pickle.loads(pickle.dumps(doc)) == doc
    info = ChannelInfo("s", "a_lb", "lb", 60.0, 0, "right", "tared_force", "rope")
    start = RunStart(3, "aba_gait", [], [info], 250.0)
    assert pickle.loads(pickle.dumps(start)) == start


def test_the_simulated_producers_declare_what_their_channels_are() -> None:
    """Every channel of the NDT, bench and Lokomat stations says its role (none left at the default), and every
    channel of one leg or rope says its side: a viewer needs nothing from the names."""
    from backend.domain.protocols.work_rate_feedback import work_rate_record_spec
    from sim_devices.bench_station.station import BENCH_INFO
    from sim_devices.lokomat.presets import make_lokomat_station
    from sim_devices.ndt.station import NDT_INFO

    streams = [*NDT_INFO.streams, *BENCH_INFO.streams, *make_lokomat_station("lokomat_s1", 0).info.streams]
    for c in describe_streams(streams):
        assert c.role != "measured", c.key
        assert c.side in ("left", "right") or c.part in ("SACR",), c.key
    roles = {c.name: c.role for c in describe_streams([work_rate_record_spec(100.0)])}
    assert roles["target_w"] == "reference" and roles["estimate_w"] == "estimate"
