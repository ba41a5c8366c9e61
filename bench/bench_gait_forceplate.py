"""Gait events against force plates: leave-one-lab-out figures for docs/gait_analysis.md (issue 14).

Run: ``.venv/bin/python -m bench.bench_gait_forceplate [DATA_DIR]`` (default ``../shared/data/gait-forceplate``).

For each development trial (``manifest.json``: force-plate heel strikes and toe-offs at 20 N, in the CSV's own
``t_s``) the trial is read as an upload would be (:func:`backend.domain.analysis.marker_io.read_trial`) and the
foot-speed detector (:mod:`backend.domain.analysis.gait_foot_speed`) runs *without* its bias model.  Then, per lab
held out, the bias model (the median error per event kind) is fitted on the other labs' plate events and applied to
the held-out lab: the errors printed are those of held-out labs only.  A plate event counts as detected when a
detected event of the same kind and side lies within ``TOL_S``.  Zeni et al. (2008) is printed for comparison, and
each trial's CSV is cropped by 0.3 s at both ends, keeping its t_s, and analysed again (the events must not move).
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from backend.domain.analysis.gait_events import detect_gait_events
from backend.domain.analysis.gait_foot_speed import PLATE_BIAS_S, detect_foot_speed_events
from backend.domain.analysis.marker_io import analyze_trial, read_trial

TOL_S = 0.1
KINDS = ("hs", "to")


def lab_of(name: str) -> str:
    """The capture set-up a trial comes from (its name's prefix; the three s26 trials share one lab)."""
    return "_".join(name.split("_")[:2]) if name.startswith("c3dorg") else name.split("_")[0]


def match(detected: list[float], ref: list[float]) -> list[float | None]:
    """Error (detected - reference) of the nearest detection within TOL_S, None when none is that close."""
    out: list[float | None] = []
    for r in ref:
        d = [x - r for x in detected if abs(x - r) <= TOL_S]
        out.append(min(d, key=abs) if d else None)
    return out


def fva_best_case(trial: Any, kind: str, side: str, ref: list[float]) -> list[float | None]:
    """O'Connor et al. (2007) foot-velocity algorithm, *best case*: the foot centre's (heel-toe midpoint) vertical
    velocity, 10 Hz as ours; heel strike = a local minimum, toe-off = a local maximum, taking for each plate event
    the extremum nearest to it within TOL_S (a real detector must also choose among extrema: this flatters it)."""
    from scipy.signal import find_peaks

    from backend.domain.analysis.gait_events import fill_gaps, find_axes, lowpass

    rate = trial.rate_hz
    clean = {k: lowpass(fill_gaps(trial.t_s, v, int(0.1 * rate)), rate, 10.0) for k, v in trial.markers.items()}
    vertical = find_axes(clean, rate)[0]
    p = "L" if side == "left" else "R"
    vz = np.gradient(0.5 * (clean[f"{p}HEE"] + clean[f"{p}TOE"]) @ vertical, trial.t_s)
    peaks, _ = find_peaks(np.nan_to_num(-vz if kind == "hs" else vz, nan=-1e9))
    return match([float(trial.t_s[i]) for i in peaks], ref)


def raw_errors(data: Path) -> list[dict[str, Any]]:
    rows = []
    zero = {k: 0.0 for k in KINDS}
    for tr in json.loads((data / "manifest.json").read_text()):
        trial = read_trial(data / tr["csv"])
        fs = detect_foot_speed_events(trial.t_s, trial.markers, bias_s=zero).events.as_dict()
        try:
            zn = detect_gait_events(trial.t_s, trial.markers).as_dict()
        except ValueError:
            zn = {k: [] for k in fs}
        for key, ref in tr["reference_events_s"].items():
            kind = key.split("_")[1]
            fva = fva_best_case(trial, kind, key.split("_")[0], ref)
            for r, e, z, f in zip(ref, match(fs[key], ref), match(zn[key], ref), fva):
                rows.append({"trial": tr["name"], "lab": lab_of(tr["name"]), "event": key, "kind": kind,
                             "ref_s": r, "err_s": e, "zeni_err_s": z, "fva_err_s": f})
    return rows


def crop_check(data: Path, crop_s: float = 0.3) -> list[tuple[str, int, float]]:
    """Per trial: a cropped copy of the CSV file (its first and last ``crop_s`` removed, ``t_s`` kept as it is) is
    analysed like an upload; its events more than 0.2 s inside it are compared with the full trial's.  Returns
    (trial, events compared, largest |difference| in s)."""
    out = []
    for tr in json.loads((data / "manifest.json").read_text()):
        lines = (data / tr["csv"]).read_text().splitlines()
        t = np.array([float(x.split(",", 1)[0]) for x in lines[1:]])
        keep = [line for line, ti in zip(lines[1:], t) if t[0] + crop_s <= ti <= t[-1] - crop_s]
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / tr["csv"]
            path.write_text("\n".join([lines[0]] + keep) + "\n")
            crop = analyze_trial(path, "left")
        full = analyze_trial(data / tr["csv"], "left")
        lo, hi = crop["time_base"]["t_first_s"] + 0.2, crop["time_base"]["t_last_s"] - 0.2
        diffs = []
        for k, times in full["events"].items():
            for x in times:
                if lo <= x <= hi:
                    d = [abs(y - x) for y in crop["events"][k]]
                    diffs.append(min(d) if d else np.inf)
        out.append((tr["name"], len(diffs), max(diffs) if diffs else 0.0))
    return out


def refusals(data: Path) -> list[str]:
    """Trials that ``analyze_trial`` refuses (with either paretic side)."""
    out = []
    for tr in json.loads((data / "manifest.json").read_text()):
        for side in ("left", "right"):
            try:
                analyze_trial(data / tr["csv"], side)  # type: ignore[arg-type]
            except ValueError as exc:
                out.append(f"{tr['name']} ({side}): {exc}")
    return out


def main(argv: list[str]) -> int:
    data = Path(argv[1]) if len(argv) > 1 else Path("../shared/data/gait-forceplate")
    rows = raw_errors(data)
    labs = sorted({r["lab"] for r in rows})
    held: dict[str, list[float]] = {k: [] for k in KINDS}
    missed = {k: 0 for k in KINDS}
    print(f"{'held-out lab':22s} {'bias hs':>8s} {'bias to':>8s}  errors of the held-out lab (ms)")
    for lab in labs:
        bias = {}
        for k in KINDS:
            train = [r["err_s"] for r in rows if r["lab"] != lab and r["kind"] == k and r["err_s"] is not None]
            bias[k] = -float(np.median(train))
        errs = []
        for r in rows:
            if r["lab"] != lab:
                continue
            if r["err_s"] is None:
                missed[r["kind"]] += 1
                errs.append(f"{r['event']} missed")
                continue
            e = r["err_s"] + bias[r["kind"]]
            held[r["kind"]].append(e)
            errs.append(f"{r['event']} {e * 1000:+.0f}")
        print(f"{lab:22s} {bias['hs'] * 1000:+8.1f} {bias['to'] * 1000:+8.1f}  {', '.join(errs)}")
    print()
    total = {k: sum(1 for r in rows if r["kind"] == k) for k in KINDS}
    for k in KINDS:
        e = np.array(held[k]) * 1000
        z = np.array([r["zeni_err_s"] for r in rows if r["kind"] == k and r["zeni_err_s"] is not None]) * 1000
        print(f"{k.upper()} leave-one-lab-out: n={len(e)}/{total[k]} detected, mean {e.mean():+.1f} ms, "
              f"MAE {np.abs(e).mean():.1f} ms, worst {np.abs(e).max():.1f} ms   "
              f"(Zeni 2008: mean {z.mean():+.1f}, MAE {np.abs(z).mean():.1f}, worst {np.abs(z).max():.1f} ms)")
    for k in KINDS:
        f = [r["fva_err_s"] for r in rows if r["kind"] == k]
        e = np.array([x for x in f if x is not None]) * 1000
        print(f"{k.upper()} O'Connor 2007 foot velocity, best case: {len(e)}/{len(f)} within {TOL_S * 1000:.0f} ms, "
              f"mean {e.mean():+.1f} ms, MAE {np.abs(e).mean():.1f} ms, worst {np.abs(e).max():.1f} ms")
    for k in KINDS:
        e = np.array([r["err_s"] for r in rows if r["kind"] == k and r["err_s"] is not None]) * 1000
        print(f"{k.upper()} without the bias model: mean {e.mean():+.1f} ms, MAE {np.abs(e).mean():.1f} ms, "
              f"worst {np.abs(e).max():.1f} ms")
    det = sum(len(held[k]) for k in KINDS)
    print(f"detected: {det}/{sum(total.values())} plate events ({100.0 * det / sum(total.values()):.0f} %)")
    fitted = {k: float(np.median([r["err_s"] for r in rows if r["kind"] == k and r["err_s"] is not None]))
              for k in KINDS}
    print(f"bias model fitted on all labs (minus the median raw error, s): hs {-fitted['hs']:+.4f}, "
          f"to {-fitted['to']:+.4f}  (shipped PLATE_BIAS_S: {PLATE_BIAS_S})")
    print()
    for name, n, worst in crop_check(data):
        print(f"cropped copy of {name}: {n} events compared, largest shift {worst * 1000:.2f} ms")
    bad = []
    for tr in json.loads((data / "manifest.json").read_text()):
        ev = analyze_trial(data / tr["csv"], "left")["events"]
        for side in ("left", "right"):
            marks = [(t, "H") for t in ev[f"{side}_hs"]] + [(t, "T") for t in ev[f"{side}_to"]]
            seq = "".join(k for _, k in sorted(marks))
            if any(a == b for a, b in zip(seq, seq[1:])):
                bad.append(f"{tr['name']} {side}: {seq}")
    n_all = sum(len(v) for tr in json.loads((data / "manifest.json").read_text())
                for v in analyze_trial(data / tr["csv"], "left")["events"].values())
    print(f"all detected events (with or without a plate): {n_all}; sides where heel strikes and toe-offs do not "
          f"alternate (a missed or an extra event): {len(bad)}" + "".join(f"\n  {x}" for x in bad))
    ref = refusals(data)
    print(f"refused analyses: {len(ref)}" + "".join(f"\n  {x}" for x in ref))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
