"""The twin's ground truth: what really happened, as pure data, and its writer into ``DIR/truth/``.

Built by ``sim.operations.simulate`` from the run; what ``forgetrace evaluate`` and the tests
compare the product against (DESIGN.md, ``sim generate``). Files, one JSON object a line:

- ``events.jsonl``: the derived events (Table 1) a perfect system would derive: ``Incoming`` at
  the placed position, ``Grasp`` and ``Release`` at the handling instant with the crane's
  representative point (the midpoint of the arm tips, paper 3.2.1), and, for a release in the
  exit region, ``Outgoing`` at the same instant (DESIGN.md FSM semantics).
- ``facts.jsonl``: what perfect perception records (DESIGN.md recorded facts):
  ``WorkpieceRegistered`` at each arrival, ``ActivityObserved`` grasp/release at each handling
  instant and ``none`` at the middle frame of every finalised stationary interval without a
  handling. Dispatch is a release in the exit, so no ``WorkpieceDispatched``.
- ``cranes.jsonl``: every crane's representative point at every frame: ``x`` is the bridge's
  position, ``y`` the trolley's, ``z`` the hoist's (the height of the tong tips), with the tong
  opening, the workpiece held and what the crane was doing (travel, grasp, release,
  loaded-stop, idle-wait, door-wait, rail-wait, reach-in, reach-out, yield, parked).
- ``workpieces.jsonl``: each workpiece's centre (the point the tongs hold; ``bottom_z`` is the
  lowest point) at arrival, at each release and dispatch, and every frame while carried.
- ``intervals.jsonl``: every stationary interval of every crane, found by the proposal rule of
  equation 4 (consecutive frames closer than theta), with its true label (grasp, release,
  none), the handling instant and workpiece, the cause of a "none" and whether the interval was
  finalised (a later frame moved) or still open when the run ended. Theta is the site's
  per-frame threshold at the paper's 1 FPS; at another frame rate it is scaled to the step
  (stationary = slower than theta per second).

The handling instant is the frame at which the tongs finish closing (grasp) or finish opening
(release): the instant the workpiece changes hands (``sim.handling``).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

from backend.domain.events import ActivityObserved, DerivedEvent, Fact, WorkpieceRegistered
from backend.domain.timestamps import format_time
from sim.state import CraneSnapshot

Label = Literal["grasp", "release", "none"]


class TruthError(RuntimeError):
    """The run broke an invariant of the ground truth (a twin bug)."""


@dataclass(frozen=True, slots=True)
class Handling:
    """A grasp or release at its handling instant, at the crane's representative point."""

    time: datetime
    crane: str
    activity: Literal["grasp", "release"]
    workpiece: str
    x: float
    y: float
    z: float
    dispatched: bool = False
    """A release in the exit region: the workpiece leaves (``Outgoing``)."""


@dataclass(frozen=True, slots=True)
class Registration:
    time: datetime
    workpiece: str
    x: float
    y: float
    z: float


@dataclass(frozen=True, slots=True)
class WorkpieceSample:
    time: datetime
    workpiece: str
    state: str
    """placed, carried or dispatched."""
    x: float
    y: float
    z: float
    bottom_z: float
    place: str | None
    crane: str | None
    temperature_c: float


@dataclass(frozen=True, slots=True)
class CraneSample:
    time: datetime
    crane: str
    x: float
    y: float
    z: float
    tong_opening: float
    holding: str | None
    doing: str


@dataclass(frozen=True, slots=True)
class StationaryInterval:
    """Frames ``start``..``end`` where each step moved at most theta (eq. 4)."""

    crane: str
    start: datetime
    end: datetime
    label: Label
    handling_time: datetime | None
    workpiece: str | None
    cause: str
    """Why the crane stood: grasp, release, or for none: loaded-stop, idle-wait, parked, ..."""
    closed: bool
    """Finalised by a later moving frame (the product would propose it)."""

    @property
    def duration_s(self) -> float:
        return (self.end - self.start).total_seconds()


@dataclass(frozen=True)
class Truth:
    events: tuple[DerivedEvent, ...]
    facts: tuple[Fact, ...]
    cranes: tuple[CraneSample, ...]
    workpieces: tuple[WorkpieceSample, ...]
    intervals: tuple[StationaryInterval, ...]
    handlings: tuple[Handling, ...]

    def files(self) -> dict[str, list[str]]:
        """File name -> JSON lines, as ``write_truth`` writes them."""
        return {
            "events.jsonl": [e.to_json_line() for e in self.events],
            "facts.jsonl": [f.to_json_line() for f in self.facts],
            "cranes.jsonl": [_line(c) for c in self.cranes],
            "workpieces.jsonl": [_line(w) for w in self.workpieces],
            "intervals.jsonl": [_line(i) for i in self.intervals],
        }

    def digest(self) -> str:
        """SHA-256 over every file: equal truths, equal digests."""
        sha = hashlib.sha256()
        for name, lines in sorted(self.files().items()):
            sha.update(name.encode())
            for line in lines:
                sha.update(line.encode())
                sha.update(b"\n")
        return sha.hexdigest()


def _line(record: Any) -> str:
    data = {
        key: format_time(value) if isinstance(value, datetime) else value
        for key, value in asdict(record).items()
    }
    return json.dumps(data, separators=(", ", ": "))


