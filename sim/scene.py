"""The forging shop in 3-D, built from a ``Site`` and, per instant, from a ``ShopSnapshot``.

Static geometry (``static_scene``): the hall (floor tiles, walls with a window band, roof
trusses and lamps), crane runway columns and girders along y = 0 and y = depth, five furnaces
(boxes of the furnace regions, ``FURNACE_HEIGHT_MM`` high, paper 4.1) with a door opening whose
recess glows, the forging press in the forging region and the exit bay's yellow-black striped
floor marking. Door panels (``door_meshes``) sit flush in the furnace front and slide up into
it by their open fraction, uncovering the glowing recess. Dynamic geometry
(``crane_mesh``, ``workpiece_mesh``) follows the snapshot: each crane's double-girder bridge at
``bridge_x_mm`` on the rails, its trolley at ``trolley_y_mm``, hoist ropes down to the hoist
block, and tongs whose two arms run from the gripper centre (the hinge) to the arm tips;
workpieces are octagonal prisms glowing by temperature (``steel_colour``).

Everything is in the floorplan frame (mm, z up), faces in ``sim.mesh`` form.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from backend.domain.site import FurnaceDoor, Region, Site
from sim.mesh import Colour, Mesh, Vec3, beam, box, boxes, concat, floor_rect, prism, quad
from sim.state import CraneSnapshot, DoorSnapshot, ShopSnapshot, WorkpieceSnapshot

RAIL_HEIGHT_MM = 14_000.0
"""Top of the crane rails."""
RAIL_INSET_MM = 300.0
"""Rails run along y = RAIL_INSET_MM and y = depth - RAIL_INSET_MM."""
FURNACE_HEIGHT_MM = 7_250.0
COLUMN_SPACING_MM = 6_000.0
HOIST_BLOCK_ABOVE_HINGE_MM = 900.0
"""Bottom of the hoist block above the gripper centre (the tong hinge)."""
DOOR_PANEL_THICKNESS_MM = 200.0

FLOOR: Colour = (66, 69, 72)
WALL: Colour = (50, 52, 56)
WINDOW: Colour = (112, 108, 98)
ROOF: Colour = (40, 40, 44)
STEEL: Colour = (72, 74, 78)
COLUMN: Colour = (92, 84, 72)
FURNACE_SHELL: Colour = (58, 72, 92)
FURNACE_FRAME: Colour = (46, 50, 56)
FURNACE_GLOW: Colour = (40, 120, 235)
DOOR_PANEL: Colour = (78, 86, 96)
PRESS: Colour = (118, 98, 58)
PRESS_DARK: Colour = (60, 56, 50)
STRIPE_YELLOW: Colour = (10, 190, 225)
STRIPE_BLACK: Colour = (28, 28, 30)
CRANE_YELLOW: Colour = (20, 165, 215)
TROLLEY: Colour = (25, 110, 190)
TONGS: Colour = (52, 52, 58)
ROPE: Colour = (38, 38, 40)
LAMP: Colour = (205, 235, 255)
COLD_STEEL: Colour = (74, 76, 82)

# Black-body-ish glow of steel (BGR), by surface temperature in C.
_GLOW_C = np.array([550.0, 650.0, 800.0, 950.0, 1100.0, 1250.0])
_GLOW_BGR = np.array(
    [[18, 22, 80], [15, 25, 150], [20, 70, 225], [40, 140, 255], [130, 220, 255], [225, 248, 255]],
    dtype=float,
)
GLOW_START_C = 550.0


def steel_colour(temperature_c: float) -> tuple[Colour, bool]:
    """(BGR colour, emissive) of steel at ``temperature_c``: dark grey below ~550 C, then dull
    red, orange, yellow and yellow-white above ~1100 C."""
    if temperature_c < GLOW_START_C:
        return COLD_STEEL, False
    bgr = [float(np.interp(temperature_c, _GLOW_C, _GLOW_BGR[:, i])) for i in range(3)]
    return (bgr[0], bgr[1], bgr[2]), True


def static_scene(site: Site) -> Mesh:
    """Everything that never moves: hall, runway, furnaces (without door panels), press, exit."""
    parts = [_hall(site), _runway(site)]
    doors = {d.furnace: d for d in site.furnace_doors}
    for region in site.regions:
        if region.kind == "furnace":
            parts.append(_furnace(region, doors.get(region.name)))
        elif region.kind == "forging":
            parts.append(_press(region))
        elif region.kind == "exit":
            parts.append(_exit_marking(region))
    return concat(parts)


def door_meshes(site: Site, doors: tuple[DoorSnapshot, ...]) -> Mesh:
    """The door panels, each raised by ``open_fraction`` of its door's height."""
    fractions = {d.door_id: d.open_fraction for d in doors}
    parts = []
    for door in site.furnace_doors:
        lift = float(np.clip(fractions.get(door.id, 0.0), 0.0, 1.0)) * door.height_mm
        u, n = _door_frame(door)
        a, b = np.array(door.left, float), np.array(door.right, float)
        # flush with the furnace front, 10 mm behind it: the panel slides up into the front
        # (a door housing), and nothing stands proud of the door line to hide its corners
        a, b = a - u * 250 - n * 10, b + u * 250 - n * 10
        front = -n * DOOR_PANEL_THICKNESS_MM
        corners = [a, b, b + front, a + front]
        xs, ys = [c[0] for c in corners], [c[1] for c in corners]
        lo = (min(xs), min(ys), lift)
        hi = (max(xs), max(ys), lift + door.height_mm + 300)
        parts.append(box(lo, hi, DOOR_PANEL))
        rib = (hi[2] - lo[2]) / 3
        proud = np.abs(np.array([n[0], n[1], 0.0])) * 60
        for k in (1, 2):  # horizontal stiffeners so the panel reads as a door
            z = lo[2] + k * rib
            rib_lo = np.array([lo[0], lo[1], z - 90]) - proud
            rib_hi = np.array([hi[0], hi[1], z + 90]) + proud
            parts.append(box(rib_lo, rib_hi, STEEL))
    return concat(parts)


