"""The twin's operator: every Fail corrected from the truth, as the paper's validation did.

The paper's online validation (section 4.3) resolved each of its 34 Fails by hand, producing 19
``RecoverIdle`` and 15 ``RecoverHolding`` events, and scored those as ``Release`` and ``Grasp``.
Without that, one misclassified primitive leaves a crane in Error for the rest of the day and
every later event is lost, so the EDA of an uncorrected run measures the first mistake only.
``corrected_fold`` is the same protocol made exact on the twin: the facts are folded by the real
FSM and, ``delay_s`` after each Fail that put a crane into Error, an operator who looks at the
crane (the truth's ``cranes.jsonl``) records the correction an operator in the browser would:

- the crane is really holding a workpiece the shop knows: ``RecoverHolding`` that workpiece;
- otherwise ``RecoverIdle``; if the FSM had the crane coupled to a workpiece, it is put down
  where the truth has it resting (``workpieces.jsonl``), else left where it was last carried.

The correction is a ``CraneRecovered`` fact at the instant the operator acts (the Fail's time
plus ``delay_s``), folded like any other, so the Recover events it derives carry that time and
are scored (and penalised when late) like everything else. Beside each correction the fold keeps
what the API's recovery suggestions offered at that instant (``SuggestionCheck``), so the share
of Errors whose first suggestion is the right one is measured on the twin (issue 6 item 4).
Pure: the truth comes in as records.
"""

from __future__ import annotations

import bisect
import heapq
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any

from backend.domain.events import CranePosition, CraneRecovered, Fact, keyed_event_id
from backend.domain.fsm import Rejected, ShopState, apply
from backend.domain.projection import FoldResult, Rejection, canonical_order
from backend.domain.site import Site
from backend.domain.state import load_of
from backend.domain.suggestions import Recovery, suggest
from backend.domain.timestamps import parse_time

DEFAULT_DELAY_S = 15.0
"""How long the twin's operator takes to notice an Error, look at the crane and click: a guess
at a quick operator (the paper does not say), kept small so the EDA measures perception."""
OPERATOR = "twin-operator"


@dataclass(frozen=True)
class _Timeline:
    """One entity's truth records in time order, looked up by "the latest at or before t"."""

    times: list[datetime] = field(default_factory=list)
    records: list[Mapping[str, Any]] = field(default_factory=list)

    def at(self, instant: datetime) -> Mapping[str, Any] | None:
        index = bisect.bisect_right(self.times, instant) - 1
        return self.records[index] if index >= 0 else None


class TrueShop:
    """What an operator sees on the floor: each crane's load and each workpiece's place."""

    def __init__(
        self,
        cranes: Iterable[Mapping[str, Any]],
        workpieces: Iterable[Mapping[str, Any]],
    ) -> None:
        self._cranes = _timelines(cranes, "crane")
        self._pieces = _timelines(workpieces, "workpiece")

    def holding(self, crane: str, instant: datetime) -> str | None:
        """The workpiece ``crane`` really holds at ``instant``, if any."""
        record = self._cranes.get(crane, _Timeline()).at(instant)
        held = record.get("holding") if record is not None else None
        return str(held) if held is not None else None

    def resting_place(self, workpiece: str, instant: datetime) -> tuple[float, float] | None:
        """Where ``workpiece`` really rests at ``instant`` (None unless it is placed)."""
        record = self._pieces.get(workpiece, _Timeline()).at(instant)
        if record is None or record.get("state") != "placed":
            return None
        return float(record["x"]), float(record["y"])


def _timelines(records: Iterable[Mapping[str, Any]], key: str) -> dict[str, _Timeline]:
    out: dict[str, _Timeline] = {}
    for record in records:
        timeline = out.setdefault(str(record[key]), _Timeline())
        time = parse_time(str(record["time"]))
        if timeline.times and time < timeline.times[-1]:
            raise ValueError(f"{key} {record[key]}: truth record at {record['time']} out of order")
        timeline.times.append(time)
        timeline.records.append(record)
    return out


@dataclass(frozen=True)
class SuggestionCheck:
    """What the API would have suggested for one Error, against what the truth says is right."""

    correction: CraneRecovered
    """The operator's correction, from the truth."""
    ranked: tuple[Recovery, ...]
    """The suggestions' corrections, best first (``backend.domain.suggestions.suggest``)."""
    site: Site

    @property
    def rank(self) -> int | None:
        """1 if the first suggestion is right, 2 if the second is, ...; None if none is."""
        for index, recovery in enumerate(self.ranked, start=1):
            if agrees(recovery, self.correction, self.site):
                return index
        return None


def agrees(recovery: Recovery, correction: CraneRecovered, site: Site) -> bool:
    """Whether confirming ``recovery`` records what ``correction`` does: the same state and
    workpiece; for a put-down, a place no more than delta from the true one (the grasp radius:
    the shop cannot tell two places that close apart) or in the same furnace, forging station
    or exit (inside one, where the piece lies is the furnace's business, and the cameras see
    only its door), or no place on either side."""
    if recovery.to != correction.to:
        return False
    if correction.to == "holding":
        return recovery.workpiece == correction.workpiece
    if correction.x is None or correction.y is None:
        return recovery.x is None
    if recovery.x is None or recovery.y is None:
        return False
    if math.hypot(recovery.x - correction.x, recovery.y - correction.y) <= site.thresholds.delta_mm:
        return True
    there = site.region_at(correction.x, correction.y)
    return (
        there is not None
        and there.kind != "yard"
        and site.region_at(recovery.x, recovery.y) == there
    )


