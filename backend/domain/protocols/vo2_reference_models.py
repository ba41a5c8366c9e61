"""ARX models our ``vo2_identification`` identified on the simulated presets, for the cross-subject check.

Thesis 5.4.3 / Fig. 5.7 closes the one controller (designed on S_A's model) around the models identified for
the
other subjects.  These are *identification results* (inputs of that check, not answers): one default
``vo2_identification`` session per preset (seed 1, the preset's patient record, through the real runner),
regenerated with ``.venv/bin/python -m bench.bench_vo2_visit --reference-models`` whenever the simulators
change;
``tests/unit/protocols/test_vo2_protocols.py`` re-identifies one of them and checks it still matches.  As in
the
thesis, S_B's and S_D's fits are poor (hyperventilation, 5.5) and their chosen structure is not arx111.
Since the Lokomat display shows the signed active estimate (docs/work_rate.md) the table was regenerated: S_D's
chosen model (fit -2 %) even has a negative gain, which the cross-subject check then shows as not stabilised.
Units: reference work rate W -> VO2 ml/min, Ts = 20 s.  Also selectable as ``design_model =
"reference:<preset>"``.
"""

from __future__ import annotations

from typing import Any

REFERENCE_MODELS: dict[str, dict[str, Any]] = {
    'vo2_sa': {"A": [1.0, -0.815127], "B": [0.858454], "k": 1, "fit_pct": 26.62, "name": "arx111", "sample_time_s": 20.0, "seed": 1, "work_rate_range_w": [24.5, 49.0]},
    'vo2_sb': {"A": [1.0, -0.644502, 0.330842], "B": [3.355468], "k": 4, "fit_pct": 9.72, "name": "arx214", "sample_time_s": 20.0, "seed": 1, "work_rate_range_w": [23.0, 46.0]},
    'vo2_sc': {"A": [1.0, -0.746772], "B": [0.748781], "k": 1, "fit_pct": 4.75, "name": "arx111", "sample_time_s": 20.0, "seed": 1, "work_rate_range_w": [24.75, 49.5]},
    'vo2_sd': {"A": [1.0, -0.600507], "B": [-0.883711], "k": 2, "fit_pct": -2.18, "name": "arx112", "sample_time_s": 20.0, "seed": 1, "work_rate_range_w": [17.0, 34.0]},
    'vo2_se': {"A": [1.0, -0.783637], "B": [0.835468], "k": 1, "fit_pct": 23.38, "name": "arx111", "sample_time_s": 20.0, "seed": 1, "work_rate_range_w": [22.0, 44.0]},
}
