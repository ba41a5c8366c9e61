"""BIDS export of a session or of a study (issue 20, item 2): BIDS-motion, physio and beh, events, participants.

Layout (BIDS 1.9: "Motion" (BEP029), "Physiological recordings", "Behavioral experiments"; one session of
RehabLoop is one BIDS session ``ses-<id>``, the protocol is the task):

```
dataset_description.json  README  participants.tsv  participants.json
sub-<code>/sub-<code>_sessions.tsv
sub-<code>/ses-<id>/motion/sub-<code>_ses-<id>_task-<protocol>_tracksys-<stream>_motion.tsv|.json
                          .../..._tracksys-<stream>_channels.tsv, ..._task-<protocol>_events.tsv|.json
sub-<code>/ses-<id>/beh/sub-<code>_ses-<id>_task-<protocol>_beh.tsv|.json
                       .../..._recording-<stream>_physio.tsv.gz|.json, ..._events.tsv|.json
```

- **motion**: every stream with markers (``POS``, one column per axis, ``tracked_point`` = the marker) or joint
  angles (``JNTANG``, ``tracked_point`` = side and joint), one ``tracksys`` per stream, on the stream's own
  uniform grid (``frame_indices``: each sample its own frame), ``n/a`` where a frame has no sample.
- **each joint angle once**: a controller or an estimator records the angle it was given, the station's latest
  sample held on the control loop's tick (SCKAFO: ``gait`` and ``ctrl_knee`` hold ``joints``' knee angles).  Such a
  held copy (:func:`held_copy`) is not written again: the angle is written once, by the stream that measured it,
  and the copy's sidecar says where it is.  An angle that is not such a copy (filtered, estimated) is written,
  under its stream's name.
- **physio** (beh): every other stream of forces, references, commands, estimates and measurements sampled on a
  regular clock (load cells, rope references, work rate, the 20 s VO2 averages, heart rate): headerless
  ``.tsv.gz``, the columns and their units in the sidecar.  A stream whose samples come irregularly (breath by
  breath VO2: the median absolute deviation of its intervals over 25 % of the median) cannot be a physio file;
  its samples are the rows of ``_beh.tsv`` (``onset`` in s, one column per channel).
- **events**: the phases (``trial_type`` ``phase``, ``duration``) and the gait events (``left_heel_strike``,
  ``right_toe_off``...: the Zeni detector the results use), in every datatype folder written.
- **participants.tsv**: ``participant_id`` from the pseudonymous code (letters and digits only) and the code
  itself; nothing else about the person.  ``sessions.tsv``: session id and protocol, no dates.

The official validator (npm ``bids-validator``, pinned in package.json) checks the result in the tests.
"""

from __future__ import annotations

import gzip
import io
import json
import math
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from backend.domain.runner.record import RunRecord, StreamRecord
from backend.services.exports.common import (
    SessionMeta,
    bids_label,
    frame_indices,
    gait_events,
    marker_names,
    on_grid,
    patient_code,
    phase_rows,
)

BIDS_VERSION = "1.9.0"
#: channel roles that go to physio (beh) files
PHYSIO_ROLES = frozenset({"force", "tared_force", "reference", "command", "measured", "estimate"})
_EVENT_TYPES = {"left_hs": "left_heel_strike", "right_hs": "right_heel_strike", "left_to": "left_toe_off",
                "right_to": "right_toe_off"}
_UNITS = {"lb": "lbf", "ml/min": "mL/min", "l/min": "L/min", "1/min": "1/min", "%": "%"}


def _na(v: float) -> str:
    return "n/a" if not math.isfinite(v) else repr(float(v))


def _tsv(rows: Iterable[Sequence[Any]]) -> str:
    return "".join("\t".join(str(x) for x in r) + "\n" for r in rows)


def _grid_text(grid: np.ndarray) -> str:
    """Rows of a grid as TSV text, NaN as ``n/a`` (no header: motion and physio files have none)."""
    out = io.StringIO()
    for row in grid.tolist():
        out.write("\t".join("n/a" if v != v else repr(v) for v in row))
        out.write("\n")
    return out.getvalue()


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")


