"""Analytics from the projection: residences (the paper's Fig. 12), transits, crane utilization.

``timeline`` folds recorded facts through the FSM (Table 1, Algorithm 1) exactly as the
projection does and watches every state change the derived events cause:

- a **residence** is one stretch of a workpiece being Placed: from ``Incoming``, ``Release`` or
  a ``RecoverIdle`` that put it down, to the ``Grasp``/``RecoverHolding`` that took it up or
  the ``Outgoing`` that took it out of the shop. Its region is the site's region at the place
  it rested (``Site.region_at``: the smallest polygon, so a furnace wins over the yard). A
  workpiece still resting at the analysed instant has an open residence (``end`` is None).
- a **transit** is the stretch between two residences (Carried): from the take-up to the
  put-down, with the crane that carried it; open while it is still carried.
- a crane's **status spans**: Idle, Holding, Error, each from the event that entered it.

``utilization`` measures each crane over reporting periods (``backend.domain.periods``). The
time of a period is split, without overlap or gap, into:

- ``holding_s``: the crane in Holding (a workpiece hangs on it; the paper's "active" time:
  2.75 h for 300 operations is about 66 s per grasp-release cycle, a carry);
- ``moving_empty_s``: the crane Idle but travelling, by its telemetry: between two consecutive
  positions at most ``max_gap_s`` apart whose xy speed is at least ``moving_mm_s`` (an empty
  run to the next pick-up, or back to parking). Without telemetry this is 0; a gap in the
  telemetry longer than ``max_gap_s`` counts as standing still, since nothing says it moved;
- ``idle_s``: the crane Idle and standing (parked, waiting);
- ``error_s``: the crane in Error, where the FSM does not know what it does.

``busy_s`` is ``holding_s + moving_empty_s``: the time the crane was doing handling work,
loaded or on its way to it; ``utilization`` is ``busy_s`` over the period's length. Handling
``operations`` are the paper's count: ``Grasp`` plus ``Release`` events. ``RecoverIdle`` and
``RecoverHolding`` (an operator's correction standing in for a missed release or grasp) are
``recoveries``, counted apart so a badly perceiving camera cannot look like a busy crane, and
``Fail`` events are ``fails``. An event at a boundary counts in the period it starts.

Pure: facts and telemetry in, values out; no clock (the analysed instant is ``until``).
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from itertools import pairwise

from backend.domain.events import CranePosition, DerivedType, Fact
from backend.domain.fsm import Rejected, apply
from backend.domain.periods import Period
from backend.domain.site import Site
from backend.domain.state import CraneStatus, ShopState, WorkpieceState

DEFAULT_MOVING_MM_S = 200.0
"""Slower than this between two positions is standing: above the drift of a parked crane's
localization (about 0.3 m of noise per fix at 1 FPS is smoothed by tracking), below a crane's
creep speed when it approaches a pick-up."""
DEFAULT_MAX_GAP_S = 10.0
"""Telemetry comes at about 1 FPS: two positions further apart than this are a gap, not a move."""

_DAWN = datetime.min.replace(tzinfo=UTC)
HANDLING: frozenset[DerivedType] = frozenset({"Grasp", "Release"})
RECOVERIES: frozenset[DerivedType] = frozenset({"RecoverIdle", "RecoverHolding"})


@dataclass(frozen=True, slots=True)
class Residence:
    """A workpiece resting at one place, in one region, from ``start`` to ``end``."""

    workpiece: str
    region: str | None
    region_kind: str | None
    x_mm: float
    y_mm: float
    start: datetime
    end: datetime | None
    """None: still resting at the analysed instant."""
    ended_by: DerivedType | None = None
    """``Grasp``, ``RecoverHolding`` or ``Outgoing``; None while open."""

    def duration_s(self, until: datetime) -> float:
        """From start to end, or to ``until`` while still resting."""
        return ((self.end or until) - self.start).total_seconds()

    def within_s(self, since: datetime, until: datetime) -> float:
        """The part of the residence inside ``[since, until]``."""
        return _overlap_s(self.start, self.end or until, since, until)


@dataclass(frozen=True, slots=True)
class Transit:
    """A workpiece carried from one residence to the next."""

    workpiece: str
    crane: str | None
    from_region: str | None
    to_region: str | None
    """None while still carried, or when it was carried out of the shop."""
    start: datetime
    end: datetime | None

    def duration_s(self, until: datetime) -> float:
        return ((self.end or until) - self.start).total_seconds()


@dataclass(frozen=True, slots=True)
class StatusSpan:
    """A crane in one status; ``start`` None: since before the facts folded say."""

    crane: str
    status: CraneStatus
    start: datetime | None
    end: datetime | None
    """None: still in it at the analysed instant."""


@dataclass(frozen=True, slots=True)
class Handling:
    """One derived event of a crane that utilization counts."""

    crane: str
    type: DerivedType
    time: datetime
    workpiece: str | None = None


@dataclass(slots=True)
class Timeline:
    """Everything ``timeline`` saw, up to the analysed instant ``at``."""

    at: datetime
    residences: list[Residence] = field(default_factory=list)
    transits: list[Transit] = field(default_factory=list)
    spans: list[StatusSpan] = field(default_factory=list)
    handlings: list[Handling] = field(default_factory=list)

    def residences_between(self, since: datetime, until: datetime) -> list[Residence]:
        """Residences that overlap ``[since, until]`` (one of no length inside it included),
        by start, then workpiece."""
        found = [r for r in self.residences if _touches(r.start, r.end, since, until)]
        return sorted(found, key=lambda r: (r.start, r.workpiece))

    def transits_between(self, since: datetime, until: datetime) -> list[Transit]:
        found = [t for t in self.transits if _touches(t.start, t.end, since, until)]
        return sorted(found, key=lambda t: (t.start, t.workpiece))


@dataclass(frozen=True, slots=True)
class CraneUtilization:
    """One crane over one period (see the module docstring for each quantity)."""

    crane: str
    period: Period
    grasps: int
    releases: int
    recoveries: int
    fails: int
    holding_s: float
    moving_empty_s: float
    idle_s: float
    error_s: float
    telemetry_samples: int

    @property
    def operations(self) -> int:
        return self.grasps + self.releases

    @property
    def busy_s(self) -> float:
        return self.holding_s + self.moving_empty_s

    @property
    def utilization(self) -> float:
        """Busy time over the period's length (0 for a period of no length)."""
        length = self.period.length_s
        return self.busy_s / length if length > 0 else 0.0


