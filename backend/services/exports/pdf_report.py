"""The session report as a PDF made by the server (issue 20, item 4): HTML rendered by WeasyPrint.

The same content, in the same order, as the results page printed with ``frontend_static/css/print.css``: page 1
is the summary (the session, its outcome first, the key plots), the detail (the settings, the settings log, the
phases, the control-loop timing, the events) starts on page 2; every result value stays on the screen only, as
there.  Each page carries the running title and its number, and the footer says who ran the session and which
software version made the report.  Plots are matplotlib figures written as SVG and drawn by WeasyPrint as vector
graphics (no raster image in the PDF).

Why WeasyPrint (not ReportLab): it lays out the HTML and CSS the print view already is, and Debian's pango
libraries it needs are on the machines (the Makefile installs them when missing, as it does Chromium).

Everything comes from the record and :class:`SessionMeta`, and the job runs in a sandbox worker (matplotlib and
WeasyPrint take a few hundred milliseconds and tens of MB per report).
"""

from __future__ import annotations

import base64
import html
import io
from datetime import datetime, timezone
from typing import Any, Mapping, Sequence

import numpy as np

from backend.domain.runner.record import RunRecord
from backend.services.exports.common import SessionMeta, finite_or_none, flatten, patient_code, phase_rows

#: the results keys shown first, per protocol (the API contract's keys): (label, dotted path, unit)
OUTCOME_KEYS: dict[str, list[tuple[str, str, str]]] = {
    "aba_gait": [("Guide", "guide", ""), ("Paretic side", "paretic_side", ""),
                 ("Force tracking RMSE left", "force_tracking_rmse_lb.left", "lb"),
                 ("Force tracking RMSE right", "force_tracking_rmse_lb.right", "lb")],
    "set": [("Maximal work rate", "max_work_rate_w", "W"), ("Tracking RMSE", "tracking.rmse_w", "W"),
            ("Within 10 %", "tracking.within_10pct_fraction", ""), ("Passive model fit", "passive_model.fit_pct", "%")],
    "iet": [("Maximal work rate", "max_work_rate_w", "W"), ("Tracking RMSE", "tracking.rmse_w", "W"),
            ("Within 10 %", "tracking.within_10pct_fraction", ""), ("Passive model fit", "passive_model.fit_pct", "%")],
    "max_effort": [("Maximal work rate", "max_work_rate_w", "W"),
                   ("Previous maximum", "previous_max_work_rate_w", "W")],
    "vo2_identification": [("Selected model A", "selected.A", ""), ("Selected model B", "selected.B", ""),
                           ("Delay k", "selected.k", "samples"), ("Maximal work rate", "max_work_rate_w", "W")],
    "vo2_control": [("Vector margin", "vector_margin", ""), ("Tracking RMSE", "tracking.rmse_ml_min", "ml/min"),
                    ("RMSE vs ideal", "tracking.rmse_vs_ideal_ml_min", "ml/min")],
    "sckafo_walk": [("I^alpha(PD) knee RMSE", "controllers.i_alpha_pd.knee_rmse_deg", "deg"),
                    ("PI^lambda knee RMSE", "controllers.pi_lambda.knee_rmse_deg", "deg"),
                    ("PID knee RMSE", "controllers.pid.knee_rmse_deg", "deg"),
                    ("Phase detection accuracy", "phase_detection.accuracy", ""),
                    ("Detection latency", "phase_detection.latency_ms", "ms")],
    "fes_cadence": [("Vector margin", "vector_margin", ""), ("Tracking RMSE", "tracking.rmse", ""),
                    ("Saturated fraction", "saturation.fraction", "")],
    "fes_identification": [("Selected model A", "selected.A", ""), ("Selected model B", "selected.B", "")],
}
#: streams and channels plotted first, per protocol (others: the first signal channels of the record)
PLOTS: dict[str, list[tuple[str, list[str], str]]] = {
    "aba_gait": [("load_cells", ["left_force_lb", "right_force_lb"], "Rope forces (lb)"),
                 ("gait_cycles", ["asym_sp_pct", "asym_sl_pct"], "Asymmetry per gait cycle (%)")],
    "vo2_identification": [("vo2_avg", ["vo2_ml_min"], "VO2, 20 s averages (ml/min)"),
                           ("work_rate_estimate", ["target_w", "estimate_w"], "Work rate (W)"),
                           ("heart_rate", ["hr_bpm"], "Heart rate (1/min)")],
    "vo2_control": [("vo2_avg", ["vo2_ml_min"], "VO2, 20 s averages (ml/min)"),
                    ("work_rate_estimate", ["target_w", "estimate_w"], "Work rate (W)")],
    "sckafo_walk": [("joints", ["knee_right_deg", "knee_left_deg"], "Knee angles (deg)")],
}
MAX_PLOT_POINTS = 1500
#: events listed in the detail (phase changes, designs...; the settings log has its own table)
MAX_EVENTS = 80
CSS = """
@page { size: A4; margin: 16mm 14mm 18mm;
  @top-center { content: "RehabLoop session report"; font-size: 8pt; color: #333; }
  @bottom-left { content: element(footer); }
  @bottom-right { content: "page " counter(page) " of " counter(pages); font-size: 8pt; color: #333; } }
body { font-family: sans-serif; font-size: 10.5pt; color: #000; }
h1 { font-size: 16pt; margin: 0 0 3mm; }
h2 { font-size: 12.5pt; margin: 5mm 0 2mm; border-bottom: 1px solid #000; }
table.data { width: 100%; border-collapse: collapse; font-size: 9pt; }
table.data th, table.data td { border: 1px solid #555; padding: 1.2mm 2mm; text-align: left; }
table.data th { background: #eee; }
table.data tr { break-inside: avoid; }
table.data td:first-child { white-space: nowrap; }
.head td { padding: 0.6mm 3mm 0.6mm 0; }
.head .lbl { color: #333; }
.plot { break-inside: avoid; margin: 2mm 0; }
.plot img { width: 100%; }
.detail { break-before: page; }
.footer { position: running(footer); font-size: 8pt; color: #333; }
"""


