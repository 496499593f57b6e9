// The cameras (GET /api/cameras): each camera's health as ingest last reported it, and its
// latest frame with the pose model's detections drawn. Polled every few seconds: health
// changes at the pace of ingest's reports, not of the event log, so it is not on the live stream.
import { ApiError, api, type CameraHealth } from "../api/client";
import type { Context, Page } from "../app";
import { h } from "../dom";
import { dateTime } from "../format";

const POLL_MS = 3_000;

export const camerasPage: Page = (context: Context, root) => {
  const problem = h("p", { class: "problem", role: "alert" });
  const grid = h("div", { class: "camera-grid", "data-testid": "cameras" });
  root.append(h("h1", {}, "Cameras"), problem, grid);
  const cards = new Map<string, { card: HTMLElement; state: HTMLElement; image: HTMLImageElement; waiting: HTMLElement; facts: HTMLElement; shown: string | null }>();

  for (const camera of context.site.cameras) {
    const image = h("img", { alt: `latest frame of ${camera.id}`, width: camera.frame_width_px, height: camera.frame_height_px, hidden: true });
    const facts = h("dl", { class: "camera-facts" });
    const state = h("span", { class: "camera-state" }, "no report");
    const waiting = h("p", { class: "hint no-frame" }, "No frame yet.");
    const card = h("section", { class: "camera", "data-camera": camera.id }, h("h2", {}, `${camera.id} · ${camera.role} `, state), image, waiting, facts);
    grid.append(card);
    cards.set(camera.id, { card, state, image, waiting, facts, shown: null });
  }

  function show(health: CameraHealth): void {
    const entry = cards.get(health.camera);
    if (!entry) return;
    entry.card.dataset["state"] = health.state;
    entry.state.textContent = `● ${health.state === "unknown" ? "no report" : health.state}`;
    const fps = health.fps === null ? "–" : `${health.fps.toFixed(2)} /s`;
    const rows: [string, string][] = [
      ["State", health.state],
      ["Frame rate", fps],
      ["Frames", health.frames_received === null ? "–" : String(health.frames_received)],
      ["Last frame", dateTime(health.last_frame_time)],
      ["Reconnects", health.reconnects === null ? "–" : String(health.reconnects)],
      ["Reported", dateTime(health.reported_at)],
    ];
    if (health.last_error) rows.push(["Last error", health.last_error]);
    entry.facts.replaceChildren(...rows.flatMap(([term, value]) => [h("dt", {}, term), h("dd", { "data-field": term.toLowerCase().replace(" ", "-") }, value)]));
    if (health.frame_time && health.frame_time !== entry.shown) {
      entry.shown = health.frame_time;
      entry.image.src = api.frameUrl(health.camera, health.frame_time);
      entry.image.hidden = false;
      entry.waiting.hidden = true;
    }
  }

  async function load(): Promise<void> {
    try {
      const board = await api.cameras();
      problem.textContent = "";
      board.cameras.forEach(show);
    } catch (error: unknown) {
      problem.textContent = error instanceof ApiError ? error.message : String(error);
    }
  }
  void load();
  const ticker = window.setInterval(() => void load(), POLL_MS);
  return () => { window.clearInterval(ticker); };
};
