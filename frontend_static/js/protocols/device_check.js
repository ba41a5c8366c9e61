// device_check (backend/domain/protocols/device_check.py): the verdict, the streams and a row per channel with its
// achieved rate, dropouts, noise and offset against the channel's specification.

import { fmtNum, h } from "../dom.js";
import { registerProtocol } from "./registry.js";

function spec(value, max, unit, digits = 3) {
  const v = value === null || value === undefined ? "–" : fmtNum(value, digits);
  return max === null || max === undefined ? `${v}` : `${v} (≤ ${fmtNum(max, digits)} ${unit})`;
}

registerProtocol("device_check", {
  basicParams: ["tare_s", "duration_s", "patient_attached"],

  results(host, r) {
    if (!r.channels) return false;
    const nFail = r.channels.filter((c) => !c.pass).length;
    host.append(
      h("div", { class: "row" },
        h("span", { class: `badge verdict ${r.pass ? "pass" : "fail"}`, id: "verdict" }, r.pass ? "PASS" : "FAIL"),
        h("span", {}, `${r.station} station · ${fmtNum(r.duration_s, 1)} s of streaming · `
          + `${r.channels.length - nFail} of ${r.channels.length} channels within specification`),
        r.partial ? h("span", { class: "badge fail" }, "partial: the session did not complete") : null),
      r.mode === "patient_attached" ? h("p", { class: "hint", id: "check-mode" }, "Checked with a patient attached: "
        + "noise from the sample-to-sample (third) differences, offsets not judged (they are the person's posture and "
        + "load), every channel within its range and changing.") : null,
      h("h3", {}, "Streams"),
      h("div", { class: "table-wrap" }, h("table", { class: "data", id: "streams-table" },
        h("thead", {}, h("tr", {}, ["Stream", "Nominal rate (Hz)", "Achieved rate (Hz)", "Expected", "Received",
          "Dropouts", "Rate"].map((t, i) => h("th", { scope: "col", class: i && i < 6 ? "num" : "" }, t)))),
        h("tbody", {}, r.streams.map((s) => h("tr", {},
          h("td", {}, s.stream), h("td", { class: "num" }, fmtNum(s.nominal_rate_hz, 1)),
          h("td", { class: "num" }, fmtNum(s.achieved_rate_hz, 2)), h("td", { class: "num" }, s.expected_samples),
          h("td", { class: "num" }, s.received_samples), h("td", { class: "num" }, s.dropouts),
          h("td", {}, h("span", { class: `badge ${s.rate_ok ? "pass" : "fail"}` }, s.rate_ok ? "ok" : "off"))))))),
      h("h3", {}, "Channels"),
      h("div", { class: "table-wrap" }, h("table", { class: "data", id: "channels-table" },
        h("thead", {}, h("tr", {}, ["Channel", "Unit", "Samples", "Gaps", "Dropout (%)", "Noise SD (spec)",
          "Offset (spec)", "Tare offset", "Result"].map((t, i) => h("th", { scope: "col", class: i >= 2 && i <= 7 ? "num" : "" }, t)))),
        h("tbody", {}, r.channels.map((c) => h("tr", { dataset: { channel: `${c.stream}.${c.channel}` } },
          h("td", {}, `${c.stream}.${c.channel}`), h("td", {}, c.unit),
          h("td", { class: "num" }, c.samples), h("td", { class: "num" }, c.gaps),
          h("td", { class: "num" }, fmtNum(100 * c.dropout_fraction, 2)),
          h("td", { class: "num" }, spec(c.noise_sd, c.noise_sd_max, c.unit)),
          h("td", { class: "num" }, spec(c.offset, c.offset_max, c.unit)),
          h("td", { class: "num" }, c.tare_offset === null ? "–" : fmtNum(c.tare_offset, 3)),
          h("td", {}, h("span", { class: `badge ${c.pass ? "pass" : "fail"}` }, c.pass ? "pass" : "fail"),
            c.reasons.length ? h("div", { class: "hint" }, c.reasons.join("; ")) : null))))))
    );
    return true;
  },
  trend(r) {
    if (!r.channels) return [];
    return [{ metric: "pass_fraction", label: "channels within spec", unit: "%",
      value: (100 * r.channels.filter((c) => c.pass).length) / r.channels.length }];
  },
  defaultChannels(channels) {
    const tared = channels.filter((c) => c.stream === "tared");
    return (tared.length ? tared : channels.filter((c) => c.unit === "lb")).map((c) => `${c.stream}.${c.name}`);
  },
});