@dataclass
class CorrectedFold:
    result: FoldResult
    corrections: list[CraneRecovered]
    """The operator's facts, in the order they were folded."""
    suggestions: list[SuggestionCheck] = field(default_factory=list)
    """For each correction, what the suggestions offered at that instant."""


def correction(
    state: ShopState, crane: str, instant: datetime, truth: TrueShop, site: Site
) -> CraneRecovered:
    """The operator's recovery of ``crane`` (in Error in ``state``) at ``instant``."""
    fsm_crane = state.crane(crane)
    held = truth.holding(crane, instant)
    fact_id = keyed_event_id(site.name, crane, "CraneRecovered", instant)
    reason = "corrected from what the crane is really doing (sim evaluate)"
    if held is not None and held in state.active:
        piece = state.active[held]
        carried_elsewhere = piece.status == "Carried" and piece.crane != crane
        other_load = fsm_crane.workpiece not in (None, held)
        if not carried_elsewhere and not other_load:
            return CraneRecovered(
                id=fact_id,
                time=instant,
                crane=crane,
                to="holding",
                workpiece=held,
                reason=reason,
                by=OPERATOR,
            )
    place = None
    if fsm_crane.workpiece is not None:
        place = truth.resting_place(fsm_crane.workpiece, instant)
    return CraneRecovered(
        id=fact_id,
        time=instant,
        crane=crane,
        to="idle",
        x=place[0] if place is not None else None,
        y=place[1] if place is not None else None,
        reason=reason,
        by=OPERATOR,
    )


def corrected_fold(
    facts: Sequence[Fact],
    site: Site,
    truth: TrueShop,
    delay_s: float = DEFAULT_DELAY_S,
    telemetry: Sequence[CranePosition] = (),
    until: datetime | None = None,
    seen_when_recorded: bool = False,
) -> CorrectedFold:
    """Fold ``facts`` (in canonical order) with the operator's corrections (module docstring),
    only those at or before ``until`` if it is given (the shop as it stood then). The operator
    acts ``delay_s`` after a Fail's instant, or with ``seen_when_recorded`` after its fact was
    recorded, if later (live, a Fail shows only once its fact is committed).

    One correction per Error episode: the Fails a crane keeps raising while it waits for the
    operator derive events but schedule nothing more. A correction is folded after every fact
    of the same instant. Before each, the recovery suggestions are asked for as the API would
    (the facts folded so far, the crane's ``telemetry`` up to then) and kept beside it.
    """
    if delay_s < 0:
        raise ValueError(f"the operator's delay cannot be negative, got {delay_s}")
    delay = timedelta(seconds=delay_s)
    queue: list[tuple[datetime, int, Fact | str]] = [
        (fact.time, i, fact) for i, fact in enumerate(facts)
    ]
    heapq.heapify(queue)
    sequence = len(facts)
    state = ShopState.initial(site)
    result = FoldResult(state)
    corrections: list[CraneRecovered] = []
    checks: list[SuggestionCheck] = []
    waiting: set[str] = set()
    folded: list[Fact] = []
    tracks: dict[str, list[CranePosition]] = {}
    for position in sorted(telemetry, key=lambda p: p.time):
        tracks.setdefault(position.crane, []).append(position)
    track_times = {crane: [p.time for p in track] for crane, track in tracks.items()}
    while queue:
        instant, _, item = heapq.heappop(queue)
        if until is not None and instant > until:
            break
        if isinstance(item, str):
            waiting.discard(item)
            if state.crane(item).status != "Error":
                continue
            in_error = item
            item = correction(state, in_error, instant, truth, site)
            corrections.append(item)
            track = tracks.get(in_error, [])
            seen = track[: bisect.bisect_right(track_times.get(in_error, []), instant)]
            offered = suggest(state, folded, in_error, site.thresholds, seen, site)
            checks.append(SuggestionCheck(item, tuple(s.recovery for s in offered), site))
        try:
            derived = apply(state, item, site)
        except Rejected as exc:
            result.rejections.append(Rejection(item, str(exc)))
            continue
        folded.append(item)
        result.derived.extend(derived)
        for event in derived:
            crane = event.crane
            if event.type == "Fail" and crane is not None and crane not in waiting:
                waiting.add(crane)
                shown = event.time
                if seen_when_recorded and item.recorded is not None:
                    shown = max(shown, item.recorded)
                heapq.heappush(queue, (shown + delay, sequence, crane))
                sequence += 1
    return CorrectedFold(result, corrections, checks)


@dataclass
class OperatedLoads:
    """What a crane holds in the store that the twin's operator keeps, as the pipeline asks
    it while it runs (``workers.pipeline.LoadSource``): the MES registrations and the facts the
    pipeline has emitted so far, folded with the corrections due by then, each ``delay_s``
    after its Fail's fact was recorded. An operator's correction thus reaches the pipeline's
    load as it would through the live store."""

    site: Site
    truth: TrueShop
    registered: Sequence[Fact]
    emitted: Callable[[], Sequence[Fact]]
    """The pipeline's facts so far (the sink's), each ``recorded`` when it was decided."""
    delay_s: float = DEFAULT_DELAY_S

    def holding(self, crane: str, now: datetime, after: datetime | None = None) -> bool | None:
        """(``after`` is moot: the pipeline's facts are all here as soon as it emits them.)"""
        facts = canonical_order([*(f for f in self.registered if f.time <= now), *self.emitted()])
        fold = corrected_fold(
            facts, self.site, self.truth, self.delay_s, until=now, seen_when_recorded=True
        )
        return load_of(fold.result.state.crane(crane).status)