def crane_mesh(site: Site, crane: CraneSnapshot) -> Mesh:
    """Bridge, trolley, hoist ropes and the gripper assembly of one crane."""
    depth = site.floorplan.depth_mm
    x, y = crane.bridge_x_mm, crane.trolley_y_mm
    rail, inset = RAIL_HEIGHT_MM, RAIL_INSET_MM
    girder_top = rail + 1600
    block_top = crane.gripper_centre[2] + HOIST_BLOCK_ABOVE_HINGE_MM + 600
    parts = [
        # end trucks on the rails, two box girders, the trolley, two rope falls
        ((x - 1800, 0, rail), (x + 1800, 800, rail + 800), CRANE_YELLOW),
        ((x - 1800, depth - 800, rail), (x + 1800, depth, rail + 800), CRANE_YELLOW),
        ((x - 1350, inset, rail + 200), (x - 850, depth - inset, girder_top), CRANE_YELLOW),
        ((x + 850, inset, rail + 200), (x + 1350, depth - inset, girder_top), CRANE_YELLOW),
        ((x - 1400, y - 1300, girder_top), (x + 1400, y + 1300, girder_top + 1100), TROLLEY),
        ((x - 265, y - 45, block_top), (x - 175, y + 45, girder_top), ROPE),
        ((x + 175, y - 45, block_top), (x + 265, y + 45, girder_top), ROPE),
    ]
    return concat([_boxes(parts), gripper_assembly(crane)])


def gripper_assembly(crane: CraneSnapshot) -> Mesh:
    """What hangs from the ropes: hoist block, shaft, hinge, two arms and their jaw plates.

    Its projected bounding box is the crane's 2-D ground-truth box (``sim.annotate``).
    """
    hx, hy, hz = crane.gripper_centre
    block_lo = hz + HOIST_BLOCK_ABOVE_HINGE_MM
    parts = [
        ((hx - 380, hy - 300, block_lo), (hx + 380, hy + 300, block_lo + 600), TONGS),
        ((hx - 80, hy - 80, hz + 150), (hx + 80, hy + 80, block_lo), STEEL),
        ((hx - 160, hy - 160, hz - 160), (hx + 160, hy + 160, hz + 160), TONGS),
    ]
    arms = []
    for tip in crane.arm_tips:
        arms.append(beam((hx, hy, hz), tip, 180.0, 130.0, TONGS))
        tx, ty, tz = tip
        inward = float(np.sign(hy - ty))
        pad = {1.0: (ty, ty + 90), -1.0: (ty - 90, ty)}.get(inward, (ty - 45, ty + 45))
        parts.append(((tx - 220, pad[0], tz - 120), (tx + 220, pad[1], tz + 260), STEEL))
    return concat([_boxes(parts), *arms])


