"""Issue 18, found defects 3, 4 and 8: the session report and the patient page as a clinician reads them.

4. a results page opens with the outcome (IET peak work rate and end reason, max effort's bout table, A-B-A's
   Table II), then the comparison with the previous completed visit; every result value is folded away; no page is
   wider than the window (before: 13,500-23,000 px tall, wider than the window);
3. the printed report's first page is the summary (session, outcome, key plot), the detail starts on page 2, the
   charts fit the page width (before: cut at the right edge) and the raw values are not printed (before: 10 pages);
8. trends compare like with like: completed sessions are plotted, others listed as "not completed"; one group per
   A-B-A mode (therapist, trainer, both); one unit per chart; the x axis is labelled with the visits' dates.

The sessions are short fast-clock runs made once for the module.
"""

from __future__ import annotations

import re
import time
import uuid
from typing import Any, Iterator

import httpx
import pytest
from playwright.sync_api import Page, expect
from playwright.sync_api import TimeoutError as PlaywrightTimeoutError

from tests.browser.conftest import audit, login
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser

ME_PARAMS = {"rest_s": 5, "passive_s": 40, "settle_s": 5, "bouts": 2, "bout_s": 8, "bout_settle_s": 3,
             "recovery_s": 10}
IET_PARAMS = {"rest_s": 5, "passive_s": 40, "settle_s": 5, "ramp_to_max_s": 60, "max_active_s": 120,
              "final_passive_s": 10, "tracking_settle_s": 10}
#: A4 minus the print stylesheet's 14 mm side margins, in CSS px (96 per inch)
PRINT_WIDTH_PX = round((210 - 28) / 25.4 * 96)


def _start_and_wait(api: httpx.Client, sids: list[int]) -> None:
    for sid in sids:
        api.post(f"/sessions/{sid}/start").raise_for_status()
        deadline = time.monotonic() + 120
        while api.get(f"/sessions/{sid}").json()["state"] != "completed":
            assert time.monotonic() < deadline, api.get(f"/sessions/{sid}").json()
            time.sleep(0.2)


def _create(api: httpx.Client, pid: int, protocol: str, preset: str, params: dict[str, Any], seed: int = 1) -> int:
    r = api.post("/sessions", json={"patient_id": pid, "protocol": protocol, "clock": "fast", "preset": preset,
                                    "seed": seed, "params": params})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


@pytest.fixture(scope="module")
def visits(server: LiveServer) -> Iterator[dict[str, Any]]:
    """One Lokomat patient: two max-effort tests and two short IETs (fast clock, completed), a max effort and two
    A-B-A visits (therapist, trainer) aborted before their start."""
    api = server.client("clinician")
    try:
        r = api.post("/patients", json={"code": f"R{uuid.uuid4().hex[:6].upper()}", "paretic_side": "right",
                                        "body_mass_kg": 102.0})
        r.raise_for_status()
        pid = int(r.json()["id"])
        out: dict[str, Any] = {"patient": pid}
        out["me1"] = _create(api, pid, "max_effort", "lokomat_s1", ME_PARAMS, seed=1)
        _start_and_wait(api, [out["me1"]])
        out["me2"] = _create(api, pid, "max_effort", "lokomat_s1", ME_PARAMS, seed=2)
        _start_and_wait(api, [out["me2"]])
        out["iet"] = _create(api, pid, "iet", "lokomat_s1", IET_PARAMS, seed=1)
        _start_and_wait(api, [out["iet"]])
        out["iet2"] = _create(api, pid, "iet", "lokomat_s1", IET_PARAMS, seed=2)
        _start_and_wait(api, [out["iet2"]])
        out["me_aborted"] = _create(api, pid, "max_effort", "lokomat_s1", ME_PARAMS)
        api.post(f"/sessions/{out['me_aborted']}/abort", json={"reason": "patient unwell"}).raise_for_status()
        for guide in ("therapist", "trainer"):
            sid = _create(api, pid, "aba_gait", "ndt_patient_2", {"visit": "single", "guide": guide})
            api.post(f"/sessions/{sid}/abort", json={"reason": "straps"}).raise_for_status()
            out[f"aba_{guide}"] = sid
        yield out
    finally:
        api.close()