class _Recorder:
    """Folds facts and turns each change of a crane's or a workpiece's status into intervals."""

    def __init__(self, state: ShopState, site: Site, until: datetime) -> None:
        self.state, self.site = state, site
        self.result = Timeline(at=until)
        self.resting: dict[str, Residence] = {}
        self.carried: dict[str, Transit] = {}
        self.last_region: dict[str, str | None] = {}
        self.status: dict[str, tuple[CraneStatus, datetime | None]] = {}
        for crane_id in site.crane_ids:
            crane = state.crane(crane_id)
            self.status[crane_id] = (crane.status, crane.since)
        for piece_id, piece in state.active.items():
            if piece.status == "Placed":
                self.resting[piece_id] = self._residence(piece_id, piece)
            else:
                # Carried already: where it came from is before the facts folded here.
                self.carried[piece_id] = Transit(
                    piece_id, piece.crane, None, None, piece.since, None
                )

    def _residence(self, piece_id: str, piece: WorkpieceState) -> Residence:
        region = self.site.region_at(piece.x, piece.y)
        return Residence(
            piece_id,
            region.name if region is not None else None,
            region.kind if region is not None else None,
            piece.x,
            piece.y,
            piece.since,
            None,
        )

    def feed(self, fact: Fact) -> None:
        try:
            derived = apply(self.state, fact, self.site)
        except Rejected:
            return  # the projection skips it too: it changed nothing
        cranes: dict[str, None] = {}
        pieces: dict[str, DerivedType] = {}
        for event in derived:
            if event.crane is not None:
                cranes[event.crane] = None
                if event.type in HANDLING or event.type in RECOVERIES or event.type == "Fail":
                    self.result.handlings.append(
                        Handling(event.crane, event.type, event.time, event.workpiece)
                    )
            if event.workpiece is not None and event.type not in ("None", "Fail"):
                pieces.setdefault(event.workpiece, event.type)
        for crane_id in cranes:
            self._crane_now(crane_id, fact.time)
        for piece_id, cause in pieces.items():
            self._piece_now(piece_id, cause, fact.time)

    def _crane_now(self, crane_id: str, time: datetime) -> None:
        crane = self.state.crane(crane_id)
        status, since = self.status.get(crane_id, ("Idle", None))
        if crane.status == status:
            return
        self.result.spans.append(StatusSpan(crane_id, status, since, time))
        self.status[crane_id] = (crane.status, time)

    def _piece_now(self, piece_id: str, cause: DerivedType, time: datetime) -> None:
        piece = self.state.piece(piece_id)
        if piece is None:
            return
        resting = self.resting.get(piece_id)
        if piece.status == "Placed":
            if resting is not None and resting.start == piece.since:
                return
            if resting is not None:  # put down elsewhere without being carried: close it
                self._close_residence(piece_id, resting, time, cause)
            placed = self._residence(piece_id, piece)
            transit = self.carried.pop(piece_id, None)
            if transit is not None:
                self.result.transits.append(_ended(transit, placed.region, time))
            self.resting[piece_id] = placed
            return
        if resting is not None:
            self._close_residence(piece_id, resting, time, cause)
        if piece.status == "Carried":
            transit = self.carried.get(piece_id)
            if transit is None:
                self.carried[piece_id] = Transit(
                    piece_id, piece.crane, self.last_region.get(piece_id), None, time, None
                )
            elif transit.crane != piece.crane:
                self.carried[piece_id] = Transit(
                    piece_id, piece.crane, transit.from_region, None, transit.start, None
                )
            return
        # Terminated while carried: put down in the exit region (a release or a recovery
        # there), or taken out of the shop some other way (no region to name).
        transit = self.carried.pop(piece_id, None)
        if transit is not None:
            region = None
            if cause in ("Release", "RecoverIdle"):
                found = self.site.region_at(piece.x, piece.y)
                region = found.name if found is not None else None
            self.result.transits.append(_ended(transit, region, time))

    def _close_residence(
        self, piece_id: str, resting: Residence, time: datetime, cause: DerivedType
    ) -> None:
        piece = self.state.piece(piece_id)
        ended_by: DerivedType = (
            "Outgoing" if piece is not None and piece.status == "Terminated" else cause
        )
        self.result.residences.append(
            Residence(
                resting.workpiece,
                resting.region,
                resting.region_kind,
                resting.x_mm,
                resting.y_mm,
                resting.start,
                time,
                ended_by,
            )
        )
        self.last_region[piece_id] = resting.region
        del self.resting[piece_id]

    def finish(self) -> Timeline:
        result = self.result
        result.residences.extend(self.resting.values())
        result.transits.extend(self.carried.values())
        for crane_id, (status, since) in self.status.items():
            result.spans.append(StatusSpan(crane_id, status, since, None))
        result.residences.sort(key=lambda r: (r.start, r.workpiece))
        result.transits.sort(key=lambda t: (t.start, t.workpiece))
        result.spans.sort(key=lambda s: (s.crane, s.start or _DAWN))
        return result


