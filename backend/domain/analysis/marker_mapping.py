"""Marker names of any lab -> the standard names the gait detectors use (``LHEE``, ``LTOE``, ``LMT2``, ``SACR``...).

Conventions recognised automatically (the label is first freed of a ``Subject:`` prefix and of a RehabLoop stream
prefix such as ``mocap.``):

=====================  ==========================================================================================
Plug-in Gait, CGM 1-2  ``LHEE``, ``LTOE``, ``LASI``, ``LPSI``, ``SACR``; CGM2 foot ``LFMH``/``LSMH``/``LVMH``
                       (first, second, fifth metatarsal heads)
IOR / CAST (Qualisys)  ``L_FCC`` or ``LCA`` (calcaneus), ``L_FM1``/``L_FM2``/``L_FM5`` or ``LFM``/``LSM``/``LVM``,
                       ``L_IAS``/``L_IPS`` (ASIS/PSIS); Qualisys sports set ``L_Heel``, ``L_Toe``
Codamotion             ``L.Heel``, ``L.Toe``, ``L.5thMet``, ``L.ASIS``, ``L.PSIS``
IST and OpenSim TRC    ``R.Heel``, ``R.Toe.Tip``, ``V.Sacral``, ``RCAL``, ``RMT5``, ``Left Heel``, ``heel_left``
=====================  ==========================================================================================

The rule: split the label into words (``.``, ``_``, ``-``, spaces, and a case change), find a side word
(``L``/``Left``/``Lt``/``Sx`` or ``R``/``Right``/``Rt``/``Dx``) at its start or end (or as a one-letter prefix
glued to the name, ``LHEE``), and look the rest up in :data:`BODY_NAMES`.  A user mapping (lab name -> standard
name) is applied first and wins; a standard name claimed by two labels keeps the one that already had the
standard spelling (else the first), and the other is reported.  Nothing here guesses from trajectories: a lab
whose names this does not know gives its list of markers found, and the user maps them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Mapping

#: standard segment names and the spellings that mean them (upper case, separators removed)
BODY_NAMES: dict[str, tuple[str, ...]] = {
    "HEE": ("HEE", "HEEL", "CAL", "CA", "CALC", "CALCANEUS", "FCC", "HL", "PCAL", "HEELPOST"),
    "TOE": ("TOE", "TOETIP", "TOES", "TT", "HLX", "HALLUX", "BIGTOE", "TOEMARKER"),
    "MT1": ("MT1", "MET1", "M1", "FMH", "FM1", "FM", "1MT", "1STMET", "MH1", "MTH1"),
    "MT2": ("MT2", "MET2", "M2", "SMH", "FM2", "SM", "2MT", "2NDMET", "MH2", "MTH2"),
    "MT5": ("MT5", "MET5", "M5", "VMH", "FM5", "VM", "5MT", "5THMET", "MH5", "MTH5", "5MET", "MET5TH"),
    "ASI": ("ASI", "ASIS", "IAS"),
    "PSI": ("PSI", "PSIS", "IPS"),
    "HJC": ("HJC", "HIPJC", "HIPJOINTCENTRE", "HIPJOINTCENTER"),
    "GTR": ("GTR", "GT", "TROCHANTER", "GREATERTROCHANTER"),
}
#: markers without a side
MIDLINE_NAMES: dict[str, tuple[str, ...]] = {"SACR": ("SACR", "SACRUM", "SAC", "VSACRAL", "SACRAL", "S1", "MPSIS")}
STANDARD_NAMES: frozenset[str] = frozenset(
    {f"{s}{b}" for s in "LR" for b in BODY_NAMES} | set(MIDLINE_NAMES)
)
_SIDE_WORDS = {"L": "L", "LEFT": "L", "LT": "L", "SX": "L", "R": "R", "RIGHT": "R", "RT": "R", "DX": "R"}
_LOOKUP = {alias: body for body, aliases in BODY_NAMES.items() for alias in aliases}
_MIDLINE = {alias: name for name, aliases in MIDLINE_NAMES.items() for alias in aliases}
_STREAM_PREFIX = re.compile(r"^[a-z][a-z0-9_]{2,}\.(?=.)")
_WORDS = re.compile(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+(?:st|nd|rd|th)?|[A-Z]", re.ASCII)

CONVENTIONS: dict[str, tuple[str, ...]] = {
    "Plug-in Gait / CGM": ("LHEE", "RHEE", "LTOE", "RTOE", "LASI", "SACR", "LPSI", "LFMH", "LSMH", "LVMH"),
    "IOR / CAST (Qualisys)": ("L_FCC", "LCA", "L_FM1", "L_FM2", "L_FM5", "LFM", "LSM", "LVM", "L_IAS", "L_IPS"),
    "Codamotion": ("L.HEEL", "L.TOE", "L.5THMET", "L.ASIS", "L.PSIS"),
    "OpenSim": ("R.HEEL", "R.TOE.TIP", "V.SACRAL", "RCAL", "RMT5"),
}


def strip_prefixes(label: str) -> str:
    """``Subject:LHEE`` -> ``LHEE``; ``mocap.LHEE`` (a RehabLoop stream prefix, lower case) -> ``LHEE``."""
    name = label.split(":")[-1].strip()
    m = _STREAM_PREFIX.match(name)
    if m and m.group(0)[:-1].upper() not in _SIDE_WORDS:
        name = name[m.end():]
    return name


def standard_name(label: str) -> str | None:
    """The standard name of a lab's marker label, or None when it is not a marker the gait analysis uses."""
    name = strip_prefixes(label)
    compact = re.sub(r"[^A-Za-z0-9]", "", name).upper()
    if compact in STANDARD_NAMES:
        return compact
    if compact in _MIDLINE:
        return _MIDLINE[compact]
    words = [w.upper() for part in re.split(r"[^A-Za-z0-9]+", name) if part for w in _WORDS.findall(part)]
    if not words:
        return None
    for side_at, rest in ((0, words[1:]), (-1, words[:-1])):
        side = _SIDE_WORDS.get(words[side_at])
        if side and rest:
            body = _LOOKUP.get("".join(rest))
            if body:
                return f"{side}{body}"
    # a one-letter side glued to the name: LHEEL, RCAL, LFCC, RMT5, L5THMET
    if compact[:1] in ("L", "R") and compact[1:] in _LOOKUP:
        return f"{compact[0]}{_LOOKUP[compact[1:]]}"
    return None


