"""Fault injection flags of ``rehabloop device-emulator`` (what a real device app can get wrong).

Timed faults (drop, stall, clock jump, restart) happen ``--fault-at`` seconds (wall) after the first command
sample out of the safe state arrived (a session's first control tick sends it); the others hold from the start.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field


@dataclass
class EmulatorFaults:
    #: streams that stop (the device app goes on with the others and its status)
    drop: set[str] = field(default_factory=set)
    #: the whole device app freezes this long once (no sample, no status)
    stall_ms: float = 0.0
    #: SD of the time stamps' jitter (ms)
    jitter_ms: float = 0.0
    #: the device clock jumps by this much once (s; negative: back)
    clock_jump_s: float = 0.0
    #: the device app closes every outlet once and opens them again after this gap (s; None: no restart)
    restart_gap_s: float | None = None
    #: stream -> factor of its actual rate (the declared rate unchanged)
    rate_factor: dict[str, float] = field(default_factory=dict)
    #: stream -> the rate it declares (Hz)
    declare_rate: dict[str, float] = field(default_factory=dict)
    #: stream -> the number of channels it sends
    channel_count: dict[str, int] = field(default_factory=dict)
    #: (stream, channel) -> the unit it declares
    unit: dict[tuple[str, str], str] = field(default_factory=dict)
    #: timed faults this long after the first host connection (wall s)
    fault_at_s: float = 1.0

    @property
    def timed(self) -> bool:
        return bool(self.drop or self.stall_ms or self.clock_jump_s or self.restart_gap_s is not None)


def add_fault_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("fault injection")
    g.add_argument("--drop", action="append", default=[], metavar="STREAM", help="stop sending STREAM")
    g.add_argument("--stall", type=float, default=0.0, metavar="MS", help="freeze the whole app MS ms once")
    g.add_argument("--jitter", type=float, default=0.0, metavar="MS", help="time-stamp jitter SD (ms)")
    g.add_argument("--clock-jump", type=float, default=0.0, metavar="S", help="device clock jumps S seconds once")
    g.add_argument("--restart", type=float, default=None, metavar="GAP_S",
                   help="close every outlet once and reopen them GAP_S seconds later")
    g.add_argument("--wrong-rate", action="append", default=[], metavar="STREAM=FACTOR",
                   help="send STREAM at FACTOR x its rate (the declared rate unchanged)")
    g.add_argument("--declare-rate", action="append", default=[], metavar="STREAM=HZ",
                   help="declare another nominal rate for STREAM")
    g.add_argument("--wrong-channels", action="append", default=[], metavar="STREAM=N",
                   help="send N channels on STREAM")
    g.add_argument("--wrong-unit", action="append", default=[], metavar="STREAM.CHANNEL=UNIT",
                   help="declare UNIT for a channel")
    g.add_argument("--fault-at", type=float, default=1.0, metavar="S",
                   help="timed faults S seconds after the first command from a host (default 1)")


def _pairs(items: list[str], what: str) -> list[tuple[str, str]]:
    out = []
    for item in items:
        if "=" not in item:
            raise SystemExit(f"error: {what} needs KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        out.append((k, v))
    return out


def faults_from_args(args: argparse.Namespace) -> EmulatorFaults:
    unit = {}
    for k, v in _pairs(args.wrong_unit, "--wrong-unit"):
        if "." not in k:
            raise SystemExit(f"error: --wrong-unit needs STREAM.CHANNEL=UNIT, got {k!r}")
        s, c = k.split(".", 1)
        unit[(s, c)] = v
    return EmulatorFaults(
        drop=set(args.drop), stall_ms=args.stall, jitter_ms=args.jitter, clock_jump_s=args.clock_jump,
        restart_gap_s=args.restart,
        rate_factor={k: float(v) for k, v in _pairs(args.wrong_rate, "--wrong-rate")},
        declare_rate={k: float(v) for k, v in _pairs(args.declare_rate, "--declare-rate")},
        channel_count={k: int(v) for k, v in _pairs(args.wrong_channels, "--wrong-channels")},
        unit=unit, fault_at_s=args.fault_at)
