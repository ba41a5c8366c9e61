"""The VO2 identification's results page shows the model the controller will be designed on (issue 15: "the
unbiased one, with its gain and time constant and their confidence intervals shown"), and whether hyperventilation
episodes were found and taken into account; the control session's page says which model it was designed on and
how the check over the model's uncertainty went."""

from __future__ import annotations

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import audit, login, new_patient, run_fast
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser

#: a short identification (900 s of PRBS) on the subject with hyperventilation episodes
IDENT_PARAMS = {"rest_s": 20, "passive_s": 60, "prbs_s": 900, "discard_s": 20, "settle_s": 10,
                "passive_vo2_window_s": 40}


def test_identification_results_show_the_design_model_with_its_intervals(page: Page, server: LiveServer,
                                                                        api: httpx.Client) -> None:
    pid = new_patient(api, "DM", body_mass_kg=72.0, max_work_rate_w=98.0, vo2_peak_ml_min=3456.0)
    sid = run_fast(api, pid, "vo2_identification", "vo2_sb", IDENT_PARAMS)
    dm = api.get(f"/sessions/{sid}/results").json()["design_model"]
    assert dm["method"] == "ct_kinetics" and dm["continuous"]["measured_disturbance"]["used"] is True
    login(page, server, hash_=f"#/sessions/{sid}/results")
    table = page.locator("#vo2-ident-summary")
    expect(table.locator("tr[data-outcome='design_model'] td")).to_contain_text("kinetics fitted on the breaths")
    gain = table.locator("tr[data-outcome='design_gain'] td")
    expect(gain).to_contain_text(f"{dm['static_gain_ml_min_per_w']:.2f} ml/min per W")
    expect(gain).to_contain_text(f"95 % interval {dm['gain_ci'][0]:.2f}-{dm['gain_ci'][1]:.2f}")
    expect(table.locator("tr[data-outcome='design_tau'] td")).to_contain_text(f"{round(dm['time_constant_s'])} s")
    expect(table.locator("tr[data-outcome='hyperventilation'] td")).to_contain_text("taken into account")
    # Table 5.2's ARX selection stays, after the design model
    expect(table.locator("tr[data-outcome='selected'] th")).to_contain_text("Table 5.2")
    audit(page, "60_vo2_identification_design_model")


def test_design_model_and_uncertainty_texts(page: Page, server: LiveServer) -> None:
    page.goto(f"{server.url}/")
    got = page.evaluate("""async () => {
      const m = await import('/static/js/protocols/vo2.js');
      const rows = m.designModelRows({method: "ct_kinetics", static_gain_ml_min_per_w: 5.81, gain_ci: [4.9, 6.7],
        time_constant_s: 220, time_constant_ci_s: [-196.5, 636], delay_s: 9.5,
        continuous: {measured_disturbance: {used: false}}});
      return {rows: rows.map((r) => [r[0], r[1]]), none: m.designModelRows(null)[0][1],
        notChecked: m.uncertaintyText({checked: false, reason: "no covariance"}),
        passed: m.uncertaintyText({checked: true, passed: true, level: 0.95, rise_time_range_s: [170, 240],
                                   rise_time_band_s: [100, 300]}),
        failed: m.uncertaintyText({checked: true, passed: false, reason: "3 of 17 models make the loop unstable"}),
        designedOn: m.designedOnText({source: "patient record (vo2_identification of session 4)",
                                      static_gain_ml_min_per_w: 5.8, gain_ci: [5.0, 6.6]}),
        rise: m.riseTimeText({measured: 4, designed: 200, disturbance_corrected: {measured: 172.4}}),
        risePlain: m.riseTimeText({measured: 190, designed: 200}),
        riseFit: m.riseTimeText({measured: 147.3, measured_fit: 213.0, fit: {beyond_window: false}, designed: 200}),
        riseFitDc: m.riseTimeText({measured: 4, measured_fit: 12, designed: 200, fit: {},
          disturbance_corrected: {measured: 160.2, measured_fit: 181.6, fit: {beyond_window: true}}}),
        riseNone: m.riseTimeText({measured: null, measured_fit: null, fit: {final_value: 0.884}, designed: 200})};
    }""")
    rows = dict(got["rows"])
    assert rows["Static gain"] == "5.81 ml/min per W (95 % interval 4.90-6.70 ml/min per W)"
    # a normal interval reaching below 0 for a time constant is said so, not printed as a negative time
    assert rows["Time constant"] == "220 s (95 % interval up to 636 s; the record does not bound it from below)"
    assert rows["Transport delay"] == "9.5 s"
    assert rows["Hyperventilation"] == "no episodes found in the gas exchange"
    assert got["none"].startswith("none identified")
    assert got["notChecked"] == "not checked: no covariance"
    assert got["passed"] == "passed: stable over the 95 % region, rise time 170-240 s (band 100-300 s)"
    assert got["failed"] == "failed: 3 of 17 models make the loop unstable"
    assert got["rise"] == ("measured 4 s (172 s without the hyperventilation episodes, estimated from the excess CO2), "
                           "designed 200 s")
    assert got["risePlain"] == "measured 190 s, designed 200 s"  # results stored before the fitted reading
    assert got["riseFit"] == "213 s (fitted step response); first crossings 147 s. Designed 200 s"
    assert got["riseFitDc"] == ("12 s (fitted step response); first crossings 4 s. Without the hyperventilation "
                                "episodes (estimated from the excess CO2): 182 s (fitted step response, its 90 % "
                                "after the step's end); first crossings 160 s. Designed 200 s")
    assert got["riseNone"] == ("90 % not reached (the fitted response levels off at 88 %); first crossings –. "
                               "Designed 200 s")
    assert got["designedOn"] == ("patient record (vo2_identification of session 4); static gain 5.80 ml/min per W "
                                 "(95 % interval 5.00-6.60 ml/min per W)")
