"""BIDS export of a SCKAFO-like record: the station measures the knee angles (``joints``), the gait detector and
the knee controller record the same angles held on the 1 kHz loop tick (``gait``, ``ctrl_knee``).  Each angle is
written once, by the stream that measured it; a derived angle that is not a held copy is still written; the
official validator finds no error."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np

from backend.core.settings import PROJECT_ROOT
from backend.services.exports.bids_export import angle_copies, held_copy, write_dataset
from backend.services.exports.common import SessionMeta, frame_indices
from tests.unit.exports.records import PHASE_EVENTS, record, stream

VALIDATOR = PROJECT_ROOT / "node_modules" / ".bin" / "bids-validator"


def _held(t_loop: np.ndarray, t_dev: np.ndarray, v_dev: np.ndarray) -> np.ndarray:
    """The device's latest sample at each loop tick (NaN before the first), as a controller records it."""
    idx = np.searchsorted(t_dev, t_loop, side="right") - 1
    out = v_dev[np.maximum(idx, 0)].copy()
    out[idx < 0] = np.nan
    return out


def _sckafo_like() -> tuple[object, np.ndarray]:
    rng = np.random.default_rng(2)
    t_dev = np.arange(2000) / 1000.0 + rng.uniform(0.0, 0.0008, 2000)  # the station's jittered 1 kHz samples
    t_loop = np.arange(2000) / 1000.0  # the control loop's ticks
    knee_r, knee_l = 20 + 30 * np.sin(4 * t_dev), 20 + 30 * np.cos(4 * t_dev)
    joints = stream("joints", 1000.0, t_dev, {"knee_right_deg": knee_r}, "deg", role="joint_angle",
                    side="right", part="knee")
    joints_l = stream("joints", 1000.0, t_dev, {"knee_left_deg": knee_l}, "deg", role="joint_angle",
                      side="left", part="knee")
    # one stream with both sides (the helper gives one side per stream: merge by hand)
    from backend.domain.runner.documents import ChannelInfo
    from backend.domain.runner.record import StreamRecord

    chans = (joints.channels[0], ChannelInfo("joints", "knee_left_deg", "deg", 1000.0, 1, "left", "joint_angle",
                                             "knee", None))
    joints = StreamRecord("joints", chans, t_dev, np.column_stack([knee_r, joints_l.values[:, 0]]))
    gait = stream("gait", 1000.0, t_loop, {"knee_right_deg": _held(t_loop, t_dev, knee_r)}, "deg",
                  role="joint_angle", side="right", part="knee")
    ctrl = stream("ctrl_knee", 1000.0, t_loop, {"knee_right_deg": _held(t_loop, t_dev, knee_r)}, "deg",
                  role="joint_angle", side="right", part="knee")
    ref = stream("ctrl_ref", 1000.0, t_loop, {"ref_right_deg": np.full(2000, 10.0)}, "deg", role="reference",
                 side="right", part="knee")
    # an estimate of the angle that is no copy (smoothed): it is written, under its own stream
    smooth = stream("knee_filter", 1000.0, t_loop, {"knee_right_deg": np.convolve(
        _held(t_loop, t_dev, knee_r), np.ones(5) / 5, mode="same")}, "deg", role="joint_angle", side="right",
        part="knee")
    rec = record("sckafo_walk", [joints, gait, ctrl, ref, smooth], events=PHASE_EVENTS, end_t_s=1.999)
    return rec, knee_r


def test_held_copy_is_sample_and_hold_only() -> None:
    t_dev = np.array([0.0002, 0.0013, 0.0021])
    v = np.array([1.0, 2.0, 3.0])
    t_loop = np.array([0.0, 0.001, 0.002, 0.003])
    assert held_copy(t_loop, np.array([9.0, 1.0, 2.0, 3.0]), t_dev, v)  # before the first sample: not compared
    assert not held_copy(t_loop, np.array([9.0, 1.0, 2.5, 3.0]), t_dev, v)
    assert not held_copy(t_loop[:1], np.array([1.0]), t_dev, v)  # nothing to compare


def test_each_knee_angle_written_once_and_the_dataset_validates(tmp_path: Path) -> None:
    rec, knee_r = _sckafo_like()
    copies = angle_copies(rec)  # type: ignore[arg-type]
    assert copies == {("gait", 0): ("joints", "knee_right_deg"), ("ctrl_knee", 0): ("joints", "knee_right_deg")}
    root = tmp_path / "bids"
    write_dataset(root, [(rec, SessionMeta(7, "sckafo_walk", "completed", "9.9.9"))], "angles")  # type: ignore[list-item]
    motion = root / "sub-P07" / "ses-7" / "motion"
    systems = sorted(p.name.split("tracksys-")[1].split("_")[0] for p in motion.glob("*_channels.tsv"))
    assert systems == ["joints", "kneefilter"]  # no tracksys-gait, no tracksys-ctrlknee
    chans = [r.split("\t") for r in (motion / "sub-P07_ses-7_task-sckafowalk_tracksys-joints_channels.tsv")
             .read_text().splitlines()[1:]]
    assert [(c[0], c[2], c[3]) for c in chans] == [("knee_right_deg", "JNTANG", "right_knee"),
                                                    ("knee_left_deg", "JNTANG", "left_knee")]
    rows = (motion / "sub-P07_ses-7_task-sckafowalk_tracksys-joints_motion.tsv").read_text().splitlines()
    k = frame_indices(rec.streams["joints"].t_s, 1000.0)  # type: ignore[attr-defined]
    assert float(rows[int(k[100])].split("\t")[0]) == float(knee_r[100])
    # `make setup` (so `make test`) installs it: a missing validator fails, never skips the validation
    assert VALIDATOR.exists(), f"{VALIDATOR} is missing: `make setup` installs it (npm ci)"
    assert shutil.which("node"), "node is needed by the bids-validator"
    r = subprocess.run([str(VALIDATOR), str(root), "--json"], capture_output=True, text=True, timeout=120)
    errors = json.loads(r.stdout)["issues"]["errors"]
    assert errors == [], json.dumps(errors)[:2000]
