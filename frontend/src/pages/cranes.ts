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

const TREND_COLOURS = ["#f0a030", "#4fb3ff", "#7ad17a", "#e070c0"];

/** Each crane's utilization (busy share) per period, one line per crane: the trend over the
 * range, and the cranes side by side. Null when there are fewer than two periods. */
function trend(report: Utilization): SVGSVGElement | null {
  const periods = report.periods;
  if (periods.length < 2) return null;
  const width = 800;
  const height = 220;
  const left = 44;
  const bottom = 28;
  const plotW = width - left - 12;
  const plotH = height - bottom - 12;
  const inset = 70; // room for the first and last period's label
  const xAt = (i: number): number => left + inset + (i / (periods.length - 1)) * (plotW - 2 * inset);
  const yAt = (share: number): number => 12 + (1 - share) * plotH;
  const image = svg("svg", { viewBox: `0 0 ${width} ${height}`, class: "trend", role: "img", "aria-label": "utilization per period", "data-testid": "utilization-trend" });
  for (const tick of [0, 0.25, 0.5, 0.75, 1]) {
    image.append(
      svg("line", { class: "grid", x1: left, x2: width - 12, y1: yAt(tick), y2: yAt(tick) }),
      svg("text", { class: "tick", x: left - 6, y: yAt(tick) + 4, "text-anchor": "end" }, `${Math.round(tick * 100)} %`),
    );
  }
  const every = Math.max(1, Math.ceil(periods.length / 8));
  periods.forEach((period, i) => {
    if (i % every === 0) image.append(svg("text", { class: "tick", x: xAt(i), y: height - 8, "text-anchor": "middle" }, period.label));
  });
  report.totals.forEach((total, k) => {
    const colour = TREND_COLOURS[k % TREND_COLOURS.length] ?? "#ccc";
    const points = periods.map((period, i) => {
      const usage = period.cranes.find((row) => row.crane === total.crane);
      return [xAt(i), yAt(usage?.utilization ?? 0), usage] as const;
    });
    image.append(svg("polyline", { class: "trend-line", stroke: colour, points: points.map(([x, y]) => `${x},${y}`).join(" "), "data-crane": total.crane }));
    for (const [x, y, usage] of points) {
      image.append(svg("circle", { cx: x, cy: y, r: 4, fill: colour }, svg("title", {}, `${total.name}: ${percent(usage?.utilization ?? 0)}, ${usage?.operations ?? 0} operations`)));
    }
  });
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
      ...((): HTMLElement[] => {
        const chart = trend(report);
        if (!chart) return [];
        // Colours by class, not a style attribute: the CSP allows no inline styles.
        const legend = h("p", { class: "legend" }, ...report.totals.map((total, k) => h("span", { class: `key trend-key-${k % TREND_COLOURS.length}` }, total.name)));
        return [h("section", { class: "usage" }, h("h2", {}, "Utilization per period"), legend, chart)];
      })(),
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
