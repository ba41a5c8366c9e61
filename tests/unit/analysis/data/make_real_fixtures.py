"""Provenance of the real-gait fixtures: how ``*_markers.csv`` / ``*_events.json`` were made.

Source: the example trials bundled in the PyPI package ``gaitkit`` 1.5.0 (MIT; ``src/gaitkit/data/example_*.json``),
which are excerpts of open datasets (see README.md here for licences and attribution).  Run once by hand:

    python make_real_fixtures.py /path/to/gaitkit/data

It keeps only the markers the event detection needs, renamed to Helen Hayes style, in the marker-CSV format of
``backend.domain.analysis.marker_io`` (``t_s`` then ``<MARKER>_x/_y/_z`` in mm), and the reference events.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

TRIALS = {
    # name in gaitkit -> (fixture name, hip landmark renamed to)
    "parkinson": ("gaitkit_parkinson", "HJC"),  # Visual3D hip joint centres (V_L.Hip_JC)
}
LANDMARKS = {"heel": "HEE", "toe": "TOE"}


def main(src: Path, dst: Path) -> None:
    for name, (fixture, hip) in TRIALS.items():
        d = json.loads((src / f"example_{name}.json").read_text())
        fps = float(d["fps"])
        names = {"heel": "HEE", "toe": "TOE", "hip": hip}
        cols = ["t_s"] + [f"{s[0].upper()}{m}_{a}" for s in ("left", "right") for m in names.values() for a in "xyz"]
        with open(dst / f"{fixture}_markers.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            for fr in d["angle_frames"]:
                row = [f"{fr['frame_index'] / fps:.6f}"]
                for s in ("left", "right"):
                    for lm in names:
                        p = fr["landmark_positions"].get(f"{s}_{lm}")
                        row += [f"{v:.3f}" for v in p] if p else ["", "", ""]
                w.writerow(row)
        gt = d["ground_truth"]
        events = {
            "source": d["source"],
            "doi": d["doi"],
            "description": d["description"],
            "rate_hz": fps,
            "event_source_in_gaitkit": gt.get("event_source"),
            "frames": {
                "left_hs": gt["hs_frames"]["left"],
                "right_hs": gt["hs_frames"]["right"],
                "left_to": gt["to_frames"]["left"],
                "right_to": gt["to_frames"]["right"],
            },
        }
        (dst / f"{fixture}_events.json").write_text(json.dumps(events, indent=1) + "\n")


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(__file__).parent)
