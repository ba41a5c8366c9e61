"""C3D export of a session (issue 20, item 1), written with ezc3d.

What goes where (C3D.ORG's "The C3D File Format User Guide", parameter groups POINT, ANALOG, EVENT, SUBJECTS,
TRIAL, MANUFACTURER; Vicon Nexus and Motion Analysis Cortex as the readers to satisfy):

- **POINT**: every marker of the session's mocap stream (channels of role ``marker``), labels = the marker names
  (Helen Hayes ``LHEE``...), ``POINT:UNITS`` = the channels' unit (``mm``), ``POINT:RATE`` = the stream's rate.
  Joint angles (channels of role ``joint_angle``: SCKAFO knee and ankle, Lokomat hip and knee) are points too,
  as Vicon's Plug-in Gait writes them: ``LKneeAngles`` with the angle in x and 0 in y, z, listed in
  ``POINT:ANGLES`` with ``POINT:ANGLE_UNITS`` (deg). A frame the stream has no sample for is an invalid point
  (ezc3d writes NaN as residual -1, and reads it back as NaN).
- **ANALOG**: rope forces, references and commands (roles force, tared force, reference, command, measured) of
  every stream with an integer rate.  C3D has one analog rate, an integer multiple of the point rate, so it is
  the least common multiple of the point rate and the channels' rates, and each channel is held (zero-order
  hold) over the analog samples of its own period: a channel at 60 Hz in a 1500 Hz file repeats each value 25
  times and ``analog[::25]`` gives its samples back, bit for bit in float32.  The native rate of each channel is
  in ``ANALOG:DESCRIPTIONS`` ("native 60 Hz") and ``REHABLOOP:ANALOG_RATES``.
- **EVENT**: heel strikes and toe-offs of the whole session (the Zeni detector the results use), in one of two
  conventions, chosen per file so that no reader counts an event twice:

  * ``vicon`` (Vicon Nexus, Visual3D): ``LABELS`` ``Foot Strike`` / ``Foot Off``, ``CONTEXTS`` ``Left`` /
    ``Right``, ``ICON_IDS`` 1 / 2, ``DESCRIPTIONS``, ``SUBJECTS``, ``GENERIC_FLAGS`` 0;
  * ``motion_analysis`` (Motion Analysis Cortex / OrthoTrak): the side in the label, ``LHS``, ``RHS``, ``LTO``,
    ``RTO`` (the four-character event labels of the C3D header's event block), context ``General``.

  ``TIMES`` are (minutes, seconds) pairs of session time; phases (A1, B, A2...) are ``General`` events at their
  start in both conventions.
- **SUBJECTS**: ``NAMES`` = the patient's pseudonymous code, ``USED`` 1, ``IS_STATIC`` 0, ``MARKER_SETS``.
  **TRIAL** ``ACTUAL_START_FIELD`` / ``ACTUAL_END_FIELD``; **MANUFACTURER** ``COMPANY``, ``SOFTWARE``,
  ``VERSION_LABEL``; **REHABLOOP**: session id, protocol, state, operator, dates, paretic side.

ezc3d rewrite pitfalls (the round-trip tests check each): a ``c3d()`` built from scratch already holds POINT,
ANALOG, FORCE_PLATFORM, then the groups in the order they are added, and a read-back keeps that order; a
parameter written as an empty list makes the group unreadable for some readers, so empty groups are not written;
a file with no frame at all is refused here (ValueError) instead of written empty.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from backend.domain.runner.record import RunRecord
from backend.services.exports.common import (
    SessionMeta,
    gait_events,
    is_uniform_rate,
    marker_columns_safe,
    marker_names,
    mocap_stream,
    on_grid,
    patient_code,
    phase_rows,
    session_frames,
)

Convention = Literal["vicon", "motion_analysis"]
CONVENTIONS: tuple[str, ...] = ("vicon", "motion_analysis")
#: analog channel roles (the rope forces and the commands, their references)
ANALOG_ROLES = frozenset({"force", "tared_force", "reference", "command", "measured"})
#: an analog rate above this is refused (a least common multiple that would make a huge file)
MAX_ANALOG_RATE_HZ = 20_000
_EVENT_LABELS: dict[str, dict[str, tuple[str, str, int, str]]] = {
    # key -> convention -> (label, context, icon id, description)
    "left_hs": {"vicon": ("Foot Strike", "Left", 1, "The instant the heel strikes the ground"),
                "motion_analysis": ("LHS", "General", 1, "left heel strike")},
    "right_hs": {"vicon": ("Foot Strike", "Right", 1, "The instant the heel strikes the ground"),
                 "motion_analysis": ("RHS", "General", 1, "right heel strike")},
    "left_to": {"vicon": ("Foot Off", "Left", 2, "The instant the toe leaves the ground"),
                "motion_analysis": ("LTO", "General", 2, "left toe off")},
    "right_to": {"vicon": ("Foot Off", "Right", 2, "The instant the toe leaves the ground"),
                 "motion_analysis": ("RTO", "General", 2, "right toe off")},
}


@dataclass
class C3DContent:
    """What :func:`build_content` puts in the file (arrays as written, float32), for the writer and the tests."""

    point_rate_hz: float
    point_labels: list[str]
    point_descriptions: list[str]
    point_units: str
    angle_labels: list[str]
    #: (3, n_points, n_frames), NaN = invalid
    points: np.ndarray
    analog_rate_hz: int
    analog_labels: list[str]
    analog_units: list[str]
    analog_rates_hz: list[int]
    analog_descriptions: list[str]
    #: (n_channels, n_analog_samples)
    analogs: np.ndarray
    #: (label, context, icon id, description, time in session seconds)
    events: list[tuple[str, str, int, str, float]]
    subject: str
    collisions: int


def _lcm(a: int, b: int) -> int:
    return a * b // math.gcd(a, b)


def build_content(record: RunRecord, convention: Convention = "vicon") -> C3DContent:
    """The file's content from the record (see the module docstring); ValueError when there is nothing to write."""
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {', '.join(CONVENTIONS)}")
    mocap = mocap_stream(record)
    angle_streams = [st for st in record.streams.values()
                     if len(st) and is_uniform_rate(st.channels[0].rate_hz if st.channels else None)
                     and any(c.role == "joint_angle" for c in st.channels) and st is not mocap]
    if mocap is not None:
        point_rate = float(mocap.channels[0].rate_hz)
    elif angle_streams:
        point_rate = float(angle_streams[0].channels[0].rate_hz)
    else:
        raise ValueError(f"session {record.session_id} ({record.protocol}) recorded neither markers nor joint "
                         f"angles: there is nothing for a C3D file")
    if not is_uniform_rate(point_rate):
        raise ValueError(f"the marker stream's rate {point_rate:g} Hz is not an integer number of Hz")
    n_frames = session_frames(record, point_rate)
    if n_frames < 2:
        raise ValueError("the session recorded fewer than two frames: a C3D file would be empty")
    labels: list[str] = []
    descriptions: list[str] = []
    blocks: list[np.ndarray] = []  # (n_frames, 3) each
    collisions = 0
    units = "mm"
    if mocap is not None:
        names = [m for m in marker_names(mocap) if len(marker_columns_safe(mocap, m)) == 3]
        cols = [i for m in names for i in marker_columns_safe(mocap, m)]
        grid, col = on_grid(mocap, cols, point_rate, n_frames, np.float64)
        collisions += col
        units = mocap.channels[cols[0]].unit if cols else "mm"
        for j, m in enumerate(names):
            labels.append(m)
            descriptions.append(f"marker {m} ({mocap.name})")
            blocks.append(grid[:, 3 * j: 3 * j + 3])
    angle_labels: list[str] = []
    for st in angle_streams:
        rate = float(st.channels[0].rate_hz)
        if abs(rate - point_rate) > 1e-9:
            continue  # joint angles at another rate than the markers: not points of this file
        for i, c in enumerate(st.channels):
            if c.role != "joint_angle":
                continue
            g, col = on_grid(st, [i], point_rate, n_frames, np.float64)
            collisions += col
            side = (c.side or "")[:1].upper()
            label = f"{side}{(c.part or c.name).capitalize()}Angles"
            if label in labels:
                label = f"{label}_{st.name}"
            scale = 180.0 / math.pi if c.unit == "rad" else 1.0
            xyz = np.zeros((n_frames, 3))
            xyz[:, 0] = g[:, 0] * scale
            xyz[np.isnan(g[:, 0]), :] = np.nan
            labels.append(label)
            angle_labels.append(label)
            descriptions.append(f"{c.name} ({st.name}), flexion in x, deg")
            blocks.append(xyz)
    points = np.stack(blocks, axis=1).transpose(2, 1, 0).astype(np.float32) if blocks else \
        np.zeros((3, 0, n_frames), dtype=np.float32)

    analog_src: list[tuple[str, int, Any]] = []  # (stream, column, descriptor)
    rate_l = int(round(point_rate))
    for st in record.streams.values():
        for i, c in enumerate(st.channels):
            if (c.role or "measured") in ANALOG_ROLES and is_uniform_rate(c.rate_hz) and len(st):
                analog_src.append((st.name, i, c))
                rate_l = _lcm(rate_l, int(round(c.rate_hz)))
    if rate_l > MAX_ANALOG_RATE_HZ:
        raise ValueError(f"the analog channels' rates need a common rate of {rate_l} Hz (over "
                         f"{MAX_ANALOG_RATE_HZ} Hz)")
    ratio = rate_l // int(round(point_rate))
    n_analog = n_frames * ratio
    analogs = np.full((len(analog_src), n_analog), np.nan, dtype=np.float32)
    a_labels, a_units, a_rates, a_desc = [], [], [], []
    for j, (sname, i, c) in enumerate(analog_src):
        st = record.streams[sname]
        r = int(round(c.rate_hz))
        hold = rate_l // r
        n_native = int(math.ceil(n_analog / hold))
        g, col = on_grid(st, [i], r, n_native, np.float64)
        collisions += col
        analogs[j] = np.repeat(g[:, 0].astype(np.float32), hold)[:n_analog]
        label = c.name if c.name not in a_labels else f"{sname}.{c.name}"
        a_labels.append(label)
        a_units.append(c.unit or "")
        a_rates.append(r)
        a_desc.append(f"{sname}.{c.name}, native {r} Hz")

    events: list[tuple[str, str, int, str, float]] = []
    for key, times in gait_events(record).items():
        label, context, icon, desc = _EVENT_LABELS[key][convention]
        events.extend((label, context, icon, desc, float(t)) for t in times)
    for ph in phase_rows(record):
        events.append((str(ph["name"])[:32], "General", 0, f"phase {ph['name']} started", float(ph["onset_s"])))
    events.sort(key=lambda e: (e[4], e[0], e[1]))
    return C3DContent(point_rate, labels, descriptions, units, angle_labels, points, rate_l, a_labels, a_units,
                      a_rates, a_desc, analogs, events, patient_code(record), collisions)


