"""Hand-built snapshots of the paper's shop, for tests and benchmarks of the renderer.

Until ``sim.operations`` produces real days, these stand in for it: ``typical_snapshot`` is a
busy instant (one crane carrying a white-hot billet, the other lowering its open tongs over a
cooling one, a furnace door open, workpieces of all temperatures on the floor), and
``moving_snapshots`` sweeps it over time so that frames differ.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import numpy as np

from sim.state import TONG_LENGTH_MM, CraneSnapshot, DoorSnapshot, ShopSnapshot, WorkpieceSnapshot

START = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)


def typical_snapshot(time: datetime = START, phase: float = 0.0) -> ShopSnapshot:
    """A busy instant; ``phase`` (0..1) moves the cranes and doors along a plausible cycle."""
    s = float(np.sin(2 * np.pi * phase))
    carried_x, carried_y, carried_z = 24000 + 14000 * s, 11000 + 2500 * s, 4200.0
    hot = WorkpieceSnapshot(
        "WP11", carried_x, carried_y, carried_z - 450, 2400, 900, 0.0, 1180.0, "carried"
    )
    cranes = (
        CraneSnapshot("crane-1", carried_x, carried_y, carried_z, 900.0, "WP11"),
        CraneSnapshot("crane-2", 52000 - 6000 * s, 7000.0, 1600 + 2500 * (1 + s), 1600.0),
    )
    placed = (
        WorkpieceSnapshot("WP12", 50000, 7000, 0, 1800, 700, 0.0, 760.0, "placed"),
        WorkpieceSnapshot("WP13", 30000, 6000, 0, 3200, 1000, 90.0, 320.0, "placed"),
        WorkpieceSnapshot("WP14", 15000, 9000, 0, 800, 600, 15.0, 980.0, "placed"),
        WorkpieceSnapshot("WP15", 62500, 17150, 1700, 2000, 800, 0.0, 1100.0, "placed"),
        WorkpieceSnapshot("WP16", 44000, 3000, 0, 2600, 900, 80.0, 40.0, "placed"),
    )
    doors = tuple(
        DoorSnapshot(
            f"door-{i}", 1.0 if i == 3 else (float(np.clip(3 * s, 0, 1)) if i == 4 else 0.0)
        )
        for i in range(1, 6)
    )
    return ShopSnapshot(time, cranes, (hot, *placed), doors)


def moving_snapshots(
    count: int, start: datetime = START, step_s: float = 1.0
) -> list[ShopSnapshot]:
    """``count`` snapshots ``step_s`` apart, one cycle over 120 s."""
    return [
        typical_snapshot(start + timedelta(seconds=i * step_s), (i * step_s / 120.0) % 1.0)
        for i in range(count)
    ]


__all__ = ["START", "TONG_LENGTH_MM", "moving_snapshots", "typical_snapshot"]
