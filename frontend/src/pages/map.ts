// The live floorplan map and time travel (issue 7, items 1 and 2).
//
// LIVE: the state of GET /api/state, kept current by the live stream (a `state` event per fact,
// `telemetry` per crane and second); a lost connection shows a banner until the stream is back.
// REPLAY: the state at a past instant (GET /api/state?at=), chosen on the timeline under the
// map, stepped event by event or played back at a chosen speed.
import {
  ApiError,
  api,
  atLeast,
  type CraneView,
  type StateView,
  type WorkpieceHistory,
  type WorkpieceView,
} from "../api/client";
import type { Context, Page } from "../app";
import { h } from "../dom";
import { Floorplan, type MapModel, type Selection } from "../floorplan";
import { clock, dateTime, duration, metres } from "../format";
import { LiveFeed, type Connection, type StateMessage, type TelemetryMessage } from "../live";

const EVENT_PAGES = 20;
const SPEEDS = [10, 60, 300, 1800];

export const mapPage: Page = (context: Context, root: HTMLElement, params: URLSearchParams) => {
  let mode: "live" | "replay" = params.get("mode") === "replay" ? "replay" : "live";
  let model: MapModel = { cranes: {}, workpieces: {} };
  let at: Date = new Date();
  let selection: Selection = null;
  let feed: LiveFeed | null = null;
  let playing: number | null = null;
  let scheduled = false;
  let stopped = false;
  let eventTimes: number[] = [];
  let firstMs = Date.now() - 3_600_000;
  let request = 0;

  const banner = h("div", { class: "banner hidden", role: "status", "data-testid": "connection" });
  const modeMark = h("span", { class: "mode live", "data-testid": "mode" }, "LIVE");
  const instant = h("span", { class: "instant", "data-testid": "instant" }, "");
  const slider = h("input", {
    type: "range",
    min: 0,
    max: 1000,
    step: 1,
    value: 1000,
    "aria-label": "instant",
    "data-testid": "timeline",
  });
  const speed = h(
    "select",
    { "aria-label": "playback speed", "data-testid": "speed" },
    ...SPEEDS.map((factor) => h("option", { value: factor }, `${factor}×`)),
  );
  const mayCommand = atLeast(context.me.role, "operator");
  let registering = false;
  let seenPosition = 0; // the log position the map shows: what a command is based on
  const registerButton = h("button", { type: "button", "data-testid": "register-mode", title: "Then click the workpiece's place on the map" }, "+ Register workpiece");
  const playButton = h("button", { type: "button", "data-testid": "play" }, "▶ Play");
  const liveButton = h("button", { type: "button", class: "go-live", "data-testid": "go-live" }, "Back to LIVE");
  const prevButton = h("button", { type: "button", "data-testid": "step-back" }, "◀ Event");
  const nextButton = h("button", { type: "button", "data-testid": "step-forward" }, "Event ▶");
  const atInput = h("input", { type: "datetime-local", step: 1, "aria-label": "go to instant", "data-testid": "at" });
  const timeline = h(
    "div",
    { class: "timeline" },
    modeMark,
    instant,
    slider,
    h("div", { class: "timeline-buttons" }, prevButton, nextButton, atInput, playButton, speed, liveButton, ...(mayCommand ? [registerButton] : [])),
  );
  const details = h("section", { class: "details", "data-testid": "details" });
  const craneList = h("tbody", {});
  const pieceList = h("tbody", {});
  const problem = h("p", { class: "problem", role: "alert" });

  const floorplan = new Floorplan(
    context.site,
    (picked) => {
      selection = picked;
      void showDetails();
      schedule();
    },
    (x, y, region) => {
      if (registering) {
        registerForm(x, y, region);
        return;
      }
      selection = null;
      void showDetails();
      schedule();
    },
  );
  root.append(
    banner,
    h(
      "div",
      { class: "map-layout" },
      h("div", { class: "map-column" }, h("div", { class: "map-frame" }, floorplan.element), timeline, problem),
      h(
        "aside",
        { class: "side" },
        details,
        h("h2", {}, "Cranes"),
        h(
          "table",
          { class: "list", "data-testid": "crane-list" },
          h("thead", {}, h("tr", {}, h("th", {}, "Crane"), h("th", {}, "State"), h("th", {}, "Height"), h("th", {}, "Holds"))),
          craneList,
        ),
        h("h2", {}, "Workpieces"),
        h(
          "table",
          { class: "list", "data-testid": "workpiece-list" },
          h("thead", {}, h("tr", {}, h("th", {}, "Id"), h("th", {}, "State"), h("th", {}, "Where"), h("th", {}, "Resting"))),
          pieceList,
        ),
      ),
    ),
  );

  // -- drawing ----------------------------------------------------------------------------

  function schedule(): void {
    if (scheduled || stopped) return;
    scheduled = true;
    window.requestAnimationFrame(() => {
      scheduled = false;
      draw();
    });
  }

  function now(): Date {
    return mode === "live" ? new Date() : at;
  }

  function draw(): void {
    floorplan.render(model, now(), selection);
    const names = new Map(context.site.cranes.map((crane) => [crane.id, crane.name]));
    craneList.replaceChildren(
      ...Object.entries(model.cranes).map(([id, crane]) =>
        h(
          "tr",
          { class: `state-${crane.state.toLowerCase()}`, "data-crane-row": id },
          h("td", {}, names.get(id) ?? id),
          h("td", {}, h("span", { class: `pill pill-${crane.state.toLowerCase()}` }, crane.state)),
          h("td", {}, metres(crane.z)),
          h("td", {}, crane.workpiece ?? "–"),
        ),
      ),
    );
    const pieces = Object.entries(model.workpieces).filter(([, piece]) => piece.state !== "Terminated");
    pieceList.replaceChildren(
      ...pieces.map(([id, piece]) =>
        h(
          "tr",
          { "data-workpiece-row": id },
          h("td", {}, id),
          h("td", {}, h("span", { class: `pill pill-${piece.state.toLowerCase()}` }, piece.state)),
          h("td", {}, piece.state === "Carried" ? (piece.crane ?? "–") : (piece.region ?? "floor")),
          h("td", {}, resting(piece)),
        ),
      ),
    );
    if (pieces.length === 0) {
      pieceList.append(h("tr", {}, h("td", { colspan: 4, class: "empty" }, "No workpiece in the shop")));
    }
    const position = mode === "live" ? clock(new Date().toISOString()) : dateTime(at.toISOString());
    instant.textContent = position;
    modeMark.textContent = mode === "live" ? "LIVE" : `REPLAY ${dateTime(at.toISOString())}`;
    modeMark.className = `mode ${mode}`;
    root.classList.toggle("replaying", mode === "replay");
    liveButton.disabled = mode === "live";
    const span = Math.max(1, Date.now() - firstMs);
    if (document.activeElement !== slider) {
      slider.value = String(Math.round(((now().getTime() - firstMs) / span) * 1000));
    }
  }

  function resting(piece: WorkpieceView): string {
    if (piece.state !== "Placed" || !piece.since) return "–";
    return duration((now().getTime() - Date.parse(piece.since)) / 1000);
  }

  function setState(state: StateView): void {
    seenPosition = state.position;
    model = { cranes: { ...state.cranes }, workpieces: { ...state.workpieces } };
    schedule();
    void showDetails();
  }

  // -- live -----------------------------------------------------------------------------------

  function onState(message: StateMessage): void {
    seenPosition = Math.max(seenPosition, message.position);
    for (const [id, crane] of Object.entries(message.cranes)) {
      const before = model.cranes[id];
      const since = before && before.state === crane.state ? before.since : message.fact.time;
      model.cranes[id] = { ...crane, since: since ?? null };
    }
    for (const [id, piece] of Object.entries(message.workpieces)) {
      const before = model.workpieces[id];
      const unchanged =
        before?.state === piece.state && before.x === piece.x && before.y === piece.y;
      model.workpieces[id] = { ...piece, since: unchanged ? (before.since ?? null) : message.fact.time };
    }
    schedule();
    if (selection) void showDetails();
  }

  function onTelemetry(message: TelemetryMessage): void {
    const before: CraneView = model.cranes[message.crane] ?? {
      state: message.state,
      workpiece: null,
      x: null,
      y: null,
      z: null,
    };
    model.cranes[message.crane] = { ...before, x: message.x, y: message.y, z: message.z };
    const held = before.state === "Holding" ? before.workpiece : null;
    const piece = held ? model.workpieces[held] : undefined;
    if (held && piece?.state === "Carried") {
      model.workpieces[held] = { ...piece, x: message.x, y: message.y, z: message.z };
    }
    schedule();
  }

  function onConnection(status: Connection): void {
    banner.dataset["connection"] = status;
    const lost = status === "reconnecting";
    banner.textContent = lost ? "Connection to the shop lost: reconnecting…" : "";
    banner.classList.toggle("hidden", !lost);
    root.classList.toggle("disconnected", lost);
  }

  async function goLive(): Promise<void> {
    stopPlaying();
    mode = "live";
    const mine = ++request;
    const state = await api.state();
    if (mine !== request || stopped) return;
    setState(state);
    feed?.close();
    feed = new LiveFeed(state.position, { state: onState, telemetry: onTelemetry, connection: onConnection });
  }

  // -- replay ---------------------------------------------------------------------------------

  async function goTo(moment: Date): Promise<void> {
    feed?.close();
    feed = null;
    banner.dataset["connection"] = "replay";
    banner.classList.add("hidden");
    root.classList.remove("disconnected");
    mode = "replay";
    at = new Date(Math.min(Math.max(moment.getTime(), firstMs), Date.now()));
    const mine = ++request;
    schedule();
    try {
      const state = await api.state(at.toISOString());
      if (mine !== request || stopped) return;
      problem.textContent = "";
      setState(state);
    } catch (error: unknown) {
      problem.textContent = error instanceof ApiError ? error.message : String(error);
    }
  }

  function step(direction: 1 | -1): void {
    const current = at.getTime();
    const found =
      direction === 1
        ? eventTimes.find((time) => time > current)
        : [...eventTimes].reverse().find((time) => time < current);
    if (found !== undefined) void goTo(new Date(found));
  }

  function stopPlaying(): void {
    if (playing !== null) window.clearInterval(playing);
    playing = null;
    playButton.textContent = "▶ Play";
  }

  function play(): void {
    if (playing !== null) {
      stopPlaying();
      return;
    }
    if (mode === "live") at = new Date(firstMs);
    playButton.textContent = "❚❚ Pause";
    const tickMs = 500;
    playing = window.setInterval(() => {
      const next = new Date(at.getTime() + (tickMs * Number(speed.value)));
      if (next.getTime() >= Date.now()) {
        void goLive();
        return;
      }
      void goTo(next);
    }, tickMs);
  }

  async function loadTimeline(): Promise<void> {
    const times: number[] = [];
    let after = 0;
    for (let page = 0; page < EVENT_PAGES; page++) {
      const answer = await api.events({ after, limit: 1000 });
      for (const logged of answer.events) {
        const time = logged.fact["time"];
        if (typeof time === "string") times.push(Date.parse(time));
      }
      if (answer.next === null || answer.next === undefined || answer.events.length === 0) break;
      after = answer.next_after;
    }
    eventTimes = times.sort((a, b) => a - b);
    if (eventTimes[0] !== undefined) firstMs = eventTimes[0];
    schedule();
  }

  // -- details --------------------------------------------------------------------------------

  let historyFor: string | null = null;
  let history: WorkpieceHistory | null = null;

  async function showDetails(): Promise<void> {
    if (selection === null) {
      details.replaceChildren(h("p", { class: "hint" }, "Click a crane or a workpiece for details."));
      floorplan.showRoute([]);
      return;
    }
    if (selection.kind === "crane") {
      const id = selection.id;
      const crane = model.cranes[id];
      const spec = context.site.cranes.find((candidate) => candidate.id === id);
      details.replaceChildren(
        h("h2", {}, spec?.name ?? id),
        crane
          ? h(
              "dl",
              {},
              h("dt", {}, "State"),
              h("dd", {}, h("span", { class: `pill pill-${crane.state.toLowerCase()}` }, crane.state)),
              h("dt", {}, "Height"),
              h("dd", {}, metres(crane.z)),
              h("dt", {}, "Position"),
              h("dd", {}, `x ${metres(crane.x)}, y ${metres(crane.y)}`),
              h("dt", {}, "Holds"),
              h("dd", {}, crane.workpiece ?? "nothing"),
              h("dt", {}, "Since"),
              h("dd", {}, dateTime(crane.since)),
            )
          : h("p", {}, "No position yet."),
        ...(crane?.state === "Error"
          ? [h("a", { href: `#/errors?crane=${id}`, class: "button" }, "Resolve this Error")]
          : []),
      );
      floorplan.showRoute([]);
      return;
    }
    const id = selection.id;
    const piece = model.workpieces[id];
    const rows = piece
      ? h(
          "dl",
          {},
          h("dt", {}, "State"),
          h("dd", {}, h("span", { class: `pill pill-${piece.state.toLowerCase()}` }, piece.state)),
          h("dt", {}, "Where"),
          h("dd", {}, piece.state === "Carried" ? `on ${piece.crane ?? "?"}` : (piece.region ?? "on the floor")),
          h("dt", {}, "Position"),
          h("dd", {}, `x ${metres(piece.x)}, y ${metres(piece.y)}`),
          h("dt", {}, piece.state === "Placed" ? "Resting" : "Since"),
          h("dd", {}, piece.state === "Placed" ? resting(piece) : dateTime(piece.since)),
        )
      : h("p", {}, "Not in the shop at this instant.");
    const residences = h("ol", { class: "residences" });
    const dispatch = mayCommand && mode === "live" && piece?.state === "Placed" ? dispatchForm(id) : null;
    details.replaceChildren(h("h2", {}, `Workpiece ${id}`), rows, ...(dispatch ? [dispatch] : []), h("h3", {}, "Where it rested"), residences);
    if (historyFor !== id) {
      historyFor = id;
      history = null;
      try {
        history = await api.history(id);
      } catch {
        history = null;
      }
    }
    if (history && historyFor === id) {
      residences.replaceChildren(
        ...history.residences.map((residence) =>
          h(
            "li",
            {},
            `${residence.region ?? "floor"}: ${clock(residence.from)} – ${residence.to ? clock(residence.to) : "now"}`,
            residence.duration_s !== null ? ` (${duration(residence.duration_s)})` : "",
          ),
        ),
      );
      const route: [number, number][] = [];
      for (const residence of history.residences) {
        if (residence.x !== null && residence.y !== null) route.push([residence.x, residence.y]);
      }
      for (const carry of history.carries) for (const point of carry.trajectory) route.push([point.x, point.y]);
      floorplan.showRoute(route);
    }
  }

  // -- commands (operators, live only) --------------------------------------------------------

  function commandProblem(error: unknown): string {
    if (error instanceof ApiError && error.status === 409) {
      return `Nothing was recorded: ${error.message}. The map shows the state now: decide again.`;
    }
    return error instanceof ApiError ? error.message : String(error);
  }

  function registerForm(x: number, y: number, region: string | null): void {
    selection = null;
    floorplan.showPick([x, y]);
    const id = h("input", { required: true, maxlength: 64, placeholder: "WP42", "aria-label": "workpiece id", "data-testid": "register-id" });
    const why = h("input", { required: true, maxlength: 500, value: "arrived from the MES", "aria-label": "reason", "data-testid": "register-reason" });
    const said = h("p", { class: "problem", role: "alert" });
    const cancel = h("button", { type: "button" }, "Cancel");
    const form = h(
      "form",
      { class: "command", "data-testid": "register-form" },
      h("p", {}, `A workpiece arriving at x ${metres(x)}, y ${metres(y)} (${region ?? "on the floor"})`),
      h("label", {}, "Id ", id),
      h("label", {}, "Reason ", why),
      h("div", {}, h("button", { type: "submit", "data-testid": "register-submit" }, "Register"), cancel),
      said,
    );
    cancel.addEventListener("click", () => { stopRegistering(); });
    form.addEventListener("submit", (event) => {
      event.preventDefault();
      void (async () => {
        try {
          await api.register({ workpiece: id.value.trim(), x, y, reason: why.value.trim(), based_on: seenPosition });
          stopRegistering(`Registered ${id.value.trim()}.`);
        } catch (error: unknown) {
          said.textContent = commandProblem(error);
        }
      })();
    });
    details.replaceChildren(h("h2", {}, "Register a workpiece"), form);
    id.focus();
  }

  function stopRegistering(notice?: string): void {
    registering = false;
    floorplan.showPick(null);
    registerButton.classList.remove("active");
    root.classList.remove("picking");
    void showDetails().then(() => {
      if (notice) details.prepend(h("p", { class: "notice", role: "status", "data-testid": "command-notice" }, notice));
    });
  }

  function dispatchForm(id: string): HTMLElement {
    const why = h("input", { required: true, maxlength: 500, value: "shipped", "aria-label": "dispatch reason", "data-testid": "dispatch-reason" });
    const said = h("p", { class: "problem", role: "alert" });
    const form = h("form", { class: "command" }, h("label", {}, "Reason ", why), h("button", { type: "submit", "data-testid": "dispatch-submit" }, `Dispatch ${id}`), said);
    form.addEventListener("submit", (event) => {
      event.preventDefault();
      void (async () => {
        try {
          await api.dispatch({ workpiece: id, reason: why.value.trim(), based_on: seenPosition });
          selection = null;
          await showDetails();
          details.prepend(h("p", { class: "notice", role: "status", "data-testid": "command-notice" }, `Dispatched ${id}.`));
        } catch (error: unknown) {
          said.textContent = commandProblem(error);
        }
      })();
    });
    return form;
  }

  // -- wiring ---------------------------------------------------------------------------------

  registerButton.addEventListener("click", () => {
    if (registering) {
      stopRegistering();
      return;
    }
    if (mode !== "live") void goLive();
    registering = true;
    registerButton.classList.add("active");
    root.classList.add("picking");
    selection = null;
    details.replaceChildren(h("h2", {}, "Register a workpiece"), h("p", { class: "hint", "data-testid": "register-hint" }, "Click its place on the map."));
  });

  slider.addEventListener("change", () => {
    const fraction = Number(slider.value) / 1000;
    stopPlaying();
    if (fraction >= 1) void goLive();
    else void goTo(new Date(firstMs + fraction * (Date.now() - firstMs)));
  });
  atInput.addEventListener("change", () => {
    if (atInput.value) {
      stopPlaying();
      void goTo(new Date(atInput.value));
    }
  });
  prevButton.addEventListener("click", () => {
    stopPlaying();
    if (mode === "live") at = new Date();
    step(-1);
  });
  nextButton.addEventListener("click", () => {
    stopPlaying();
    step(1);
  });
  playButton.addEventListener("click", play);
  liveButton.addEventListener("click", () => {
    void goLive();
  });
  const ticker = window.setInterval(schedule, 1_000);

  void showDetails();
  void loadTimeline().then(() => {
    const requested = params.get("at");
    if (mode === "replay") {
      void goTo(requested ? new Date(requested) : new Date(Date.now() - (Date.now() - firstMs) / 2));
    }
  });
  if (mode === "live") void goLive();

  return () => {
    stopped = true;
    stopPlaying();
    window.clearInterval(ticker);
    feed?.close();
  };
};