def write_c3d(record: RunRecord, meta: SessionMeta, path: str, convention: Convention = "vicon") -> C3DContent:
    """Write the session's C3D file to ``path``; returns what was written."""
    import ezc3d

    content = build_content(record, convention)
    c = ezc3d.c3d()
    p = c["parameters"]
    p["POINT"]["RATE"]["value"] = [content.point_rate_hz]
    p["POINT"]["LABELS"]["value"] = content.point_labels or ["none"]
    p["POINT"]["DESCRIPTIONS"]["value"] = content.point_descriptions or ["no point"]
    p["POINT"]["UNITS"]["value"] = [content.point_units]
    if content.analog_labels:  # without analog data ANALOG:RATE stays 0 (ezc3d checks the frame counts)
        p["ANALOG"]["RATE"]["value"] = [float(content.analog_rate_hz)]
        p["ANALOG"]["LABELS"]["value"] = content.analog_labels
        p["ANALOG"]["DESCRIPTIONS"]["value"] = content.analog_descriptions
        p["ANALOG"]["UNITS"]["value"] = content.analog_units
    n_frames = content.points.shape[2]
    pts = np.ones((4, max(1, len(content.point_labels)), n_frames))
    if content.point_labels:
        pts[:3] = content.points
    else:
        pts[:3] = np.nan
    c["data"]["points"] = pts
    if content.analog_labels:
        c["data"]["analogs"] = content.analogs.astype(np.float64)[np.newaxis, :, :]
    if content.angle_labels:
        c.add_parameter("POINT", "ANGLES", content.angle_labels)
        c.add_parameter("POINT", "ANGLE_UNITS", ["deg"])
    code = content.subject
    c.add_parameter("SUBJECTS", "USED", [1])
    c.add_parameter("SUBJECTS", "NAMES", [code])
    c.add_parameter("SUBJECTS", "IS_STATIC", [0])
    c.add_parameter("SUBJECTS", "MARKER_SETS", ["HelenHayes" if content.point_labels and not content.angle_labels
                                                else "RehabLoop"])
    c.add_parameter("TRIAL", "ACTUAL_START_FIELD", [1, 0])
    c.add_parameter("TRIAL", "ACTUAL_END_FIELD", [n_frames % 65536, n_frames // 65536])
    c.add_parameter("TRIAL", "CAMERA_RATE", [content.point_rate_hz])
    if content.events:
        c.add_parameter("EVENT", "USED", [len(content.events)])
        c.add_parameter("EVENT", "LABELS", [e[0] for e in content.events])
        c.add_parameter("EVENT", "CONTEXTS", [e[1] for e in content.events])
        c.add_parameter("EVENT", "DESCRIPTIONS", [e[3] for e in content.events])
        c.add_parameter("EVENT", "SUBJECTS", [code] * len(content.events))
        c.add_parameter("EVENT", "ICON_IDS", [e[2] for e in content.events])
        c.add_parameter("EVENT", "GENERIC_FLAGS", [0] * len(content.events))
        t = np.array([e[4] for e in content.events])
        minutes = np.floor(t / 60.0)
        c.add_parameter("EVENT", "TIMES", np.vstack([minutes, t - 60.0 * minutes]))
    c.add_parameter("MANUFACTURER", "COMPANY", ["RehabLoop"])
    c.add_parameter("MANUFACTURER", "SOFTWARE", ["RehabLoop"])
    c.add_parameter("MANUFACTURER", "VERSION_LABEL", [meta.software_version])
    c.add_parameter("REHABLOOP", "SESSION_ID", [int(meta.session_id)])
    c.add_parameter("REHABLOOP", "PROTOCOL", [meta.protocol])
    c.add_parameter("REHABLOOP", "STATE", [meta.state])
    c.add_parameter("REHABLOOP", "OPERATOR", [meta.operator or "n/a"])
    c.add_parameter("REHABLOOP", "STARTED_AT", [meta.started_at or "n/a"])
    c.add_parameter("REHABLOOP", "EVENT_CONVENTION", [convention])
    c.add_parameter("REHABLOOP", "PARETIC_SIDE", [str(record.patient.get("paretic_side") or "n/a")])
    if content.analog_rates_hz:
        c.add_parameter("REHABLOOP", "ANALOG_RATES", [int(r) for r in content.analog_rates_hz])
    c.write(path)
    return content


def c3d_bytes(record: RunRecord, meta: SessionMeta, convention: Convention = "vicon") -> bytes:
    """The C3D file as bytes (the sandbox job: written to a temporary file, read, removed)."""
    fd, path = tempfile.mkstemp(prefix="rehabloop-export-", suffix=".c3d")
    os.close(fd)
    try:
        write_c3d(record, meta, path, convention)
        with open(path, "rb") as fh:
            return fh.read()
    finally:
        os.unlink(path)