_saved: dict[int, tuple[float, Any]] = {}


def _set_elapsed(server: LiveServer, sid: int, value: float | None) -> None:
    """Set (or restore, None) a session's stored clock as after a restart: the runner forgotten (its live clock
    gone), the stored one lagging, as an interrupted session's."""
    from backend.storage.models import TrainingSession

    runners = server.app.state.manager.runners
    with server.app.state.session_factory() as db:
        s = db.get(TrainingSession, sid)
        if value is None:
            s.elapsed_s, runner = _saved.pop(sid)
            if runner is not None:
                runners[sid] = runner
        else:
            _saved.setdefault(sid, (s.elapsed_s, runners.pop(sid, None)))
            s.elapsed_s = value
        db.commit()


def _not_wider_than_the_window(page: Page) -> None:
    sizes = page.evaluate("() => ({scroll: document.documentElement.scrollWidth, inner: window.innerWidth})")
    assert sizes["scroll"] <= sizes["inner"], sizes


# ------------------------------------------------------------------------------------------------------ defect 4
def test_results_open_with_the_outcome_and_the_previous_visit(page: Page, server: LiveServer,
                                                              visits: dict[str, Any], api: httpx.Client) -> None:
    iet = api.get(f"/sessions/{visits['iet']}/results").json()
    login(page, server, hash_=f"#/sessions/{visits['iet']}/results")
    outcome = page.locator("#outcome")
    expect(outcome.locator("[data-outcome=peak_work_rate_w] td")).to_have_text(f"{iet['peak_work_rate_w']:.1f} W")
    expect(outcome.locator("[data-outcome=end_reason] td")).to_contain_text(iet["active_end"]["reason"])
    # the outcome comes before every other section; the raw tree is folded and not even built until opened
    order = page.locator("main section").evaluate_all("(els) => els.map((e) => e.id || e.getAttribute('aria-label'))")
    assert order.index("outcome") == 1 and order.index("outcome") < order.index("recorded-signals"), order
    raw = page.locator("#results-raw")
    expect(raw).not_to_have_attribute("open", "")
    expect(page.locator("#results-tree > *")).to_have_count(0)
    expect(page.locator("#no-previous-visit")).to_be_visible()  # the first IET of this patient
    page.wait_for_function("() => window.__rehabloop.resultsPlot && document.querySelector('#recorded-plot canvas')")
    height = page.evaluate("() => document.documentElement.scrollHeight")
    assert height < 5000, height
    _not_wider_than_the_window(page)
    audit(page, "50_iet_results_outcome")
    raw.locator("summary").click()
    expect(page.locator("#results-tree dl").first).to_be_visible()
    _not_wider_than_the_window(page)  # opened: wide tables scroll inside their card

    # max effort: the bout table, and the comparison with the previous completed max effort (not the aborted one)
    me1, me2 = (api.get(f"/sessions/{visits[k]}/results").json() for k in ("me1", "me2"))
    page.goto(f"{server.url}/#/sessions/{visits['me2']}/results")
    expect(page.locator("#bout-table tbody tr")).to_have_count(len(me2["bouts"]))
    expect(page.locator("#bout-table tbody tr.best")).to_have_count(1)
    row = page.locator("#previous-visit-table tr[data-metric=max_work_rate_w]")
    expect(row).to_be_visible()
    expect(page.locator("#previous-visit-table thead")).to_contain_text(f"#{visits['me1']}")
    cells = row.locator("td").all_inner_texts()
    now, before, change = (float(c.removesuffix(" W").replace("−", "-").replace("±", "")) for c in cells)
    d = me2["max_work_rate_w"] - me1["max_work_rate_w"]
    assert (now, before, change) == pytest.approx((me2["max_work_rate_w"], me1["max_work_rate_w"], d), abs=0.051)
    assert cells[2][0] == ("+" if d > 0 else "−" if d < 0 else "±"), cells
    _not_wider_than_the_window(page)
    audit(page, "51_max_effort_results_bouts_previous")

    # a stored clock that lags the data (an interrupted session's 0:02 for 11 s of data, found 15): the data's end
    _set_elapsed(server, visits["me1"], 2.0)
    try:
        page.goto(f"{server.url}/#/sessions/{visits['me1']}/results")
        expect(page.locator("#report-duration-note")).to_contain_text("last stored at 0:02")
        plotted_end = page.evaluate("() => { const x = window.__rehabloop.resultsPlot.data[0]; return x.at(-1); }")
        assert plotted_end > 60
        minutes, seconds = divmod(int(plotted_end), 60)
        expect(page.locator("#report-duration")).to_have_text(f"{minutes}:{seconds:02d}")
    finally:
        _set_elapsed(server, visits["me1"], None)

    # an A-B-A ended before its start: said so, not an empty phase table (found 15)
    page.goto(f"{server.url}/#/sessions/{visits['aba_trainer']}/results")
    expect(page.locator("#never-started")).to_be_visible()
    expect(page.locator("#asymmetry-table, table.table-ii")).to_have_count(0)


