"""What a simulated station exposes beyond a real one, typed (issue 12, "simulator hooks made explicit").

A simulated station sets ``station.sim`` to a :class:`SimHooks`; a real station has none, and the runner hands
``RunContext.sim = None`` to the protocol.  A protocol therefore says plainly what it does on a real device (no
virtual therapist to engage, no ground truth to compare with) instead of looking hooks up with ``getattr`` and
swallowing what fails.  A hook that raises is a simulator bug: it fails the session loudly like any other bug.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol


class SimTherapist(Protocol):
    """The virtual therapist of the simulated NDT station (``sim_devices/ndt/therapist.py``): the person whose
    guidance phase A1 records and the trainer learns from."""

    @property
    def engaged(self) -> bool: ...

    def engage(self, t_s: float) -> None: ...

    def release(self) -> None: ...

    def pull_lb(self, t_s: float) -> tuple[float, float]:
        """What the therapist means to pull (left, right, lb) at ``t_s``: the truth behind the load cells."""
        ...


@dataclass(frozen=True)
class SimHooks:
    """A simulated station's hooks.

    ``truth``: what the simulator exposes about itself at the end of a run (its model parameters, the simulated
    person's true values); stored with the session and given to ``compute`` as ``record.sim_truth``.
    ``truth_now``: the simulated person's instantaneous truth (e.g. ``active_work_rate_w``), for protocols that
    record it as a labelled ``sim_truth`` stream while they run (``None``: the station has none).
    ``therapist``: the virtual therapist (NDT station only).  ``rest``: let the simulated person rest for a
    time (recovery between blocks; ``None``: not modelled)."""

    truth: Callable[[], dict[str, Any]]
    truth_now: Callable[[], dict[str, Any]] | None = None
    therapist: SimTherapist | None = None
    rest: Callable[[float], None] | None = None


def station_sim(station: object) -> SimHooks | None:
    """The station's :class:`SimHooks`, or ``None`` for a real station (one without a ``sim`` attribute).

    The only place the attribute is looked up by name; anything but a :class:`SimHooks` there is an error."""
    sim = getattr(station, "sim", None)
    if sim is None or isinstance(sim, SimHooks):
        return sim
    raise TypeError(f"station {type(station).__name__}.sim is a {type(sim).__name__}, not SimHooks")
