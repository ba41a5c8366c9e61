"""Live frames on the wire: encoded to JSON once, in the session process, and sent as that text (issue 19).

Before, a live frame crossed the process boundary as a pickled :class:`~backend.domain.runner.documents.LiveDoc`;
the web process unpickled it, made a dict of it (``to_json``) and encoded that to JSON on its event loop: about
90 us of the web process's CPU (and GIL) per frame, 15 us of it the unpickling and 72 us ``json.dumps`` (whose
float formatting is slow: ``bench/bench_ws_latency.py`` prints the figures side by side).  Now the session
process's sender thread encodes the frame (:func:`wire_payload`, 9 us with msgspec: less than the 12 us the pickle
of the document took there), and the web process gets an :class:`EncodedFrame`: the text every viewer is sent, and
the few fields the web process reads itself (state, phase, times) without decoding it.

The text is the same JSON as before (same keys, same order, ``station_health`` last when present).  Numbers are
written by msgspec (``1e-05`` as ``0.00001``, ``1e+16`` as ``1e16``: the same values), and a NaN or an infinity as
``null`` (``json.dumps`` wrote ``NaN``, which no strict JSON parser reads, a browser's ``JSON.parse`` included).
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from typing import Any

import msgspec

#: the frame's keys the web process reads without decoding the text (the hub, the WebSocket route, the bench)
HEAD_KEYS = ("type", "session_id", "t_s", "sample_t_s", "sample_wall_time_s", "wall_time_s", "state", "reason",
             "phase", "phase_index", "phase_elapsed_s", "phase_duration_s", "patient_view")


def _enc_hook(obj: Any) -> Any:
    """numpy scalars (a protocol's ``set_live`` values) as the Python numbers ``json.dumps`` took them for."""
    item = getattr(obj, "item", None)
    if item is not None and getattr(obj, "shape", None) == ():
        return item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


_ENCODER = msgspec.json.Encoder(enc_hook=_enc_hook)
_DECODER = msgspec.json.Decoder()


def encode_json_bytes(message: Any) -> bytes:
    """``message`` as compact UTF-8 JSON (msgspec: 8x faster than ``json.dumps`` on a frame's floats).  What
    msgspec cannot encode goes through ``json.dumps`` as before (and fails there as it did)."""
    try:
        return _ENCODER.encode(message)
    except (TypeError, ValueError, OverflowError):
        return json.dumps(message, separators=(",", ":"), ensure_ascii=False).encode()


def encode_json(message: Any) -> str:
    """``message`` as compact JSON text (the separators and the unescaped UTF-8 of Starlette's ``send_json``)."""
    return encode_json_bytes(message).decode()


class EncodedFrame(Mapping[str, Any]):
    """A live frame (``type: "frame"``) as the JSON text every viewer gets, encoded once in the session process.

    It reads as the frame's mapping: the keys in :data:`HEAD_KEYS` come from a small header sent with the text;
    any other key decodes the text, once (a patient display's subset, the 3D view).  ``advance_blocked`` (the
    protocol's reason not to advance now, for the session's proxy) and ``station_health`` (the driver's own
    per-stream health, which the web process assesses and adds to the text: :meth:`with_station_health`) travel
    beside it."""

    __slots__ = ("text", "head", "advance_blocked", "station_health", "_frame")

    def __init__(self, text: str, head: Mapping[str, Any], advance_blocked: str | None = None,
                 station_health: list[dict[str, Any]] | None = None) -> None:
        self.text = text
        self.head = dict(head)
        self.advance_blocked = advance_blocked
        #: the driver's per-stream health as reported (not in ``text`` yet), or None
        self.station_health = station_health
        self._frame: dict[str, Any] | None = None

    @property
    def frame(self) -> dict[str, Any]:
        """The decoded frame (decoded once)."""
        if self._frame is None:
            self._frame = _DECODER.decode(self.text)
        return self._frame

    def __getitem__(self, key: str) -> Any:
        head = self.head
        if key in head:
            return head[key]
        return self.frame[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.frame)

    def __len__(self) -> int:
        return len(self.frame)

    def with_station_health(self, health: Any) -> EncodedFrame:
        """This frame with ``station_health`` (the web process's assessment) as its last key, as the frame the web
        process encoded itself had it."""
        text = f'{self.text[:-1]},"station_health":{encode_json(health)}}}'
        return EncodedFrame(text, self.head, self.advance_blocked, None)

    def __repr__(self) -> str:
        return f"EncodedFrame({self.head!r}, {len(self.text)} chars)"


def wire_payload(frame: Mapping[str, Any], advance_blocked: str | None) -> tuple[dict[str, Any], str | None,
                                                                               list[dict[str, Any]] | None, bytes]:
    """What the session process sends for a live frame (``LiveDoc.to_json()``): the header, the protocol's advance
    reason, the driver's raw station health (None in most frames) and the JSON text of the rest, as bytes."""
    body = dict(frame)
    health = body.pop("station_health", None)
    head = {k: body.get(k) for k in HEAD_KEYS}
    return head, advance_blocked, health, encode_json_bytes(body)


def from_wire(payload: tuple[dict[str, Any], str | None, list[dict[str, Any]] | None, bytes]) -> EncodedFrame:
    """The web process's :class:`EncodedFrame` of a :func:`wire_payload`."""
    head, advance_blocked, health, data = payload
    return EncodedFrame(data.decode(), head, advance_blocked, health)