# ------------------------------------------------------------------------------------------------------ defect 3
def _pdf_pages(pdf: bytes) -> int:
    return len(re.findall(rb"/Type\s*/Page(?![s\w])", pdf))


def test_printed_report_is_one_summary_page_then_detail(page: Page, server: LiveServer,
                                                        visits: dict[str, Any]) -> None:
    login(page, server, hash_=f"#/sessions/{visits['iet']}/results")
    page.wait_for_function("() => window.__rehabloop.resultsPlot && document.querySelector('#recorded-plot canvas')")
    expect(page.locator("#outcome [data-outcome=peak_work_rate_w]")).to_be_visible()
    screen_width = page.evaluate("() => document.querySelector('#recorded-plot canvas').getBoundingClientRect().width")
    assert screen_width > PRINT_WIDTH_PX  # drawn for a 1400 px window: wider than the paper
    # the page laid out at the paper's width: every chart inside it, the whole plot shown (scaled, not cut)
    page.set_viewport_size({"width": PRINT_WIDTH_PX, "height": 1000})
    page.emulate_media(media="print")
    measure = """() => [...document.querySelectorAll('.uplot')].map((u) => {
        const c = u.querySelector('canvas').getBoundingClientRect();
        return {right: Math.max(u.getBoundingClientRect().right, c.right), width: c.width,
                clip: u.querySelector('.u-wrap').scrollWidth - u.querySelector('.u-wrap').clientWidth}; })"""
    # a chart redraws for the new width on its next frame (the full suite once read one mid-redraw: clip 597 px):
    # wait for the layout to settle, then check it as before
    try:
        page.wait_for_function(f"""() => ({measure})().every((b) => b.right <= {PRINT_WIDTH_PX + 1}
            && b.width > {0.9 * PRINT_WIDTH_PX - 40} && b.clip <= 0)""", timeout=5000)
    except PlaywrightTimeoutError:
        pass  # the assertions below say what is wrong
    boxes = page.evaluate(measure)
    assert boxes, "the report has its key plot"
    for b in boxes:
        assert b["right"] <= PRINT_WIDTH_PX + 1 and b["width"] > 0.9 * PRINT_WIDTH_PX - 40 and b["clip"] <= 0, b
    expect(page.locator("#results-raw")).to_be_hidden()
    audit(page, "52_iet_report_print", a11y=False)
    pdf = page.pdf(format="A4", print_background=True)
    total = _pdf_pages(pdf)
    assert 2 <= total <= 4, total  # before: 10 pages, 7 of them raw coefficients
    # page 1 is the summary: without the detail the report is exactly one page
    page.evaluate("() => document.getElementById('report-detail').remove()")
    assert _pdf_pages(page.pdf(format="A4", print_background=True)) == 1


