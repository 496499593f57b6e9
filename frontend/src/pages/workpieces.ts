// Residence Gantt per workpiece and region (the paper's Fig. 12) over a chosen range, from
// GET /api/analytics/residences.
import { ApiError, api, type Residences } from "../api/client";
import type { Page } from "../app";
import { h, svg } from "../dom";
import { clock, duration } from "../format";
import { rangePicker } from "./range";

const ROW = 28;
const LABEL = 90;
const WIDTH = 1200;

export const workpiecesPage: Page = (_context, root) => {
  const chart = h("div", { class: "gantt", "data-testid": "gantt" });
  const problem = h("p", { class: "problem", role: "alert" });
  const picker = rangePicker(() => void load());
  root.append(h("h1", {}, "Workpiece residences"), picker.element, problem, chart);

  function draw(report: Residences): void {
    const since = Date.parse(report.since);
    const until = Date.parse(report.until);
    const span = Math.max(1, until - since);
    const x = (iso: string): number => LABEL + ((Date.parse(iso) - since) / span) * (WIDTH - LABEL);
    const kinds = new Map(report.regions.map((region) => [region.name, region.kind]));
    const rows = report.workpieces;
    const height = ROW * rows.length + 40;
    const image = svg("svg", { viewBox: `0 0 ${WIDTH} ${height}`, class: "gantt-chart", role: "img", "aria-label": "residence Gantt" });
    for (let tick = 0; tick <= 6; tick++) {
      const moment = new Date(since + (span * tick) / 6).toISOString();
      const at = x(moment);
      image.append(
        svg("line", { class: "grid", x1: at, x2: at, y1: 0, y2: height - 20 }),
        svg(
          "text",
          { class: "axis", x: at, y: height - 6, "text-anchor": tick === 6 ? "end" : tick === 0 ? "start" : "middle" },
          clock(moment),
        ),
      );
    }
    rows.forEach((workpiece, index) => {
      image.append(svg("text", { class: "row-label", x: 4, y: index * ROW + 19 }, workpiece));
    });
    for (const residence of report.residences) {
      const index = rows.indexOf(residence.workpiece);
      if (index < 0) continue;
      const start = x(residence.start < report.since ? report.since : residence.start);
      const end = x(residence.end ?? report.until);
      const kind = residence.region ? (kinds.get(residence.region) ?? "yard") : "floor";
      image.append(
        svg(
          "rect",
          { class: `bar bar-${kind}`, x: start, y: index * ROW + 5, width: Math.max(2, end - start), height: ROW - 10 },
          svg("title", {}, `${residence.workpiece} in ${residence.region ?? "floor"}: ${duration(residence.duration_s)}`),
        ),
      );
    }
    const legend = h(
      "p",
      { class: "legend" },
      ...["furnace", "forging", "yard", "exit"].map((kind) => h("span", { class: `key key-${kind}` }, kind)),
    );
    chart.replaceChildren(
      legend,
      rows.length ? image : h("p", { class: "hint" }, "No residence in this range."),
    );
  }

  async function load(): Promise<void> {
    try {
      problem.textContent = "";
      draw(await api.residences(picker.since(), picker.until()));
    } catch (error: unknown) {
      problem.textContent = error instanceof ApiError ? error.message : String(error);
    }
  }
  void load();
  return () => undefined;
};