def _boxes(parts: Sequence[tuple[Vec3, Vec3, Colour]]) -> Mesh:
    lo = np.array([p[0] for p in parts], dtype=float)
    hi = np.array([p[1] for p in parts], dtype=float)
    return boxes(lo, hi, np.array([p[2] for p in parts], dtype=float))


def workpiece_mesh(workpiece: WorkpieceSnapshot) -> Mesh:
    """An octagonal prism along ``yaw_deg``, resting with its lowest point at ``z_mm``."""
    colour, emissive = steel_colour(workpiece.temperature_c)
    yaw = np.radians(workpiece.yaw_deg)
    radius = workpiece.diameter_mm / 2
    centre = (workpiece.x_mm, workpiece.y_mm, workpiece.z_mm + radius)
    axis = (float(np.cos(yaw)), float(np.sin(yaw)), 0.0)
    circumradius = radius / np.cos(np.pi / 8)  # the octagon's flats touch the cylinder
    return prism(centre, axis, workpiece.length_mm, float(circumradius), 8, colour, emissive)


def dynamic_scene(site: Site, snapshot: ShopSnapshot) -> Mesh:
    """Cranes and workpieces at the snapshot's instant (door panels: ``door_meshes``)."""
    return concat(
        [crane_mesh(site, c) for c in snapshot.cranes]
        + [workpiece_mesh(w) for w in snapshot.workpieces]
    )


def _hall(site: Site) -> Mesh:
    w, d, h = site.floorplan.width_mm, site.floorplan.depth_mm, site.floorplan.height_mm
    rng = np.random.default_rng(7)  # the floor's look is the shop's, not the run's
    parts = []
    tile = 3000.0
    for x0 in np.arange(0, w, tile):
        for y0 in np.arange(0, d, tile):
            shade = rng.normal(1.0, 0.08) * (0.75 if rng.random() < 0.08 else 1.0)
            colour = (FLOOR[0] * shade, FLOOR[1] * shade, FLOOR[2] * shade)
            parts.append(floor_rect(x0, y0, min(x0 + tile, w), min(y0 + tile, d), 0.0, colour))
    band = (h * 0.58, h * 0.70)
    for (ax, ay), (bx, by) in [
        ((0, 0), (0, d)),
        ((0, d), (w, d)),
        ((w, d), (w, 0)),
        ((w, 0), (0, 0)),
    ]:  # walls face inwards: counter-clockwise seen from inside the hall
        a, b = np.array([ax, ay], float), np.array([bx, by], float)
        panes = max(1, round(float(np.linalg.norm(b - a)) / 3000))
        for k in range(panes):  # a band of dusty windows, a pane and a mullion every 3 m
            p0, p1 = a + (b - a) * k / panes, a + (b - a) * (k + 0.78) / panes
            p2 = a + (b - a) * (k + 1) / panes
            for (q0, q1), z0, z1, colour, glow in [
                ((p0, p2), 0.0, band[0], WALL, False),
                ((p0, p1), band[0], band[1], WINDOW, True),
                ((p1, p2), band[0], band[1], WALL, False),
                ((p0, p2), band[1], h, WALL, False),
            ]:
                corners = [(*q0, z0), (*q1, z0), (*q1, z1), (*q0, z1)]
                parts.append(quad([tuple(map(float, c)) for c in corners], colour, glow))
    parts.append(quad([(0, 0, h), (0, d, h), (w, d, h), (w, 0, h)], ROOF))
    for x in np.arange(COLUMN_SPACING_MM / 2, w, COLUMN_SPACING_MM):
        parts.append(box((x - 200, 0, h - 1400), (x + 200, d, h - 600), STEEL))
        for y in (d * 0.25, d * 0.75):
            parts.append(
                box((x - 500, y - 250, h - 1600), (x + 500, y + 250, h - 1400), LAMP, True)
            )
    return concat(parts)


