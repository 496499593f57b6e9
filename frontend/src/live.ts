// The live stream (GET /api/live, Server-Sent Events): `state` events per fact, `telemetry`
// per crane and second. The browser's EventSource reconnects by itself with Last-Event-ID;
// when the server refuses a reconnect (EventSource gives up), this opens a new stream after
// the last position seen, so a wall screen never shows a gap.
import type { CraneView, WorkpieceView } from "./api/client";

export interface StateMessage {
  position: number;
  fact: Record<string, unknown> & { type: string; time: string };
  derived: (Record<string, unknown> & { type: string; time: string })[];
  cranes: Record<string, CraneView>;
  workpieces: Record<string, WorkpieceView>;
  folded: number;
}

export interface TelemetryMessage {
  crane: string;
  time: string;
  x: number;
  y: number;
  z: number;
  quality: string | null;
  region: string | null;
  state: CraneView["state"];
  workpiece: string | null;
}

export type Connection = "connecting" | "live" | "reconnecting";

export interface LiveHandlers {
  state(message: StateMessage): void;
  telemetry(message: TelemetryMessage): void;
  connection(status: Connection): void;
}

const REOPEN_MS = 2_000;

export class LiveFeed {
  private source: EventSource | null = null;
  private reopen: number | null = null;
  private closed = false;

  constructor(
    private position: number,
    private readonly handlers: LiveHandlers,
  ) {
    this.open();
  }

  private open(): void {
    this.handlers.connection(this.source === null ? "connecting" : "reconnecting");
    const source = new EventSource(`/api/live?after=${this.position}`);
    this.source = source;
    source.addEventListener("open", () => {
      this.handlers.connection("live");
    });
    source.addEventListener("error", () => {
      if (this.closed) return;
      this.handlers.connection("reconnecting");
      if (source.readyState === EventSource.CLOSED && this.reopen === null) {
        this.reopen = window.setTimeout(() => {
          this.reopen = null;
          if (!this.closed) this.open();
        }, REOPEN_MS);
      }
    });
    source.addEventListener("state", (event: MessageEvent<string>) => {
      const message = JSON.parse(event.data) as StateMessage;
      if (message.position <= this.position) return;
      this.position = message.position;
      this.handlers.state(message);
    });
    source.addEventListener("telemetry", (event: MessageEvent<string>) => {
      this.handlers.telemetry(JSON.parse(event.data) as TelemetryMessage);
    });
  }

  close(): void {
    this.closed = true;
    if (this.reopen !== null) window.clearTimeout(this.reopen);
    this.source?.close();
  }
}