def _ended(transit: Transit, to_region: str | None, time: datetime) -> Transit:
    return Transit(
        transit.workpiece, transit.crane, transit.from_region, to_region, transit.start, time
    )


def timeline(
    facts: Iterable[Fact],
    site: Site,
    until: datetime,
    initial: ShopState | None = None,
) -> Timeline:
    """Fold ``facts`` (canonical order, as ``projection.fold`` takes them) up to ``until``.

    ``initial`` is a state to start from (a projection snapshot): its Placed workpieces start
    open residences at their ``since``, its cranes their status at theirs. It is not modified.
    """
    state = initial.copy() if initial is not None else ShopState.initial(site)
    recorder = _Recorder(state, site, until)
    for fact in facts:
        if fact.time <= until:
            recorder.feed(fact)
    return recorder.finish()


def utilization(
    line: Timeline,
    periods: Sequence[Period],
    cranes: Sequence[str],
    positions: Mapping[str, Sequence[CranePosition]] | None = None,
    moving_mm_s: float = DEFAULT_MOVING_MM_S,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
) -> list[CraneUtilization]:
    """Each crane over each period (periods in the outer order, cranes in the given order).

    ``positions`` are each crane's telemetry in time order (only what overlaps the periods
    matters); without it nobody is ever ``moving_empty``.
    """
    found: list[CraneUtilization] = []
    tracks = positions or {}
    for crane_id in cranes:
        spans = [s for s in line.spans if s.crane == crane_id]
        idle = [(s.start, s.end or line.at) for s in spans if s.status == "Idle"]
        track = list(tracks.get(crane_id, ()))
        moving = _intersect(_moving_spans(track, moving_mm_s, max_gap_s), idle)
        moving_starts = [start for start, _ in moving]
        sample_times = [p.time for p in track]
        events = [h for h in line.handlings if h.crane == crane_id]
        for period in periods:
            seconds: dict[CraneStatus, float] = {"Idle": 0.0, "Holding": 0.0, "Error": 0.0}
            for span in spans:
                start = span.start if span.start is not None else period.start
                seconds[span.status] += _overlap_s(
                    start, span.end or line.at, period.start, period.end
                )
            moving_s = _clipped_sum(moving, moving_starts, period.start, period.end)
            inside = [h for h in events if _counts_in(h.time, period, line.at)]
            found.append(
                CraneUtilization(
                    crane=crane_id,
                    period=period,
                    grasps=sum(1 for h in inside if h.type == "Grasp"),
                    releases=sum(1 for h in inside if h.type == "Release"),
                    recoveries=sum(1 for h in inside if h.type in RECOVERIES),
                    fails=sum(1 for h in inside if h.type == "Fail"),
                    holding_s=seconds["Holding"],
                    moving_empty_s=moving_s,
                    idle_s=max(0.0, seconds["Idle"] - moving_s),
                    error_s=seconds["Error"],
                    telemetry_samples=bisect.bisect_right(sample_times, period.end)
                    - bisect.bisect_left(sample_times, period.start),
                )
            )
    found.sort(key=lambda u: (u.period.start, cranes.index(u.crane)))
    return found


