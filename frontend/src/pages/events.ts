// The event log with filters (GET /api/events): recorded facts in log order, each with the
// events it derives; "More" follows the cursor.
import { ApiError, api, type LoggedFact } from "../api/client";
import type { Context, Page } from "../app";
import { h } from "../dom";
import { dateTime } from "../format";

const TYPES = ["", "ActivityObserved", "WorkpieceRegistered", "WorkpieceDispatched", "CraneFailed", "CraneRecovered", "Grasp", "Release", "Fail", "RecoverIdle", "RecoverHolding", "Incoming", "Outgoing"];

export const eventsPage: Page = (context: Context, root) => {
  const type = h("select", { "aria-label": "type" }, ...TYPES.map((name) => h("option", { value: name }, name || "any type")));
  const crane = h("select", { "aria-label": "crane" }, h("option", { value: "" }, "any crane"), ...context.site.cranes.map((c) => h("option", { value: c.id }, c.name)));
  const workpiece = h("input", { placeholder: "workpiece", "aria-label": "workpiece", size: 10 });
  const rows = h("tbody", {});
  const more = h("button", { type: "button" }, "More");
  const problem = h("p", { class: "problem", role: "alert" });
  let cursor: string | null = null;

  function row(logged: LoggedFact): HTMLElement {
    const fact = logged.fact;
    const text = (key: string): string => (typeof fact[key] === "string" || typeof fact[key] === "number" ? String(fact[key]) : "");
    return h(
      "tr",
      {},
      h("td", {}, logged.position),
      h("td", {}, dateTime(text("time"))),
      h("td", {}, text("type")),
      h("td", {}, text("crane")),
      h("td", {}, text("workpiece")),
      h("td", {}, text("activity") || text("to") || text("reason")),
      h("td", {}, (logged.derived ?? []).map((event) => String(event["type"])).join(", ")),
      h("td", {}, text("by")),
    );
  }

  async function load(reset: boolean): Promise<void> {
    try {
      problem.textContent = "";
      if (reset) {
        cursor = null;
        rows.replaceChildren();
      }
      const page = await api.events({ type: type.value, crane: crane.value, workpiece: workpiece.value.trim(), cursor, limit: 100 });
      rows.append(...page.events.map(row));
      cursor = page.next ?? null;
      more.disabled = cursor === null;
    } catch (error: unknown) {
      problem.textContent = error instanceof ApiError ? error.message : String(error);
    }
  }
  for (const input of [type, crane, workpiece]) input.addEventListener("change", () => void load(true));
  more.addEventListener("click", () => void load(false));
  root.append(
    h("h1", {}, "Event log"),
    h("div", { class: "toolbar" }, type, crane, workpiece),
    problem,
    h(
      "table",
      { class: "list events", "data-testid": "events" },
      h("thead", {}, h("tr", {}, ...["#", "Time", "Fact", "Crane", "Workpiece", "What", "Derived", "By"].map((name) => h("th", {}, name)))),
      rows,
    ),
    more,
  );
  void load(true);
  return () => undefined;
};
