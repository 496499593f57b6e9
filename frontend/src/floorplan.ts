// The floorplan map, to scale: one SVG user unit is one millimetre of the site's floorplan
// frame (x along the yard's long axis, y across; DESIGN.md "Units and frames"), drawn with y
// up, so the far wall (the furnaces of the paper's shop) is at the top.
import type { CraneView, SiteView, WorkpieceView } from "./api/client";
import { svg } from "./dom";
import { duration, metres } from "./format";

export interface MapModel {
  cranes: Record<string, CraneView>;
  workpieces: Record<string, WorkpieceView>;
}

export type Selection = { kind: "crane" | "workpiece"; id: string } | null;

const BRIDGE_MM = 1_400;
const PIECE_MM = 1_100;
const RAIL_INSET_MM = 350;

export class Floorplan {
  readonly element: SVGSVGElement;
  private readonly dynamic: SVGGElement;
  private readonly route: SVGGElement;
  private readonly depth: number;

  constructor(
    private readonly site: SiteView,
    private readonly onSelect: (selection: Selection) => void,
    private readonly onFloorClick?: (x: number, y: number, region: string | null) => void,
  ) {
    const { width_mm: width, depth_mm: depth } = site.floorplan;
    this.depth = depth;
    const margin = 1_200;
    this.element = svg("svg", {
      class: "floorplan",
      viewBox: `${-margin} ${-margin} ${width + 2 * margin} ${depth + 2 * margin}`,
      preserveAspectRatio: "xMidYMid meet",
      role: "img",
      "aria-label": `Floorplan of ${site.name}`,
      "data-testid": "floorplan",
    });
    this.element.append(this.staticLayer());
    this.route = svg("g", { class: "route" });
    this.dynamic = svg("g", { class: "dynamic" });
    this.element.append(this.route, this.dynamic);
    this.element.addEventListener("click", (event) => {
      const region = (event.target as Element).closest<SVGElement>(".region");
      if (event.target === this.element || region) {
        if (this.onFloorClick) {
          const point = this.toFloor(event);
          // The region hit is the topmost: a furnace drawn over the yard wins, as in the backend.
          if (point) this.onFloorClick(point[0], point[1], region?.dataset["region"] ?? null);
        } else {
          this.onSelect(null);
        }
      }
    });
  }

  private y(mm: number): number {
    return this.depth - mm;
  }

  private toFloor(event: MouseEvent): [number, number] | null {
    const matrix = this.element.getScreenCTM();
    if (!matrix) return null;
    const point = new DOMPoint(event.clientX, event.clientY).matrixTransform(matrix.inverse());
    return [Math.round(point.x), Math.round(this.depth - point.y)];
  }

  private staticLayer(): SVGGElement {
    const layer = svg("g", { class: "static" });
    const { width_mm: width, depth_mm: depth } = this.site.floorplan;
    // Regions: the yard first, the smaller ones (furnaces, forging, exit) on top of it.
    const regions = [...this.site.regions].sort((a, b) =>
      a.kind === "yard" ? -1 : b.kind === "yard" ? 1 : 0,
    );
    for (const region of regions) {
      const points = region.polygon.map(([x, y]) => `${x},${this.y(y)}`).join(" ");
      layer.append(
        svg("polygon", {
          class: `region region-${region.kind}`,
          points,
          "data-region": region.name,
        }),
      );
      if (region.kind !== "yard") {
        const xs = region.polygon.map(([x]) => x);
        const ys = region.polygon.map(([, y]) => y);
        const cx = (Math.min(...xs) + Math.max(...xs)) / 2;
        const top = Math.max(...ys);
        layer.append(
          svg(
            "text",
            { class: "region-label", x: cx, y: this.y(top) + 900, "text-anchor": "middle" },
            region.name,
          ),
        );
      }
    }
    for (const door of this.site.furnace_doors) {
      const [x0, y0] = door.left;
      const [x1, y1] = door.right;
      layer.append(
        svg("line", {
          class: "door",
          x1: x0,
          y1: this.y(y0),
          x2: x1,
          y2: this.y(y1),
          "data-door": door.id,
        }),
      );
    }
    // The crane runway: one rail along each long wall, over the whole length.
    for (const railY of [RAIL_INSET_MM, depth - RAIL_INSET_MM]) {
      layer.append(
        svg("line", { class: "rail", x1: 0, y1: this.y(railY), x2: width, y2: this.y(railY) }),
      );
    }
    const rails = Object.keys(this.site.rail_order).join(", ") || "rails";
    layer.append(
      svg("text", { class: "rail-label", x: 200, y: this.y(0) + 900 }, `runway ${rails}`),
      svg(
        "text",
        { class: "scale-label", x: width, y: this.y(0) + 900, "text-anchor": "end" },
        `${metres(width, 0)} × ${metres(depth, 1)}`,
      ),
    );
    return layer;
  }

