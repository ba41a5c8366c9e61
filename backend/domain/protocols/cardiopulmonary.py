"""The ventilatory threshold of a session that recorded breaths during an incremental load (issue 18).

The ``breath`` stream (``vo2_ml_min``, ``vco2_ml_min``, ``ve_l_min``: one sample per breath, at its end) of the
incremental phase goes to the V-slope detector (:mod:`backend.domain.analysis.ventilatory_threshold`, Beaver,
Wasserman & Whipp 1986).  Only the record is read, so re-analysis gives the same block.  Sessions without a
breath stream (a Lokomat without a gas analyser) get no block: the field is left out of the results.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from backend.domain.analysis.ventilatory_threshold import detect
from backend.domain.runner.record import RunRecord

BREATH_STREAM = "breath"


def ventilatory_threshold_block(
    record: RunRecord, phase: str, work_rate: tuple[Sequence[float], Sequence[float]] | None
) -> dict[str, Any] | None:
    """The detector's result on the breaths of ``phase`` (None: no breath stream, or the phase never ran).

    ``work_rate`` is ``(t_s, W)`` of the load during the phase (the IET's target).  The % of peak is of this
    test's VO2 peak (highest 9-breath mean in the phase), as an exercise-test report gives it.
    """
    if not record.has(BREATH_STREAM):
        return None
    ph = record.phase(phase)
    if ph is None:
        return None
    end = ph.t_end_s if ph.t_end_s is not None else record.end_t_s
    s = record.stream(BREATH_STREAM).window(ph.t_start_s, end + 1e-9)
    names = s.names
    if "vo2_ml_min" not in names or "vco2_ml_min" not in names:
        return None
    ve = s.column("ve_l_min") if "ve_l_min" in names else None
    wr = None if work_rate is None else (np.asarray(work_rate[0], float), np.asarray(work_rate[1], float))
    result = detect(s.t_s, s.column("vo2_ml_min"), s.column("vco2_ml_min"), ve, work_rate=wr,
                    t_start_s=ph.t_start_s)
    out = result.to_dict()
    out["phase"] = phase
    out["t_into_phase_s"] = None if result.t_s is None else round(result.t_s - ph.t_start_s, 3)
    out["work_rate_note"] = "the target work rate at the time VO2 reached the threshold (VO2 lags the load)"
    return out
