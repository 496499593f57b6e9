// Reports for managers (issue 7, item 7): choose a range, download CSV, XLSX or PDF
// (GET /api/exports/{utilization,residences}.{csv,xlsx,pdf}; the session cookie authorises).
import { query } from "../api/client";
import type { Page } from "../app";
import { h } from "../dom";
import { localInput } from "../format";
import { chosenUntil, untilInput } from "./range";

const REPORTS = [
  { id: "utilization", title: "Crane utilization", about: "Operations, time holding, moving, idle and in Error per crane and period." },
  { id: "residences", title: "Workpiece residences", about: "Where each workpiece rested and for how long (the Gantt), with transits." },
] as const;
const FORMATS = ["csv", "xlsx", "pdf"] as const;

export const reportsPage: Page = (_context, root) => {
  const until = new Date();
  const since = new Date(until.getTime() - 24 * 3_600_000);
  const from = h("input", { type: "datetime-local", value: localInput(since), "aria-label": "from", "data-testid": "from" });
  const to = untilInput(until, { "data-testid": "to" });
  const by = h(
    "select",
    { "aria-label": "periods", "data-testid": "by" },
    h("option", { value: "shift" }, "per shift"),
    h("option", { value: "day" }, "per day"),
    h("option", { value: "range" }, "whole range"),
  );
  const cards = h("div", { class: "report-cards" });
  const presets = h(
    "div",
    { class: "presets" },
    ...[
      ["Last 8 h", 8],
      ["Last 24 h", 24],
      ["Last 7 days", 24 * 7],
    ].map(([label, hours]) => {
      const button = h("button", { type: "button", class: "quiet" }, String(label));
      button.addEventListener("click", () => {
        const end = new Date();
        to.value = localInput(end);
        from.value = localInput(new Date(end.getTime() - Number(hours) * 3_600_000));
        draw();
      });
      return button;
    }),
  );

  function draw(): void {
    const range = {
      since: from.value ? new Date(from.value).toISOString() : null,
      until: chosenUntil(to),
    };
    cards.replaceChildren(
      ...REPORTS.map((report) =>
        h(
          "article",
          { class: "report-card" },
          h("h2", {}, report.title),
          h("p", {}, report.about),
          h(
            "div",
            { class: "downloads" },
            ...FORMATS.map((format) =>
              h(
                "a",
                {
                  class: "button",
                  href: `/api/exports/${report.id}.${format}${query(report.id === "utilization" ? { ...range, by: by.value } : range)}`,
                  download: "",
                  "data-testid": `download-${report.id}-${format}`,
                },
                format.toUpperCase(),
              ),
            ),
          ),
        ),
      ),
    );
  }
  for (const input of [from, to, by]) input.addEventListener("change", draw);
  draw();
  root.append(
    h("h1", {}, "Reports"),
    h("div", { class: "range" }, h("label", {}, "From", from), h("label", {}, "To", to), h("label", {}, "Utilization", by), presets),
    cards,
  );
  return () => undefined;
};