def _runway(site: Site) -> Mesh:
    w, d = site.floorplan.width_mm, site.floorplan.depth_mm
    count = max(2, round((w - 1000) / COLUMN_SPACING_MM) + 1)
    parts = []
    for y in (RAIL_INSET_MM, d - RAIL_INSET_MM):
        parts.append(box((0, y - 250, RAIL_HEIGHT_MM - 900), (w, y + 250, RAIL_HEIGHT_MM), STEEL))
        for x in np.linspace(500, w - 500, count):
            lo_y, hi_y = max(0.0, y - 300), min(d, y + 300)
            parts.append(box((x - 300, lo_y, 0), (x + 300, hi_y, RAIL_HEIGHT_MM - 900), COLUMN))
    return concat(parts)


def _door_frame(door: FurnaceDoor) -> tuple[np.ndarray, np.ndarray]:
    """(u, n): unit vector from left to right edge, and the door face's normal into the yard
    (the furnace lies on the other side; left-to-right is counter-clockwise seen from the yard)."""
    a, b = np.array(door.left, float), np.array(door.right, float)
    u = (b - a) / np.linalg.norm(b - a)
    return u, np.array([u[1], -u[0]])


def _furnace(region: Region, door: FurnaceDoor | None) -> Mesh:
    xs = [p[0] for p in region.polygon]
    ys = [p[1] for p in region.polygon]
    x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
    height = FURNACE_HEIGHT_MM
    if door is None:
        return box((x0, y0, 0), (x1, y1, height), FURNACE_SHELL)
    u, n = _door_frame(door)
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    rel = np.array([[x - centre[0], y - centre[1]] for x, y in region.polygon])
    half_u = float(np.max(np.abs(rel @ u)))
    half_n = float(np.max(np.abs(rel @ n)))
    a = np.array(door.left, float)
    face = centre + n * half_n  # the door face's centre line
    s_left = float((a - face) @ u)
    s_right = s_left + float(np.linalg.norm(np.array(door.right) - a))
    top = door.height_mm

    def at(s: float, t: float, z: float) -> tuple[float, float, float]:
        """Local (along the face, out of the face, up) to floorplan."""
        p = face + u * s + n * t
        return (float(p[0]), float(p[1]), z)

    def rect(
        s0: float,
        s1: float,
        t0: float,
        t1: float,
        z0: float,
        z1: float,
        c: Colour,
        glow: bool = False,
    ) -> Mesh:
        """A face of constant t (facing +n when s0 < s1) or, with t0 != t1, a horizontal or
        s = const face given by its corner order."""
        return quad([at(s0, t0, z0), at(s1, t1, z0), at(s1, t1, z1), at(s0, t0, z1)], c, glow)

    hu, recess = half_u, 1500.0
    parts = [
        rect(-hu, s_left, 0, 0, 0, height, FURNACE_SHELL),
        rect(s_right, hu, 0, 0, 0, height, FURNACE_SHELL),
        rect(s_left, s_right, 0, 0, top, height, FURNACE_SHELL),
        rect(hu, -hu, -2 * half_n, -2 * half_n, 0, height, FURNACE_SHELL),  # back
        rect(-hu, -hu, -2 * half_n, 0, 0, height, FURNACE_SHELL),  # side at s = -hu
        rect(hu, hu, 0, -2 * half_n, 0, height, FURNACE_SHELL),  # side at s = +hu
        quad(
            [
                at(-hu, 0, height),
                at(hu, 0, height),
                at(hu, -2 * half_n, height),
                at(-hu, -2 * half_n, height),
            ],
            FURNACE_FRAME,
        ),
        # the recess behind the opening: jambs, lintel, hearth and the glowing back wall
        rect(s_left, s_left, 0, -recess, 0, top, FURNACE_FRAME),
        rect(s_right, s_right, -recess, 0, 0, top, FURNACE_FRAME),
        quad(
            [
                at(s_left, 0, top),
                at(s_left, -recess, top),
                at(s_right, -recess, top),
                at(s_right, 0, top),
            ],
            FURNACE_GLOW,
            True,
        ),
        quad(
            [at(s_left, 0, 1), at(s_right, 0, 1), at(s_right, -recess, 1), at(s_left, -recess, 1)],
            FURNACE_GLOW,
            True,
        ),
        rect(s_left, s_right, -recess, -recess, 0, top, FURNACE_GLOW, True),
        # a steel frame around the opening, proud of the shell
        _frame_bar(at, s_left - 350, s_left, 0, top + 350),
        _frame_bar(at, s_right, s_right + 350, 0, top + 350),
        _frame_bar(at, s_left - 350, s_right + 350, top, top + 350),
    ]
    return concat(parts)