def _get(data: Mapping[str, Any], path: str) -> Any:
    cur: Any = data
    for part in path.split("."):
        if not isinstance(cur, Mapping) or part not in cur:
            return None
        cur = cur[part]
    return cur


def _fmt(v: Any, unit: str = "") -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        f = finite_or_none(v)
        return "n/a" if f is None else f"{f:.4g}{' ' + unit if unit else ''}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v[:8]) + (", ..." if len(v) > 8 else "") + "]"
    return f"{v}{' ' + unit if unit and isinstance(v, int) else ''}"


def outcome_rows(protocol: str, results: Mapping[str, Any]) -> list[tuple[str, str]]:
    """The outcome block: the protocol's contract keys, then (aba_gait) the asymmetry per phase."""
    rows = [(label, _fmt(_get(results, path), unit)) for label, path, unit in OUTCOME_KEYS.get(protocol, [])
            if _get(results, path) is not None]
    phases = results.get("phases")
    if isinstance(phases, Mapping):
        for phase, block in phases.items():
            if not isinstance(block, Mapping):
                continue
            for key, label in (("asym_sp_pct", "step-period asymmetry"), ("asym_sl_pct", "step-length asymmetry")):
                s = block.get(key)
                if isinstance(s, Mapping) and s.get("mean") is not None:
                    rows.append((f"{phase}: {label}", f"{_fmt(s.get('mean'), '%')} (sd {_fmt(s.get('sd'))}, "
                                                      f"n {s.get('n')})"))
    if not rows:
        rows = [(k, v) for k, v in flatten(results, max_items=40) if not k.startswith("simulator_truth")][:12]
    for key in ("error", "identification_error"):
        if results.get(key):
            rows.insert(0, (key.replace("_", " "), str(results[key])[:300]))
    return rows


