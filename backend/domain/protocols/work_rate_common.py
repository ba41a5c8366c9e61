"""What the Lokomat work-rate protocols' definitions share: the station check and the first two phases."""

from __future__ import annotations

from typing import TypeVar

from backend.domain.devices.base import StationInfo
from backend.domain.protocols.base import Phase, ProtocolDefinition
from backend.domain.protocols.work_rate_feedback import check_work_rate_station
from backend.domain.protocols.work_rate_params import LOKOMAT_STATIONS, WorkRateParams

WP = TypeVar("WP", bound=WorkRateParams)


class LokomatProtocol(ProtocolDefinition[WP]):
    """A work-rate protocol: it needs the orthosis's forces and angles (or a work-rate stream) and the display
    actuators of a Lokomat station."""

    stations = LOKOMAT_STATIONS

    def check_station(self, station: StationInfo) -> None:
        super().check_station(station)
        check_work_rate_station(station)


def common_phases(p: WorkRateParams) -> list[Phase]:
    """Rest standing in the Lokomat, then passive walking that calibrates the passive model (thesis 4.3.11)."""
    return [
        Phase("rest", "Rest: stand in the Lokomat", p.rest_s, "phase", kind="rest"),
        Phase(
            "passive",
            "Passive walking (calibration)",
            p.passive_s,
            "phase",
            kind="passive",
            role="calibration",
            guide="orthosis",
        ),
    ]