  /** Draw the cranes and workpieces of ``model``; resting times are measured to ``now``. */
  render(model: MapModel, now: Date, selection: Selection): void {
    // Cranes first, workpieces over them: a carried workpiece shows on its crane's hoist.
    const layer = svg("g", {});
    const cranes = svg("g", {});
    const names = new Map(this.site.cranes.map((crane) => [crane.id, crane.name]));
    for (const [id, piece] of Object.entries(model.workpieces)) {
      if (piece.state === "Terminated") continue;
      let { x, y } = piece;
      if (piece.state === "Carried" && piece.crane) {
        const crane = model.cranes[piece.crane];
        if (crane && crane.x !== null && crane.y !== null && crane.state === "Holding") {
          x = crane.x;
          y = crane.y;
        }
      }
      const resting =
        piece.state === "Placed" && piece.since
          ? duration((now.getTime() - Date.parse(piece.since)) / 1000)
          : null;
      const selected = selection?.kind === "workpiece" && selection.id === id;
      const group = svg(
        "g",
        {
          class: `workpiece workpiece-${piece.state.toLowerCase()}${selected ? " selected" : ""}`,
          "data-workpiece": id,
          "data-state": piece.state,
          "data-x": Math.round(x),
          "data-y": Math.round(y),
          transform: `translate(${x} ${this.y(y)})`,
          tabindex: 0,
          role: "button",
          "aria-label": `workpiece ${id}, ${piece.state}`,
        },
        svg("rect", {
          x: -PIECE_MM / 2,
          y: -PIECE_MM / 2,
          width: PIECE_MM,
          height: PIECE_MM,
          rx: 150,
        }),
        svg("text", { class: "piece-id", y: -PIECE_MM / 2 - 250, "text-anchor": "middle" }, id),
        resting !== null
          ? svg("text", { class: "piece-time", y: PIECE_MM / 2 + 650, "text-anchor": "middle" }, resting)
          : null,
      );
      group.addEventListener("click", (event) => {
        event.stopPropagation();
        this.onSelect({ kind: "workpiece", id });
      });
      layer.append(group);
    }
    for (const [id, crane] of Object.entries(model.cranes)) {
      if (crane.x === null || crane.y === null) continue;
      const selected = selection?.kind === "crane" && selection.id === id;
      const label = `${names.get(id) ?? id} · ${crane.state} · ${metres(crane.z)}`;
      const group = svg(
        "g",
        {
          class: `crane crane-${crane.state.toLowerCase()}${selected ? " selected" : ""}`,
          "data-crane": id,
          "data-state": crane.state,
          "data-x": Math.round(crane.x),
          "data-y": Math.round(crane.y),
          tabindex: 0,
          role: "button",
          "aria-label": `${names.get(id) ?? id}, ${crane.state}`,
        },
        svg("rect", {
          class: "bridge",
          x: crane.x - BRIDGE_MM / 2,
          y: 0,
          width: BRIDGE_MM,
          height: this.depth,
        }),
        svg("circle", { class: "hoist", cx: crane.x, cy: this.y(crane.y), r: 700 }),
        svg(
          "text",
          { class: "crane-label", x: crane.x, y: -300, "text-anchor": "middle" },
          label,
        ),
      );
      group.addEventListener("click", (event) => {
        event.stopPropagation();
        this.onSelect({ kind: "crane", id });
      });
      cranes.append(group);
    }
    this.dynamic.replaceChildren(...cranes.childNodes, ...layer.childNodes);
  }

  /** A workpiece's route (Fig. 11): its residences joined by its carries' trajectories. */
  /** Marks the place an operator picked (registration); null clears it. */
  showPick(point: [number, number] | null): void {
    this.route.replaceChildren();
    if (!point) return;
    const [x, y] = point;
    this.route.append(svg("circle", { class: "pick", cx: x, cy: this.y(y), r: 600, "data-testid": "picked" }));
  }

  showRoute(points: [number, number][]): void {
    this.route.replaceChildren();
    if (points.length < 2) return;
    this.route.append(
      svg("polyline", {
        class: "route-line",
        points: points.map(([x, y]) => `${x},${this.y(y)}`).join(" "),
      }),
    );
  }
}