def _svg_plot(t_s: np.ndarray, series: Sequence[tuple[str, np.ndarray]], title: str,
              phases: Sequence[Mapping[str, Any]]) -> str:
    """One plot as SVG text (matplotlib's SVG backend: vector paths, text as text)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 2.1))
    ax = fig.add_subplot(1, 1, 1)
    step = max(1, int(np.ceil(len(t_s) / MAX_PLOT_POINTS)))
    for name, y in series:
        ax.plot(t_s[::step], y[::step], linewidth=0.8, label=name)
    for ph in phases:
        ax.axvline(float(ph["onset_s"]), color="#999", linewidth=0.5, linestyle="--")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("session time (s)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    buf = io.StringIO()
    fig.savefig(buf, format="svg")
    return buf.getvalue()


def _plots(record: RunRecord) -> list[tuple[str, str]]:
    """``(title, svg)`` of the protocol's key plots (or the record's first signal streams)."""
    wanted = PLOTS.get(record.protocol)
    if wanted is None:
        wanted = []
        for st in record.streams.values():
            chans = [c.name for c in st.channels if c.role in ("force", "measured", "estimate", "reference")]
            if len(st) and chans and not st.name.startswith("sim_truth"):
                wanted.append((st.name, chans[:3], f"{st.name} ({st.channels[0].unit})"))
            if len(wanted) == 3:
                break
    phases = phase_rows(record)
    out = []
    for stream, channels, title in wanted:
        found = record.streams.get(stream)
        if found is None or not len(found):
            continue
        series = [(c, found.column(c)) for c in channels if c in found.names]
        if series:
            out.append((title, _svg_plot(found.t_s, series, title, phases)))
    return out


def _table(rows: Sequence[Sequence[str]], head: Sequence[str] | None = None) -> str:
    h = ("<tr>" + "".join(f"<th>{html.escape(x)}</th>" for x in head) + "</tr>") if head else ""
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in r) + "</tr>" for r in rows)
    return f'<table class="data">{h}{body}</table>'


def settings_log(record: RunRecord, meta: SessionMeta) -> list[tuple[str, str, str, str]]:
    """``(time, kind, message, who)`` of the setting changes, commands and alarms (the print view's log)."""
    rows = []
    source = meta.log or [{"t_s": e.t_s, "kind": e.kind, "message": e.message, "user_id": e.user_id}
                          for e in record.events]
    for e in source:
        if e.get("kind") not in ("setting", "command", "alarm", "alarm_ack", "estop", "controller"):
            continue
        t = e.get("t_s")
        uid = e.get("user_id")
        who = meta.usernames.get(int(uid), f"user {uid}") if uid is not None else "system"
        rows.append((f"{float(t):.1f} s" if t is not None else "after", str(e.get("kind")),
                     str(e.get("message"))[:200], who))
    return rows


def report_html(record: RunRecord, meta: SessionMeta) -> str:
    """The report's HTML (see the module docstring)."""
    results = meta.results or {}
    made = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    head = [("Session", f"#{meta.session_id}"), ("Protocol", record.protocol), ("Patient", patient_code(record)),
            ("State", meta.state), ("Started", meta.started_at or "n/a"), ("Ended", meta.ended_at or "n/a"),
            ("Run by", meta.operator or "n/a"), ("Station", record.station),
            ("Results version", str(meta.results_version or "n/a"))]
    head_html = "".join(f'<tr><td class="lbl">{html.escape(a)}</td><td>{html.escape(b)}</td></tr>'
                        for a, b in head)
    plots = "".join(
        f'<div class="plot"><img alt="{html.escape(t)}" src="data:image/svg+xml;base64,'
        f'{base64.b64encode(svg.encode()).decode()}"/></div>' for t, svg in _plots(record))
    phases = [(str(p["name"]), f"{p['onset_s']:.1f}", f"{p['duration_s']:.1f}", str(p["end_reason"] or ""))
              for p in phase_rows(record)]
    log = settings_log(record, meta)
    settings = [(k, _fmt(v)) for k, v in record.params.items()]
    timing = [(k, v) for k, v in flatten(results.get("loop_timing") or {}, max_items=20)]
    other = [(f"{e.t_s:.1f} s", e.kind, e.message[:160]) for e in record.events
             if e.kind not in ("setting", "command", "alarm", "alarm_ack", "estop", "controller")][:MAX_EVENTS]
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>Session {meta.session_id} report</title>
<style>{CSS}</style></head><body>
<div class="footer">Run by {html.escape(meta.operator or 'n/a')} · RehabLoop {html.escape(meta.software_version)} ·
report made {made}</div>
<h1>RehabLoop session report: session #{meta.session_id}</h1>
<table class="head">{head_html}</table>
<h2>Outcome</h2>{_table(outcome_rows(record.protocol, results), ["", "value"])}
<h2>Plots</h2>{plots or "<p>No signal to plot.</p>"}
<div class="detail">
<h2>Settings</h2>{_table(settings, ["parameter", "value"])}
<h2>Settings log</h2>{_table(log, ["time", "kind", "what", "who"]) if log else "<p>No setting changed.</p>"}
<h2>Phases</h2>{_table(phases, ["phase", "start (s)", "duration (s)", "ended"])}
{"<h2>Control-loop timing</h2>" + _table(timing, ["", "value"]) if timing else ""}
<h2>Events</h2>{_table(other, ["time", "kind", "what"]) if other else "<p>No other event.</p>"}
<p>Software version {html.escape(meta.software_version)}. Run by {html.escape(meta.operator or 'n/a')}.</p>
</div></body></html>"""


def report_pdf(record: RunRecord, meta: SessionMeta) -> bytes:
    """The report as PDF bytes (the sandbox job)."""
    import weasyprint

    return weasyprint.HTML(string=report_html(record, meta)).write_pdf()
