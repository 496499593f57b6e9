// Cranes in Error (issue 7, item 5): what led there, the ranked recovery suggestions, the two
// recoveries by hand with a required reason, and the audit trail of past corrections. A
// command refused with 409 is explained with what changed, never swallowed.
import {
  ApiError,
  api,
  atLeast,
  type CommandConflict,
  type LoggedFact,
  type RecoverBody,
  type StateView,
  type Suggestions,
} from "../api/client";
import type { Context, Page } from "../app";
import { h } from "../dom";
import { dateTime, metres, percent } from "../format";
import { Floorplan } from "../floorplan";
import { LiveFeed } from "../live";

export const errorsPage: Page = (context: Context, root: HTMLElement) => {
  const mayRecover = atLeast(context.me.role, "operator");
  const queue = h("div", { class: "error-queue", "data-testid": "error-queue" });
  const notice = h("div", { class: "notice hidden", role: "status", "data-testid": "notice" });
  root.append(
    h("h1", {}, "Cranes in Error"),
    ...(mayRecover
      ? []
      : [h("p", { class: "hint" }, `Signed in as a ${context.me.role}: operators resolve errors.`)]),
    notice,
    queue,
  );
  let feed: LiveFeed | null = null;
  let stopped = false;
  let refreshing = false;
  let again = false;

  function describeFact(logged: Pick<LoggedFact, "fact" | "derived">): string {
    const fact = logged.fact;
    const parts = [String(fact["type"])];
    for (const key of ["activity", "workpiece", "to", "reason", "by"]) {
      const value = fact[key];
      if (typeof value === "string" && value) parts.push(`${key} ${value}`);
    }
    const derived = (logged.derived ?? []).map((event) => String(event["type"])).join(", ");
    return `${dateTime(String(fact["time"]))} · ${parts.join(" · ")}${derived ? ` → ${derived}` : ""}`;
  }

  function explainConflict(conflict: CommandConflict): HTMLElement {
    return h(
      "div",
      { class: "conflict", role: "alert", "data-testid": "conflict" },
      h(
        "strong",
        {},
        conflict.conflict === "stale"
          ? "Someone changed this crane first: nothing was recorded."
          : "The crane's state does not allow this: nothing was recorded.",
      ),
      h("p", {}, conflict.detail),
      conflict.changes && conflict.changes.length
        ? h(
            "ul",
            {},
            ...conflict.changes.map((change) =>
              h("li", {}, describeFact(change)),
            ),
          )
        : null,
      h("p", {}, "The list below shows the state now: decide again."),
    );
  }

  async function submit(body: RecoverBody, card: HTMLElement): Promise<void> {
    try {
      const recorded = await api.recover(body);
      const derived = recorded.derived.map((event) => String(event["type"])).join(", ");
      notice.replaceChildren(`${body.crane}: ${derived || "recovered"} recorded at position ${recorded.position}.`);
      notice.className = "notice ok";
    } catch (error: unknown) {
      const conflict = error instanceof ApiError ? error.conflict : null;
      if (conflict) {
        notice.replaceChildren(explainConflict(conflict));
        notice.className = "notice warn";
      } else {
        card.append(h("p", { class: "problem", role: "alert" }, error instanceof Error ? error.message : String(error)));
        return;
      }
    }
    await refresh();
  }

  function manualForm(crane: string, state: StateView): HTMLElement {
    const to = h(
      "select",
      { name: "to", "aria-label": "recover to" },
      h("option", { value: "idle" }, "RecoverIdle: the crane holds nothing"),
      h("option", { value: "holding" }, "RecoverHolding: the crane holds a workpiece"),
    );
    const placed = Object.entries(state.workpieces).filter(([, piece]) => piece.state === "Placed");
    const workpiece = h(
      "select",
      { name: "workpiece", "aria-label": "workpiece" },
      ...placed.map(([id, piece]) => h("option", { value: id }, `${id} (${piece.region ?? "floor"})`)),
    );
    const x = h("input", { name: "x", type: "number", step: "any", placeholder: "x mm (optional)" });
    const y = h("input", { name: "y", type: "number", step: "any", placeholder: "y mm (optional)" });
    // The put-down place is picked on the map (or typed): where the operator saw it lying.
    const picker = new Floorplan(
      context.site,
      () => undefined,
      (px, py) => {
        x.value = String(px);
        y.value = String(py);
        picker.showPick([px, py]);
      },
    );
    picker.element.classList.add("picker");
    picker.element.dataset["testid"] = `put-down-map-${crane}`;
    picker.render({ cranes: state.cranes, workpieces: state.workpieces }, new Date(), null);
    for (const input of [x, y]) {
      input.addEventListener("change", () => {
        picker.showPick(x.value !== "" && y.value !== "" ? [Number(x.value), Number(y.value)] : null);
      });
    }
    const reason = h("textarea", { name: "reason", required: true, placeholder: "Why (required, recorded with the correction)" });
    const form = h(
      "form",
      { class: "manual", "data-testid": `manual-${crane}` },
      h("h3", {}, "Recover by hand"),
      h("label", {}, "To", to),
      h("label", { class: "holding-only" }, "Workpiece", workpiece),
      h("label", { class: "idle-only" }, "Put-down place (click the map, or type it)", x, y),
      h("div", { class: "idle-only picker-frame" }, picker.element),
      h("label", {}, "Reason", reason),
      h("button", { type: "submit" }, "Record recovery"),
    );
    const toggle = (): void => {
      form.classList.toggle("to-holding", to.value === "holding");
    };
    to.addEventListener("change", toggle);
    toggle();
    form.addEventListener("submit", (event) => {
      event.preventDefault();
      const why = reason.value.trim();
      if (!why) return;
      let body: RecoverBody;
      if (to.value === "holding") {
        body = { crane, to: "holding", workpiece: workpiece.value, reason: why, based_on: state.position };
      } else {
        const put = x.value !== "" && y.value !== "" ? { x: Number(x.value), y: Number(y.value) } : {};
        body = { crane, to: "idle", reason: why, based_on: state.position, ...put };
      }
      void submit(body, form);
    });
    return form;
  }

  async function card(crane: string, state: StateView): Promise<HTMLElement> {
    const spec = context.site.cranes.find((candidate) => candidate.id === crane);
    const view = state.cranes[crane];
    const [suggestions, recent, corrections] = await Promise.all([
      api.suggestions(crane),
      api.events({ crane, since: view?.since ? new Date(Date.parse(view.since) - 30 * 60_000).toISOString() : null, limit: 200 }),
      api.events({ crane, type: "CraneRecovered", limit: 200 }),
    ]);
    const element = h(
      "article",
      { class: "error-card", "data-error-crane": crane },
      h(
        "header",
        {},
        h("h2", {}, spec?.name ?? crane),
        h("span", { class: "pill pill-error" }, "Error"),
        h("span", { class: "since" }, `since ${dateTime(view?.since)}`),
      ),
      h("p", { class: "why" }, suggestions.error ?? "No reason recorded."),
      h("p", {}, `Holds ${view?.workpiece ?? "nothing"} · last valid position x ${metres(view?.x)}, y ${metres(view?.y)}, height ${metres(view?.z)}`),
      h("h3", {}, "What led there"),
      h("ol", { class: "facts" }, ...(await Promise.all(recent.events.slice(-8).map(async (logged) => h("li", {}, describeFact(logged), await keyframes(logged)))))),
      h("h3", {}, "Suggested corrections"),
      suggestionList(suggestions),
      mayRecover ? manualForm(crane, state) : null,
      h("h3", {}, "Past corrections of this crane"),
      corrections.events.length
        ? h("ol", { class: "facts audit" }, ...corrections.events.slice(-10).map((logged) => h("li", {}, describeFact(logged))))
        : h("p", { class: "hint" }, "None yet."),
    );
    return element;
  }

  // What perception saw when it recognised a primitive: per camera the crop the classifier
  // saw, linked to that camera's whole frame. Facts an operator recorded have none.
  async function keyframes(logged: LoggedFact): Promise<HTMLElement | null> {
    if (logged.fact["type"] !== "ActivityObserved") return null;
    const evidence = await api.evidence(logged.event_id);
    if (evidence.keyframes.length === 0) return null;
    const frames = new Map(evidence.keyframes.filter((k) => k.kind === "frame").map((k) => [k.camera, k.url]));
    return h(
      "div",
      { class: "keyframes", "data-event": logged.event_id },
      ...evidence.keyframes
        .filter((k) => k.kind === "crop")
        .map((crop) =>
          h(
            "a",
            { href: frames.get(crop.camera) ?? crop.url, target: "_blank", rel: "noopener", title: `${crop.camera} at ${dateTime(crop.time)}: open the whole frame` },
            h("img", { src: crop.url, alt: `what ${crop.camera} saw`, width: 96, height: 96 }),
            h("span", {}, crop.camera),
          ),
        ),
    );
  }

  function suggestionList(suggestions: Suggestions): HTMLElement {
    if (suggestions.suggestions.length === 0) return h("p", { class: "hint" }, "No suggestion: recover by hand.");
    return h(
      "ol",
      { class: "suggestions" },
      ...suggestions.suggestions.map((suggestion) => {
        const apply = mayRecover
          ? h("button", { type: "button", class: "apply", "data-testid": `apply-${suggestions.crane}-${suggestion.rank}` }, "Apply")
          : null;
        const item = h(
          "li",
          { "data-rank": suggestion.rank },
          h("div", { class: "suggestion-head" }, h("strong", {}, suggestion.summary), h("span", { class: "score" }, percent(suggestion.score)), apply),
          h("ul", { class: "evidence" }, ...suggestion.evidence.map((line) => h("li", {}, line))),
        );
        apply?.addEventListener("click", () => {
          apply.disabled = true;
          void submit(suggestion.recover, item);
        });
        return item;
      }),
    );
  }

  async function refresh(): Promise<void> {
    if (refreshing) {
      again = true;
      return;
    }
    refreshing = true;
    try {
      const state = await api.state();
      const failing = Object.entries(state.cranes).filter(([, crane]) => crane.state === "Error").map(([id]) => id);
      const cards = await Promise.all(failing.map((crane) => card(crane, state)));
      if (stopped) return;
      queue.replaceChildren(...cards);
      if (cards.length === 0) queue.append(h("p", { class: "all-clear", "data-testid": "all-clear" }, "No crane is in Error."));
      if (feed === null) {
        feed = new LiveFeed(state.position, {
          state: (message) => {
            if (Object.keys(message.cranes).length) void refresh();
          },
          telemetry: () => undefined,
          connection: () => undefined,
        });
      }
    } finally {
      refreshing = false;
      if (again) {
        again = false;
        void refresh();
      }
    }
  }

  void refresh();
  return () => {
    stopped = true;
    feed?.close();
  };
};