def _counts_in(time: datetime, period: Period, at: datetime) -> bool:
    # Half-open periods, so an event on a shift boundary counts once; the window's own end
    # (the analysed instant) is closed, so an event exactly there is not lost.
    return period.start <= time < period.end or time == period.end == at


def _moving_spans(
    track: Sequence[CranePosition], moving_mm_s: float, max_gap_s: float
) -> list[tuple[datetime, datetime]]:
    """Merged, sorted spans between consecutive positions that show the crane travelling."""
    spans: list[tuple[datetime, datetime]] = []
    for before, after in pairwise(track):
        dt = (after.time - before.time).total_seconds()
        if dt <= 0 or dt > max_gap_s:
            continue
        distance = ((after.x - before.x) ** 2 + (after.y - before.y) ** 2) ** 0.5
        if distance / dt < moving_mm_s:
            continue
        if spans and spans[-1][1] >= before.time:
            spans[-1] = (spans[-1][0], after.time)
        else:
            spans.append((before.time, after.time))
    return spans


def _intersect(
    spans: list[tuple[datetime, datetime]],
    others: list[tuple[datetime | None, datetime]],
) -> list[tuple[datetime, datetime]]:
    """Where both sorted, non-overlapping span lists hold (a None start is open)."""
    found: list[tuple[datetime, datetime]] = []
    i = j = 0
    while i < len(spans) and j < len(others):
        start_a, end_a = spans[i]
        start_b, end_b = others[j]
        start = start_a if start_b is None else max(start_a, start_b)
        end = min(end_a, end_b)
        if start < end:
            found.append((start, end))
        if end_a <= end_b:
            i += 1
        else:
            j += 1
    return found


def _clipped_sum(
    spans: list[tuple[datetime, datetime]], starts: list[datetime], since: datetime, until: datetime
) -> float:
    # Spans are sorted and disjoint: the one before the first starting inside may reach in.
    first = max(bisect.bisect_left(starts, since) - 1, 0)
    total = 0.0
    for start, end in spans[first:]:
        if start >= until:
            break
        total += _overlap_s(start, end, since, until)
    return total


def _overlap_s(start: datetime, end: datetime, since: datetime, until: datetime) -> float:
    return max(0.0, (min(end, until) - max(start, since)).total_seconds())


def _touches(start: datetime, end: datetime | None, since: datetime, until: datetime) -> bool:
    if start > until:
        return False
    if end is None:
        return True
    return end > since or (start == end and start >= since)


def region_totals(
    residences: Sequence[Residence], since: datetime, until: datetime
) -> list[tuple[str, int, float]]:
    """(region, residences, seconds inside the window) per region, in order of first name;
    a place outside every region is ``outside``."""
    totals: dict[str, tuple[int, float]] = {}
    for residence in residences:
        name = residence.region or "outside"
        count, seconds = totals.get(name, (0, 0.0))
        totals[name] = (count + 1, seconds + residence.within_s(since, until))
    return [(name, count, seconds) for name, (count, seconds) in sorted(totals.items())]
