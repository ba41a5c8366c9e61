"""Gait events in C3D files: reading every common form, comparing with detected events, writing them back.

Forms read (``EVENT`` group: ``LABELS``, ``CONTEXTS``, ``TIMES`` as 2 x n minutes/seconds, or the header's event
block when the group is absent):

- Vicon Nexus / Visual3D: label ``Foot Strike`` / ``Foot Off`` (also ``Heel Strike``, ``Toe Off``, ``Initial
  Contact``...), context ``Left`` / ``Right``;
- Motion Analysis (Cortex, EVa) and others: an empty label with the context ``LHS``, ``RTO`` (or the label
  ``LHS``/``RHS``/``LTO``/``RTO``, ``LFS``/``LFO``, ``LIC``/``RIC``, ``LON``/``LOFF``);
- the side spelled in the label when the context is ``General`` (``Left Foot Strike``).

Times are the file's own (EVENT:TIMES, the same time base as the points with their first frame), never re-based.
Writing uses ezc3d (``add_event``, ``add_parameter``) and the Nexus vocabulary, so Nexus, Visual3D and Mokka show
the events; the per-cycle indices go into a ``REHABLOOP`` parameter group.
"""

from __future__ import annotations

import re
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

KEYS = ("left_hs", "right_hs", "left_to", "right_to")
_HS_WORDS = ("foot strike", "heel strike", "foot contact", "initial contact", "heel contact", "strike", "contact")
_TO_WORDS = ("foot off", "toe off", "final contact", "foot lift", "off")
_CODE = re.compile(r"^(?P<side>[lr])[ _.-]?(?P<kind>hs|fs|ic|fc|to|fo|on|off)$")


def classify(label: str, context: str) -> str | None:
    """``left_hs`` ... for one annotation, or None when it is not a heel strike / toe off of a known side."""
    lab, ctx = label.strip().lower(), context.strip().lower()
    for code in (lab, ctx):
        m = _CODE.match(code)
        if m:
            kind = "hs" if m.group("kind") in ("hs", "fs", "ic", "fc", "on") else "to"
            return f"{'left' if m.group('side') == 'l' else 'right'}_{kind}"
    text = f"{ctx} {lab}"
    side = None
    if re.search(r"\bleft\b|^l\b", ctx) or re.search(r"\bleft\b", lab):
        side = "left"
    elif re.search(r"\bright\b|^r\b", ctx) or re.search(r"\bright\b", lab):
        side = "right"
    if side is None:
        return None
    if any(w in text for w in _TO_WORDS[:-1]) or re.search(r"\boff\b", text):
        return f"{side}_to"
    if any(w in text for w in _HS_WORDS):
        return f"{side}_hs"
    return None


def _param(params: Any, group: str, name: str) -> Any:
    try:
        return params[group][name]["value"]
    except (KeyError, TypeError):
        return None


def read_events(c3d: Any) -> dict[str, list[float]]:
    """Annotated events of an ezc3d object, in the file's time: ``{"left_hs": [...], ...}`` (sorted)."""
    params = c3d["parameters"]
    out: dict[str, list[float]] = {k: [] for k in KEYS}
    labels = _param(params, "EVENT", "LABELS")
    times = _param(params, "EVENT", "TIMES")
    if labels is not None and times is not None and len(labels):
        contexts = list(_param(params, "EVENT", "CONTEXTS") or [])
        contexts += [""] * (len(labels) - len(contexts))
        tt = np.asarray(times, dtype=float)
        secs = tt[0] * 60.0 + tt[1] if tt.ndim == 2 else tt.ravel()
        entries: Iterable[tuple[str, str, float]] = zip(map(str, labels), map(str, contexts), secs.tolist())
    else:
        header = c3d["header"].get("events", {}) if hasattr(c3d["header"], "get") else {}
        h_labels = [str(x) for x in (header.get("events_label", ()) or ())]
        h_times = list(np.asarray(header.get("events_time", ()), dtype=float).ravel())
        entries = [(lab, "", t) for lab, t in zip(h_labels, h_times) if lab.strip()]
    for label, ctx, t in entries:
        key = classify(label, ctx)
        if key is not None and np.isfinite(t):
            out[key].append(float(t))
    return {k: sorted(v) for k, v in out.items()}


def compare(annotated: Mapping[str, Sequence[float]], detected: Mapping[str, Sequence[float]],
            tol_s: float = 0.1) -> dict[str, dict[str, Any]]:
    """Per event kind: annotated count, how many a detected event matches within ``tol_s``, and the differences
    (detected - annotated) as mean and largest absolute value in ms."""
    out: dict[str, dict[str, Any]] = {}
    for k in KEYS:
        ann = list(annotated.get(k, []))
        det = list(detected.get(k, []))
        diffs = []
        for a in ann:
            near = [d - a for d in det if abs(d - a) <= tol_s]
            if near:
                diffs.append(min(near, key=abs))
        out[k] = {
            "annotated": len(ann), "matched": len(diffs), "detected": len(det),
            "mean_diff_ms": float(np.mean(diffs) * 1000.0) if diffs else None,
            "max_abs_diff_ms": float(np.max(np.abs(diffs)) * 1000.0) if diffs else None,
        }
    return out


def add_events(c3d: Any, events: Mapping[str, Sequence[float]], description: str = "RehabLoop detected") -> int:
    """Add detected events (file time, s) to an ezc3d object in Nexus vocabulary; returns how many."""
    n = 0
    for key in KEYS:
        side, kind = key.split("_")
        label = "Foot Strike" if kind == "hs" else "Foot Off"
        for t in events.get(key, []):
            minutes = float(np.floor(t / 60.0))
            c3d.add_event(time=[minutes, float(t - 60.0 * minutes)], context=side.capitalize(), label=label,
                          description=description, subject="")
            n += 1
    return n


def add_cycle_parameters(c3d: Any, cycles: Sequence[Mapping[str, Any]], paretic_side: str) -> None:
    """Per-cycle indices as ``REHABLOOP:*`` parameters (one value per cycle; NaN where undefined)."""
    def col(key: str) -> list[float]:
        return [float("nan") if c.get(key) is None else float(c[key]) for c in cycles] or [float("nan")]

    c3d.add_parameter("REHABLOOP", "PARETIC_SIDE", [paretic_side])
    c3d.add_parameter("REHABLOOP", "N_CYCLES", [len(cycles)])
    for key, name in (("t_start_s", "CYCLE_START_S"), ("t_end_s", "CYCLE_END_S"),
                      ("swing_paretic_s", "SWING_PARETIC_S"), ("swing_non_paretic_s", "SWING_NONPARETIC_S"),
                      ("step_length_paretic_m", "STEP_PARETIC_M"), ("step_length_non_paretic_m", "STEP_NONPARETIC_M"),
                      ("asym_sp_pct", "ASYM_SP_PCT"), ("asym_sl_pct", "ASYM_SL_PCT")):
        c3d.add_parameter("REHABLOOP", name, col(key))