# ------------------------------------------------------------------------------------------------------ defect 8
def test_trends_compare_like_with_like(page: Page, server: LiveServer, visits: dict[str, Any]) -> None:
    login(page, server, hash_=f"#/patients/{visits['patient']}")
    expect(page.locator("#trends .trend-group").first).to_be_visible(timeout=15_000)
    # aborted visits are listed, marked, and not plotted
    me = page.locator("#trends .trend-group[data-protocol=max_effort]")
    expect(me.locator(f"tr[data-session='{visits['me_aborted']}']")).to_contain_text("not completed: aborted")
    expect(me.locator("tr.not-completed")).to_have_count(1)
    charts = page.evaluate("""() => window.__rehabloop.trendCharts.map((c) => ({protocol: c.protocol, mode: c.mode,
        unit: c.unit, sessions: c.sessions, ticks: c.ticks,
        drawn: c.plot.axes[0].values(c.plot, c.plot.data[0]).map(String),
        series: c.plot.series.length - 1}))""")
    me_charts = [c for c in charts if c["protocol"] == "max_effort"]
    assert len(me_charts) == 1 and sorted(me_charts[0]["sessions"]) == sorted([visits["me1"], visits["me2"]])
    # one unit per chart: the IETs' peak work rate and tracking RMSE (W), time within the band (%): two charts
    iet_units = sorted(c["unit"] for c in charts if c["protocol"] == "iet")
    assert iet_units == ["%", "W"], charts
    assert len({(c["protocol"], c["unit"]) for c in charts}) == len(charts)
    # dates on the axis (two visits on one day: with the time), never seconds
    for c in charts:
        assert c["drawn"] == c["ticks"], c
        for t in c["ticks"]:
            assert re.search(r"\b20\d\d\b", t) and not re.fullmatch(r"[\d.:]+", t), c
    # A-B-A: one group per mode (therapist and trainer never share a line)
    modes = page.locator("#trends .trend-group[data-protocol=aba_gait]").evaluate_all(
        "(els) => els.map((e) => e.dataset.mode).sort()")
    assert modes == ["therapist", "trainer"], modes
    expect(page.locator("#trends .trend-group[data-mode=therapist] h3")).to_contain_text("therapist")
    # the record's stored models are one line each, their coefficients folded
    expect(page.locator("#model-list details").first).not_to_have_attribute("open", "")
    height = page.evaluate("() => document.documentElement.scrollHeight")
    assert height < 6000, height
    _not_wider_than_the_window(page)
    audit(page, "53_patient_trends_like_with_like")


def test_vo2_peak_and_rer_from_breaths(page: Page, server: LiveServer) -> None:
    """The report's VO2 peak: the highest mean over any 20 s of breaths, and VCO2/VO2 over the same breaths,
    checked against the same definition computed here."""
    t = [3.0 * i for i in range(60)]
    vo2 = [2000.0 + 10 * (i % 3) + (x - 60) * (100 - x) / 40 if 60 <= x <= 100 else 1000.0 for i, x in enumerate(t)]
    vco2 = [1.1 * v if v > 1500 else 0.85 * v for v in vo2]
    page.goto(f"{server.url}/")
    got = page.evaluate("""async ([t, a, b]) => (await import('/static/js/report.js')).vo2Peak(t, a, b)""",
                        [t, vo2, vco2])
    best = max((sum(vo2[j] for j in range(len(t)) if ti - 20 <= t[j] <= ti)
                / sum(1 for j in range(len(t)) if ti - 20 <= t[j] <= ti), ti) for ti in t if ti >= 20)
    assert got["vo2"] == pytest.approx(best[0]) and got["t_end_s"] == best[1]
    window = [j for j in range(len(t)) if best[1] - 20 <= t[j] <= best[1]]
    assert got["rer"] == pytest.approx(sum(vco2[j] for j in window) / sum(vo2[j] for j in window))
    assert got["rer"] == pytest.approx(1.1)  # the whole window is on the plateau
