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
Units: reference work rate W -> VO2 ml/min, Ts = 20 s.  Also selectable as ``design_model =
"reference:<preset>"``.
"""

from __future__ import annotations

from typing import Any

REFERENCE_MODELS: dict[str, dict[str, Any]] = {
    'vo2_sa': {"A": [1.0, -0.824495], "B": [0.965429], "k": 1, "fit_pct": 35.12, "name": "arx111", "sample_time_s": 20.0, "seed": 1, "work_rate_range_w": [24.5, 49.0]},
    'vo2_sb': {"A": [1.0, -0.45335], "B": [1.808093], "k": 3, "fit_pct": 2.1, "name": "arx113", "sample_time_s": 20.0, "seed": 1, "work_rate_range_w": [23.0, 46.0]},
    'vo2_sc': {"A": [1.0, -0.785044], "B": [0.849857], "k": 1, "fit_pct": 11.43, "name": "arx111", "sample_time_s": 20.0, "seed": 1, "work_rate_range_w": [24.75, 49.5]},
    'vo2_sd': {"A": [1.0, -0.598327], "B": [1.174827], "k": 3, "fit_pct": -11.02, "name": "arx113", "sample_time_s": 20.0, "seed": 1, "work_rate_range_w": [17.0, 34.0]},
    'vo2_se': {"A": [1.0, -0.829797], "B": [1.000576], "k": 1, "fit_pct": 28.97, "name": "arx111", "sample_time_s": 20.0, "seed": 1, "work_rate_range_w": [22.0, 44.0]},
}