def _frame_bar(at: _Local, s0: float, s1: float, z0: float, z1: float) -> Mesh:
    p0, p1 = np.array(at(s0, 0, z0)), np.array(at(s1, 15, z1))  # a painted steel frame
    return box(np.minimum(p0, p1), np.maximum(p0, p1), FURNACE_FRAME)


_Local = Callable[[float, float, float], tuple[float, float, float]]


def _press(region: Region) -> Mesh:
    xs = [p[0] for p in region.polygon]
    ys = [p[1] for p in region.polygon]
    cx, cy = (min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2
    half_x, half_y = (
        min(2800.0, (max(xs) - min(xs)) / 2 - 500),
        min(1800.0, (max(ys) - min(ys)) / 2),
    )
    parts = [
        box((cx - half_x, cy - half_y, 0), (cx + half_x, cy + half_y, 1200), PRESS_DARK),  # bed
        box((cx - 900, cy - 900, 1200), (cx + 900, cy + 900, 1700), STEEL),  # anvil
        box((cx - 800, cy - 800, 4200), (cx + 800, cy + 800, 5200), STEEL),  # ram
        box((cx - half_x, cy - half_y, 7600), (cx + half_x, cy + half_y, 9600), PRESS),  # crown
        box((cx - 400, cy - 400, 5200), (cx + 400, cy + 400, 7600), PRESS_DARK),  # ram rod
    ]
    for sx in (-1, 1):  # uprights
        x_in, x_out = cx + sx * (half_x - 1100), cx + sx * half_x
        parts.append(
            box(
                (min(x_in, x_out), cy - half_y + 300, 1200),
                (max(x_in, x_out), cy + half_y - 300, 7600),
                PRESS,
            )
        )
    return concat(parts)


def _exit_marking(region: Region) -> Mesh:
    xs = [p[0] for p in region.polygon]
    ys = [p[1] for p in region.polygon]
    x0, x1, y0, y1 = min(xs) + 200, max(xs) - 200, min(ys) + 200, max(ys) - 200
    z, edge = 8.0, 300.0
    parts = [
        floor_rect(x0, y0, x1, y0 + edge, z, STRIPE_YELLOW),
        floor_rect(x0, y1 - edge, x1, y1, z, STRIPE_YELLOW),
        floor_rect(x0, y0 + edge, x0 + edge, y1 - edge, z, STRIPE_YELLOW),
        floor_rect(x1 - edge, y0 + edge, x1, y1 - edge, z, STRIPE_YELLOW),
        floor_rect(x0 + edge, y0 + edge, x1 - edge, y1 - edge, z - 3, STRIPE_BLACK),
    ]
    # diagonal hatching inside: 45-degree bands clipped to the inner rectangle
    ix0, ix1, iy0, iy1 = x0 + edge, x1 - edge, y0 + edge, y1 - edge
    span = iy1 - iy0
    for s in np.arange(ix0 - span, ix1, 1200.0):
        band = [(s, iy0), (s + 500, iy0), (s + 500 + span, iy1), (s + span, iy1)]
        clipped = _clip_to_rect(band, ix0, ix1, iy0, iy1)
        if len(clipped) >= 3:
            parts.append(quad([(px, py, z) for px, py in clipped], STRIPE_YELLOW))
    return concat(parts)


def _clip_to_rect(
    polygon: Sequence[tuple[float, float]], x0: float, x1: float, y0: float, y1: float
) -> list[tuple[float, float]]:
    """Sutherland-Hodgman clipping of a convex polygon to an axis-aligned rectangle."""
    points = list(polygon)
    for axis, bound, sign in ((0, x0, 1.0), (0, x1, -1.0), (1, y0, 1.0), (1, y1, -1.0)):
        inside = [sign * (p[axis] - bound) >= 0 for p in points]
        result: list[tuple[float, float]] = []
        for i, p in enumerate(points):
            q = points[(i + 1) % len(points)]
            if inside[i]:
                result.append(p)
            if inside[i] != inside[(i + 1) % len(points)]:
                f = (bound - p[axis]) / (q[axis] - p[axis])
                result.append((p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1])))
        points = result
        if not points:
            break
    return points
