// Crane utilization per shift, day or range (operations, holding, moving empty, idle, Error)
// and the comparison between cranes, from GET /api/analytics/utilization.
import { ApiError, api, type Schemas, type Utilization } from "../api/client";
import type { Page } from "../app";
import { h, svg } from "../dom";
import { duration, percent } from "../format";
import { rangePicker } from "./range";

type Usage = Schemas["CraneUsage"];
const PARTS = [
  ["holding_s", "holding"],
  ["moving_empty_s", "moving"],
  ["idle_s", "idle"],
  ["error_s", "error"],
] as const;

function bar(usage: Usage): SVGSVGElement {
  const total = PARTS.reduce((sum, [key]) => sum + usage[key], 0) || 1;
  const image = svg("svg", { viewBox: "0 0 400 18", class: "usage-bar", role: "img", "aria-label": `${usage.name} time split` });
  let at = 0;
  for (const [key, name] of PARTS) {
    const width = (usage[key] / total) * 400;
    image.append(svg("rect", { class: `part-${name}`, x: at, y: 0, width, height: 18 }, svg("title", {}, `${name}: ${duration(usage[key])}`)));
    at += width;
  }
  return image;
}

export const cranesPage: Page = (_context, root) => {
  const by = h(
    "select",
    { "aria-label": "periods" },
    h("option", { value: "shift" }, "per shift"),
    h("option", { value: "day" }, "per day"),
    h("option", { value: "range" }, "whole range"),
  );
  const body = h("div", { "data-testid": "utilization" });
  const problem = h("p", { class: "problem", role: "alert" });
  const picker = rangePicker(() => void load(), 24);
  by.addEventListener("change", () => void load());
  root.append(h("h1", {}, "Crane utilization"), h("div", { class: "toolbar" }, picker.element, h("label", {}, "Periods", by)), problem, body);

  function table(title: string, rows: Usage[]): HTMLElement {
    return h(
      "section",
      { class: "usage" },
      h("h2", {}, title),
      h(
        "table",
        { class: "list" },
        h("thead", {}, h("tr", {}, ...["Crane", "Operations", "Busy", "Holding", "Idle", "Error", "Utilization", "Split"].map((name) => h("th", {}, name)))),
        h(
          "tbody",
          {},
          ...rows.map((usage) =>
            h(
              "tr",
              {},
              h("td", {}, usage.name),
              h("td", {}, usage.operations),
              h("td", {}, duration(usage.busy_s)),
              h("td", {}, duration(usage.holding_s)),
              h("td", {}, duration(usage.idle_s)),
              h("td", {}, duration(usage.error_s)),
              h("td", {}, percent(usage.utilization)),
              h("td", {}, bar(usage)),
            ),
          ),
        ),
      ),
    );
  }

  function draw(report: Utilization): void {
    body.replaceChildren(
      h("p", { class: "legend" }, ...PARTS.map(([, name]) => h("span", { class: `key part-key-${name}` }, name))),
      // Periods are cut on the site's clock: say which, or a night shift looks misplaced.
      h("p", { class: "hint" }, `Days and shifts on the ${report.tz} clock${report.shifts ? `; shifts ${report.shifts.map((shift) => `${shift.name} from ${shift.start}`).join(", ")}` : ""}.`),
      table("Whole range", report.totals),
      ...report.periods.map((period) => table(period.label, period.cranes)),
    );
  }

  async function load(): Promise<void> {
    try {
      problem.textContent = "";
      draw(await api.utilization(picker.since(), picker.until(), by.value));
    } catch (error: unknown) {
      problem.textContent = error instanceof ApiError ? error.message : String(error);
    }
  }
  void load();
  return () => undefined;
};
