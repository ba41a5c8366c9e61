"""C3D content and the uniform grid on hand-made records: each sample keeps its own frame, joint angles become
Plug-in Gait style angle points, analog channels are held over their own period, nothing to write is refused."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from backend.services.exports.c3d_export import build_content, write_c3d
from backend.services.exports.common import SessionMeta, frame_indices, grid_shift_frames
from tests.unit.exports.records import PHASE_EVENTS, record, stream


def test_jittered_60_hz_samples_on_4_ms_ticks_each_keep_a_frame() -> None:
    # a 60 Hz device read on a 250 Hz loop: time stamps on 4 ms ticks, 16 or 20 ms apart
    rng = np.random.default_rng(1)
    t = np.ceil((np.arange(600) / 60.0 + rng.uniform(0.0, 0.008, 600)) / 0.004) * 0.004
    nearest = np.rint(t * 60).astype(int)
    assert len(np.unique(nearest)) < len(t)  # nearest-frame rounding alone puts two samples on one frame
    k = frame_indices(t, 60.0)
    assert np.all(np.diff(k) >= 1)
    assert grid_shift_frames(t, 60.0) < 1.0


def test_joint_angles_are_angle_points_and_analogs_are_held() -> None:
    t = np.arange(0, 2.0, 0.01)  # 100 Hz
    knee = np.radians(30 + 10 * np.sin(t))
    rec = record("sckafo_walk", [
        stream("joints", 100.0, t, {"knee_right_rad": knee}, "rad", role="joint_angle", side="right", part="knee"),
        stream("load", 50.0, t[::2], {"force_n": np.arange(100.0)}, "N", role="force"),
        stream("cmd", 20.0, t[::5], {"v": np.arange(40.0) / 4}, "V", role="command"),
    ], events=PHASE_EVENTS, end_t_s=1.99)
    c = build_content(rec, "vicon")
    assert c.point_labels == ["RKneeAngles"] and c.angle_labels == ["RKneeAngles"]
    assert np.allclose(c.points[0, 0, :200], np.degrees(knee).astype(np.float32))
    assert np.all(c.points[1:, 0, :200] == 0)
    assert c.analog_rate_hz == 100 and c.analog_rates_hz == [50, 20]
    assert np.array_equal(c.analogs[0, ::2][:100], np.arange(100.0, dtype=np.float32))
    assert np.array_equal(c.analogs[0, 1::2][:100], np.arange(100.0, dtype=np.float32))  # held over 2 samples
    assert np.array_equal(c.analogs[1, ::5][:40], (np.arange(40.0) / 4).astype(np.float32))
    assert [e[0] for e in c.events] == ["rest", "active"]  # phases as General events (no markers: no gait)


def test_file_round_trip_keeps_subject_and_units(tmp_path: Path) -> None:
    import ezc3d

    t = np.arange(0, 1.0, 0.01)
    rec = record("aba_gait", [stream("mocap", 100.0, t, {"LHEE_x_mm": t * 1000, "LHEE_y_mm": t, "LHEE_z_mm": -t},
                                     "mm", role="marker", part="LHEE", side="left", axes="xyz")], end_t_s=0.99)
    meta = SessionMeta(7, "aba_gait", "completed", "9.9.9", operator="someone")
    path = str(tmp_path / "x.c3d")
    content = write_c3d(rec, meta, path)
    c = ezc3d.c3d(path)
    assert c["parameters"]["SUBJECTS"]["NAMES"]["value"] == ["P-07"]
    assert c["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    assert c["parameters"]["MANUFACTURER"]["VERSION_LABEL"]["value"] == ["9.9.9"]
    assert np.array_equal(c["data"]["points"][:3], content.points.astype(np.float64), equal_nan=True)
    assert c["data"]["points"][0, 0, 50] == pytest.approx(500.0)
    assert not math.isnan(c["data"]["points"][0, 0, 99])


def test_nothing_to_write_is_refused() -> None:
    rec = record("vo2_control", [stream("heart_rate", 1.0, [0.0, 1.0], {"hr_bpm": [80.0, 81.0]}, "1/min")])
    with pytest.raises(ValueError, match="neither markers nor joint angles"):
        build_content(rec)
    with pytest.raises(ValueError, match="convention"):
        build_content(rec, "qualisys")  # type: ignore[arg-type]