def write_truth(truth: Truth, run_dir: Path) -> Path:
    """Write the truth files into ``run_dir/truth/``; returns that folder."""
    folder = Path(run_dir) / "truth"
    folder.mkdir(parents=True, exist_ok=True)
    for name, lines in truth.files().items():
        text = "".join(line + "\n" for line in lines)
        (folder / name).write_text(text, encoding="utf-8")
    return folder


def stationary_runs(
    points: Sequence[tuple[float, float, float]], theta_mm: float
) -> list[tuple[int, int]]:
    """Maximal frame ranges (first, last), last > first, with every step <= theta (eq. 4)."""
    runs = []
    start: int | None = None
    for k in range(len(points) - 1):
        still = math.dist(points[k], points[k + 1]) <= theta_mm
        if still and start is None:
            start = k
        elif not still and start is not None:
            runs.append((start, k))
            start = None
    if start is not None:
        runs.append((start, len(points) - 1))
    return runs


def build_truth(
    track: Sequence[tuple[datetime, tuple[CraneSnapshot, ...], tuple[str, ...]]],
    handlings: Sequence[Handling],
    registrations: Sequence[Registration],
    samples: Sequence[WorkpieceSample],
    theta_mm: float,
) -> Truth:
    """The truth of a run from its per-frame crane track and its instants."""
    cranes = tuple(
        CraneSample(
            time,
            c.crane_id,
            c.bridge_x_mm,
            c.trolley_y_mm,
            c.tip_z_mm,
            c.tong_opening_mm,
            c.holding,
            doing,
        )
        for time, snapshot, doings in track
        for c, doing in zip(snapshot, doings, strict=True)
    )
    intervals, nones = _intervals(track, handlings, theta_mm)
    facts: list[Fact] = [
        WorkpieceRegistered(time=r.time, workpiece=r.workpiece, x=r.x, y=r.y, z=r.z)
        for r in registrations
    ]
    facts += [
        ActivityObserved(time=h.time, crane=h.crane, activity=h.activity, x=h.x, y=h.y, z=h.z)
        for h in handlings
    ]
    facts += nones
    facts.sort(key=lambda fact: fact.time)
    return Truth(
        tuple(_events(handlings, registrations)),
        tuple(facts),
        cranes,
        tuple(samples),
        tuple(intervals),
        tuple(handlings),
    )


def _events(
    handlings: Iterable[Handling], registrations: Iterable[Registration]
) -> list[DerivedEvent]:
    events = [
        DerivedEvent(type="Incoming", time=r.time, workpiece=r.workpiece, x=r.x, y=r.y, z=r.z)
        for r in registrations
    ]
    for h in handlings:
        kind: Literal["Grasp", "Release"] = "Grasp" if h.activity == "grasp" else "Release"
        events.append(
            DerivedEvent(
                type=kind, time=h.time, crane=h.crane, workpiece=h.workpiece, x=h.x, y=h.y, z=h.z
            )
        )
        if h.dispatched:
            events.append(
                DerivedEvent(
                    type="Outgoing", time=h.time, workpiece=h.workpiece, x=h.x, y=h.y, z=h.z
                )
            )
    events.sort(key=lambda event: event.time)
    return events


def _intervals(
    track: Sequence[tuple[datetime, tuple[CraneSnapshot, ...], tuple[str, ...]]],
    handlings: Sequence[Handling],
    theta_mm: float,
) -> tuple[list[StationaryInterval], list[ActivityObserved]]:
    if not track:
        return [], []
    frame_of = {time: k for k, (time, _, _) in enumerate(track)}
    intervals: list[StationaryInterval] = []
    nones: list[ActivityObserved] = []
    for j, first in enumerate(track[0][1]):
        crane = first.crane_id
        points = [snapshot[j].representative_point for _, snapshot, _ in track]
        own = {frame_of[h.time]: h for h in handlings if h.crane == crane}
        covered = 0
        for a, b in stationary_runs(points, theta_mm):
            inside = [own[k] for k in range(a, b + 1) if k in own]
            if len(inside) > 1:
                when = format_time(track[a][0])
                raise TruthError(
                    f"{crane}: {len(inside)} handlings in one stationary interval at {when}"
                )
            covered += len(inside)
            closed = b < len(track) - 1
            doings = Counter(track[k][2][j] for k in range(a, b + 1))
            if inside:
                h = inside[0]
                intervals.append(
                    StationaryInterval(
                        crane,
                        track[a][0],
                        track[b][0],
                        h.activity,
                        h.time,
                        h.workpiece,
                        h.activity,
                        closed,
                    )
                )
                continue
            waiting = [
                (n, d) for d, n in doings.items() if d not in ("travel", "reach-in", "reach-out")
            ]
            cause = max(waiting)[1] if waiting else "travel"
            intervals.append(
                StationaryInterval(
                    crane, track[a][0], track[b][0], "none", None, None, cause, closed
                )
            )
            if closed:
                middle = (a + b) // 2
                x, y, z = points[middle]
                nones.append(
                    ActivityObserved(
                        time=track[middle][0], crane=crane, activity="none", x=x, y=y, z=z
                    )
                )
        if covered != len(own):
            raise TruthError(f"{crane}: a handling happened while the crane was moving")
    intervals.sort(key=lambda interval: (interval.start, interval.crane))
    return intervals, nones