@dataclass
class MarkerMapping:
    """Which lab label became which standard name, and what could not be used."""

    mapping: dict[str, str]  # lab label -> standard name
    convention: str
    unmapped: list[str] = field(default_factory=list)
    conflicts: list[str] = field(default_factory=list)
    user_mapped: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, object]:
        return {"mapping": dict(self.mapping), "convention": self.convention, "unmapped": list(self.unmapped),
                "conflicts": list(self.conflicts), "user_mapped": list(self.user_mapped)}


def _convention(labels: list[str]) -> str:
    up = {strip_prefixes(x).upper() for x in labels}
    best, hits = "unrecognised", 0
    for name, examples in CONVENTIONS.items():
        n = sum(1 for e in examples if e in up or e.replace("L", "R", 1) in up)
        if n > hits:
            best, hits = name, n
    return best


def resolve(labels: list[str], user_map: Mapping[str, str] | None = None) -> MarkerMapping:
    """The mapping for a trial's labels.  ``user_map``: lab label -> standard name (case-insensitive on the lab
    side, prefixes allowed).  ValueError when the user map names a marker the trial does not have or a target
    that is not a standard name."""
    user = {str(k).strip(): str(v).strip().upper() for k, v in (user_map or {}).items()}
    by_key = {strip_prefixes(x).upper(): x for x in labels}
    by_key.update({x.upper(): x for x in labels})
    mapping: dict[str, str] = {}
    owner: dict[str, str] = {}
    user_mapped: list[str] = []
    conflicts: list[str] = []
    for src, dst in user.items():
        if dst not in STANDARD_NAMES:
            raise ValueError(f"marker_map: {dst!r} is not a standard name (use one of "
                             f"{', '.join(sorted(STANDARD_NAMES))})")
        label = by_key.get(src.upper()) or by_key.get(strip_prefixes(src).upper())
        if label is None:
            shown = ", ".join(sorted(labels)[:20]) + (f" and {len(labels) - 20} more" if len(labels) > 20 else "")
            raise ValueError(f"marker_map: the trial has no marker {src!r} (found: {shown or 'none'})")
        if dst in owner:
            raise ValueError(f"marker_map: {dst} is given to both {owner[dst]!r} and {label!r}")
        mapping[label], owner[dst] = dst, label
        user_mapped.append(label)
    unmapped: list[str] = []
    auto = [(x, standard_name(x)) for x in labels if x not in mapping]
    # labels already spelled as the standard name take precedence over aliases of it
    auto.sort(key=lambda p: 0 if p[1] is not None and strip_prefixes(p[0]).upper() == p[1] else 1)
    for label, std in auto:
        if std is None:
            unmapped.append(label)
        elif std in owner:
            conflicts.append(f"{label} (also {std}; {owner[std]} used)")
        else:
            mapping[label], owner[std] = std, label
    order = {x: i for i, x in enumerate(labels)}
    mapping = dict(sorted(mapping.items(), key=lambda kv: order[kv[0]]))
    return MarkerMapping(mapping, _convention(labels), sorted(unmapped, key=order.__getitem__), conflicts,
                         user_mapped)