def _write_json(path: Path, data: Any) -> None:
    _write(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


#: streams that are event-driven whatever their intervals look like: the gas analyser's breaths (its declared
#: rate is the mean breath rate; the simulated breaths are regular enough to pass the interval test)
EVENT_DRIVEN_STREAMS = frozenset({"breath"})


def _irregular(st: StreamRecord) -> bool:
    """True for a stream whose samples do not come on a clock (breath by breath)."""
    if st.name in EVENT_DRIVEN_STREAMS or len(st) < 3:
        return True
    d = np.diff(st.t_s)
    med = float(np.median(d))
    if med <= 0:
        return True
    return float(np.median(np.abs(d - med))) > 0.25 * med


def _rate(st: StreamRecord) -> float:
    return float(st.channels[0].rate_hz) if st.channels else 0.0


def _n_frames(st: StreamRecord, rate: float) -> int:
    return int(frame_indices(st.t_s, rate)[-1]) + 1 if len(st) else 0


def held_copy(copy_t: np.ndarray, copy_v: np.ndarray, orig_t: np.ndarray, orig_v: np.ndarray) -> bool:
    """True when every sample of a channel is the other channel's latest sample at its time (sample and hold: a
    control loop records the last value a device sent, on the loop's own tick).  Samples before the other's
    first sample are not compared; a channel with none after it is no copy.  Equality to float32 precision (the
    record's storage)."""
    idx = np.searchsorted(orig_t, copy_t, side="right") - 1
    ok = idx >= 0
    if not ok.any():
        return False
    a, b = copy_v[ok], orig_v[idx[ok]]
    return bool(np.all(np.isclose(a, b, rtol=1e-6, atol=0.0) | (np.isnan(a) & np.isnan(b))))


def _angle_key(c: Any) -> tuple[str, str]:
    return (c.side or "", c.part or c.name)


def angle_copies(record: RunRecord) -> dict[tuple[str, int], tuple[str, str]]:
    """The joint-angle channels that are held copies of another stream's angle of the same side and joint:
    ``(stream, column) -> (stream, channel name)`` of the angle written instead.  Of two channels that are copies
    of each other, the first stream in the record keeps it."""
    angles: dict[tuple[str, str], list[tuple[str, int]]] = {}
    for st in record.streams.values():
        if len(st) and not _irregular(st):
            for i, c in enumerate(st.channels):
                if c.role == "joint_angle":
                    angles.setdefault(_angle_key(c), []).append((st.name, i))
    out: dict[tuple[str, int], tuple[str, str]] = {}
    order = list(record.streams)
    for cands in angles.values():
        for name, i in cands:
            st = record.streams[name]
            for oname, j in cands:
                if oname == name or (oname, j) in out:
                    continue
                other = record.streams[oname]
                if not held_copy(st.t_s, st.values[:, i], other.t_s, other.values[:, j]):
                    continue
                mutual = held_copy(other.t_s, other.values[:, j], st.t_s, st.values[:, i])
                if not mutual or order.index(oname) < order.index(name):
                    out[(name, i)] = (oname, other.channels[j].name)
                    break
    return out


def _motion_files(base: Path, prefix: str, task: str, st: StreamRecord,
                  copies: dict[tuple[str, int], tuple[str, str]]) -> bool:
    """The motion files of one stream (markers or joint angles, less the angles in ``copies``); False when it has
    none to write."""
    rate = _rate(st)
    chans: list[tuple[int, str, str, str, str]] = []  # (column, name, component, type, tracked point)
    for m in marker_names(st):
        for i, c in enumerate(st.channels):
            if c.role == "marker" and c.part == m and c.axis in ("x", "y", "z"):
                chans.append((i, c.name, c.axis, "POS", m))
    for i, c in enumerate(st.channels):
        if c.role == "joint_angle" and (st.name, i) not in copies:
            chans.append((i, c.name, "n/a", "JNTANG", f"{c.side or ''}_{c.part or c.name}".strip("_")))
    if not chans or rate <= 0:
        return False
    tracksys = bids_label(st.name)
    stem = f"{prefix}_task-{task}_tracksys-{tracksys}"
    n = _n_frames(st, rate)
    grid, _ = on_grid(st, [c[0] for c in chans], rate, n)
    _write(base / f"{stem}_motion.tsv", _grid_text(grid))
    rows: list[list[Any]] = [["name", "component", "type", "tracked_point", "units", "sampling_frequency"]]
    for i, name, comp, typ, point in chans:
        unit = st.channels[i].unit or "n/a"
        rows.append([name, comp, typ, point, unit, f"{rate:g}"])
    _write(base / f"{stem}_channels.tsv", _tsv(rows))
    n_pos = sum(1 for c in chans if c[3] == "POS")
    n_ang = sum(1 for c in chans if c[3] == "JNTANG")
    _write_json(base / f"{stem}_motion.json", {
        "TaskName": task,
        "SamplingFrequency": rate,
        "TrackingSystemName": st.name,
        "Manufacturer": "RehabLoop station" if st.name != "mocap" else "RehabLoop motion capture",
        "RecordingDuration": round(n / rate, 6),
        "MotionChannelCount": len(chans),
        "POSChannelCount": n_pos,
        "JNTANGChannelCount": n_ang,
        "TrackedPointsCount": len({c[4] for c in chans}),
        "MissingValues": "n/a",
    })
    return True


def _physio_files(base: Path, prefix: str, task: str, st: StreamRecord,
                  copies: dict[tuple[str, int], tuple[str, str]]) -> bool:
    rate = _rate(st)
    cols = [(i, c) for i, c in enumerate(st.channels) if (c.role or "measured") in PHYSIO_ROLES]
    held = {st.channels[i].name: f"{o}.{n}" for (name, i), (o, n) in copies.items() if name == st.name}
    if not cols or rate <= 0:
        return False
    stem = f"{prefix}_task-{task}_recording-{bids_label(st.name)}_physio"
    n = _n_frames(st, rate)
    grid, _ = on_grid(st, [i for i, _ in cols], rate, n)
    path = base / f"{stem}.tsv.gz"
    path.parent.mkdir(parents=True, exist_ok=True)
    with gzip.GzipFile(path, "wb", mtime=0) as gz:  # mtime 0: the same session gives the same bytes
        gz.write(_grid_text(grid).encode("utf-8"))
    side: dict[str, Any] = {
        "SamplingFrequency": rate,
        "StartTime": 0.0,
        "Columns": [c.name for _, c in cols],
    }
    for _, c in cols:
        side[c.name] = {"Units": _UNITS.get(c.unit or "", c.unit or "n/a"),
                        "Description": f"{st.name}.{c.name} ({c.role or 'measured'}"
                                       f"{', ' + c.side if c.side else ''})"}
    if held:
        side["HeldCopies"] = {k: f"this stream also recorded {k}, the latest sample of {v} on its own clock: "
                                 f"the angle is written once, from {v} (motion, tracksys-"
                                 f"{bids_label(v.split('.')[0])})" for k, v in sorted(held.items())}
    _write_json(base / f"{stem}.json", side)
    return True


def _beh_table(st: StreamRecord | None) -> tuple[list[list[Any]], dict[str, Any]]:
    """``_beh.tsv`` rows: the irregular stream's samples (onset and one column per channel), or one row saying
    that the session has none (a beh file is what the physio files belong to)."""
    if st is None:
        return [["onset", "note"], ["0.0", "no breath-by-breath data"]], {
            "onset": {"Description": "session time", "Units": "s"},
            "note": {"Description": "what this table holds"}}
    names = [c.name for c in st.channels]
    rows: list[list[Any]] = [["onset", *names]]
    for t, vals in zip(st.t_s.tolist(), st.values.tolist()):
        rows.append([_na(t), *(_na(v) for v in vals)])
    side: dict[str, Any] = {"onset": {"Description": "session time of the sample", "Units": "s"}}
    for c in st.channels:
        side[c.name] = {"Description": f"{st.name}.{c.name}", "Units": _UNITS.get(c.unit or "", c.unit or "n/a")}
    return rows, side


def _events(record: RunRecord) -> list[list[Any]]:
    rows: list[tuple[float, float, str, str]] = []
    for ph in phase_rows(record):
        rows.append((float(ph["onset_s"]), float(ph["duration_s"]), "phase", str(ph["name"])))
    for key, times in gait_events(record).items():
        rows.extend((float(t), 0.0, _EVENT_TYPES[key], "n/a") for t in times)
    rows.sort(key=lambda r: (r[0], r[2]))
    return [["onset", "duration", "trial_type", "value"]] + [[_na(a), _na(b), c, d] for a, b, c, d in rows]


_EVENTS_JSON = {
    "trial_type": {"Description": "phase of the protocol, or a gait event (Zeni et al. 2008 from the markers)",
                   "Levels": {"phase": "a protocol phase (value: its name)",
                              "left_heel_strike": "left heel strike", "right_heel_strike": "right heel strike",
                              "left_toe_off": "left toe off", "right_toe_off": "right toe off"}},
    "value": {"Description": "the phase's name"},
}


README = """{name}

Exported by RehabLoop {version} from recorded rehabilitation sessions.

- One RehabLoop session is one BIDS session (ses-<session id>); the protocol is the task.
- Participants are named by their pseudonymous codes only (participants.tsv); no other personal data is exported.
- motion/: marker trajectories (POS, mm) and joint angles (JNTANG) on each stream's own clock.
- beh/: physio files for forces, references, commands, work rate, VO2 averages and heart rate; the
  breath-by-breath samples, when the session has them, are the rows of the _beh.tsv table.
- events.tsv: the protocol's phases and the gait events detected from the markers (Zeni et al. 2008).
- Times are session times in seconds from the start of the session.
"""


def write_session(root: Path, record: RunRecord, meta: SessionMeta, sub: str) -> list[str]:
    """The files of one session under ``root/sub-<sub>/ses-<id>``; returns the datatypes written."""
    ses = f"ses-{meta.session_id}"
    task = bids_label(record.protocol)
    prefix = f"sub-{sub}_{ses}"
    sdir = root / f"sub-{sub}" / ses
    motion_dir, beh_dir = sdir / "motion", sdir / "beh"
    written: list[str] = []
    motion_streams = set()
    copies = angle_copies(record)
    for st in record.streams.values():
        if len(st) and not _irregular(st) and any(c.role in ("marker", "joint_angle") for c in st.channels):
            if _motion_files(motion_dir, prefix, task, st, copies):
                motion_streams.add(st.name)
    if motion_streams:
        written.append("motion")
    irregular = [st for st in record.streams.values() if len(st) and _irregular(st)
                 and any((c.role or "measured") in PHYSIO_ROLES for c in st.channels)]
    breath = next((st for st in irregular if st.name == "breath"), irregular[0] if irregular else None)
    for st in record.streams.values():
        if not len(st) or _irregular(st) or st.name.startswith("sim_truth"):
            continue
        _physio_files(beh_dir, prefix, task, st, copies)
    rows, side = _beh_table(breath)
    _write(beh_dir / f"{prefix}_task-{task}_beh.tsv", _tsv(rows))
    _write_json(beh_dir / f"{prefix}_task-{task}_beh.json", {
        "TaskName": task, "TaskDescription": f"RehabLoop protocol {record.protocol}",
        **({"Stream": breath.name} if breath is not None else {}), **side})
    written.append("beh")
    events = _tsv(_events(record))
    for d in (["motion"] if motion_streams else []) + ["beh"]:
        _write(sdir / d / f"{prefix}_task-{task}_events.tsv", events)
        _write_json(sdir / d / f"{prefix}_task-{task}_events.json", _EVENTS_JSON)
    return written


def write_dataset(root: Path, sessions: Sequence[tuple[RunRecord, SessionMeta]], name: str) -> dict[str, Any]:
    """A BIDS dataset of ``sessions`` under ``root``; returns a summary (participants, sessions)."""
    root.mkdir(parents=True, exist_ok=True)
    labels: dict[str, str] = {}  # code -> label (two codes that give one label get a suffix)
    by_sub: dict[str, list[tuple[int, str]]] = {}
    for record, meta in sessions:
        code = patient_code(record)
        if code not in labels:
            label = bids_label(code)
            while label in labels.values():
                label += "x"
            labels[code] = label
        sub = labels[code]
        write_session(root, record, meta, sub)
        by_sub.setdefault(sub, []).append((meta.session_id, record.protocol))
    versions = sorted({m.software_version for _, m in sessions}) or ["unknown"]
    _write_json(root / "dataset_description.json", {
        "Name": name, "BIDSVersion": BIDS_VERSION, "DatasetType": "raw", "Authors": ["RehabLoop export"],
        "GeneratedBy": [{"Name": "RehabLoop", "Version": versions[-1],
                         "Description": "export of recorded rehabilitation sessions"}],
    })
    _write(root / "README", README.format(name=name, version=versions[-1]))
    rows: list[list[Any]] = [["participant_id", "code"]]
    rows += [[f"sub-{label}", code] for code, label in sorted(labels.items(), key=lambda kv: kv[1])]
    _write(root / "participants.tsv", _tsv(rows))
    _write_json(root / "participants.json", {
        "participant_id": {"Description": "BIDS label made of the pseudonymous code (letters and digits)"},
        "code": {"Description": "the patient's pseudonymous code in RehabLoop"},
    })
    for sub, items in by_sub.items():
        srows: list[list[Any]] = [["session_id", "protocol"]]
        srows += [[f"ses-{sid}", proto] for sid, proto in sorted(items)]
        _write(root / f"sub-{sub}" / f"sub-{sub}_sessions.tsv", _tsv(srows))
        _write_json(root / f"sub-{sub}" / f"sub-{sub}_sessions.json",
                    {"protocol": {"Description": "the RehabLoop protocol the session ran (the task)"}})
    return {"participants": len(labels), "sessions": sum(len(v) for v in by_sub.values())}


def bids_zip(sessions: Sequence[tuple[RunRecord, SessionMeta]], name: str) -> bytes:
    """The dataset as a zip archive (the sandbox job): written to a temporary folder, zipped, removed."""
    with tempfile.TemporaryDirectory(prefix="rehabloop-bids-") as tmp:
        root = Path(tmp) / "bids"
        write_dataset(root, sessions, name)
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            for dirpath, _, files in sorted(os.walk(root)):
                for f in sorted(files):
                    full = Path(dirpath) / f
                    z.write(full, str(full.relative_to(root.parent)))
        return buf.getvalue()
