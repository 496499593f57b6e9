"""Recovery suggestions: ranked corrections for a crane in Error, each with its evidence.

A crane falls into ``Error`` (DESIGN.md "FSM semantics") when a grasp or release primitive does
not fit its state: a grasp with no placed workpiece within delta, a grasp while Holding, a
release while Idle, or an operator's manual Fail. Each cause has a few explanations, and each
explanation is one ``RecoverIdle`` or ``RecoverHolding`` command, so an operator confirms a
suggestion instead of investigating. For the crane's last handling primitive h (the failing
one, or a later one seen while in Error) at point p, with the classifier's confidence c:

    held before   h        hypothesis          correction                           weight
    nothing       grasp    nearest-workpiece   RecoverHolding W nearest to p        c L(d_W)
    nothing       grasp    false-detection     RecoverIdle                          (1-c) F
    nothing       grasp    misread-release     RecoverIdle                          (1-c) M
    nothing       release  missed-grasp        RecoverIdle                          c
    nothing       release  false-detection     RecoverIdle                          (1-c) F
    nothing       release  misread-grasp       RecoverHolding W nearest to p        (1-c) M L(d_W)
    W0            grasp    missed-release      RecoverIdle, W0 down at the stop before h  c R
    W0            grasp    misread-release     RecoverIdle, W0 down at p            (1-c) M
    W0            grasp    false-detection     RecoverHolding W0                    (1-c) F
    W0            release  release             RecoverIdle, W0 down at p            c
    W0            release  false-detection     RecoverHolding W0                    (1-c) F
    (manual Fail, no primitive since)  before-fail  back to the state before     1
                                       put-down     RecoverIdle, W0 down where the crane is  P

``L(d) = exp(-d^2 / (2 delta^2))`` is how plausible it is that localization put a workpiece d
mm from where the crane took it (delta, Algorithm 1's grasp radius, is the error the site
tolerates). For a workpiece lying in a furnace, the forging station or the exit, d is the
distance to that region, less ``REACH_MM`` (0 inside it or within reach): the cameras see only
a furnace's door, so where a piece lies inside is a guess (``Region.reach_point``), and a crane
that takes it out is seen standing before the door, metres from it. F and M
split a wrong label between "it was no handling at all" and "grasp and release swapped"; R
discounts ``missed-release``, which puts W0 right but leaves the crane Idle while it holds what
it just grasped (the FSM has no single command for "put W0 down there and hold W", so the
operator fails it again and recovers it holding W). An unknown confidence counts as 0.5. The
weights are priors to be measured on the twin (how often the first suggestion is right) and
tuned; a correction reached by two hypotheses adds their weights, and the scores returned are
the weights' shares (they sum to 1).

A "stop" is a stationary interval of the crane (eq. 4: every step under theta), found in its
telemetry, or a ``none`` primitive (perception proposes exactly those intervals). Suggestions
the FSM would refuse (``fsm.check``) are dropped, so each one is directly submittable.

Pure: no clock, no I/O. ``suggest`` takes a state and facts, so a simulation can score it
against the twin's truth as the API serves it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Literal, TypeAlias

from backend.domain.events import ActivityObserved, CraneFailed, CranePosition, CraneRecovered, Fact
from backend.domain.fsm import check
from backend.domain.site import REACH_MM, Site, Thresholds
from backend.domain.state import ShopState
from backend.domain.timestamps import format_time

Hypothesis: TypeAlias = Literal[
    "nearest-workpiece",
    "misread-grasp",
    "misread-release",
    "missed-grasp",
    "missed-release",
    "release",
    "false-detection",
    "before-fail",
    "put-down",
]

UNKNOWN_CONFIDENCE = 0.5
"""The confidence of a primitive that reports none."""
FALSE_DETECTION_SHARE = 0.7
"""F: of a wrong label, the share that was no handling at all (a stop read as grasp/release)."""
MISREAD_SHARE = 0.3
"""M: of a wrong label, the share where grasp and release were swapped."""
MISSED_RELEASE_DISCOUNT = 0.5
"""R: ``missed-release`` is only half the correction (the crane is left Idle, not Holding)."""
PUT_DOWN_WEIGHT = 0.3
"""P: after a manual Fail, that the operator failed it because it set its workpiece down."""
CANDIDATE_WORKPIECES = 3
"""How many nearest workpieces a grasp hypothesis offers."""
MIN_STOP_S = 3.0
"""The shortest telemetry stop counted (a few steps at ~1 FPS, as the proposal needs)."""
MAX_STOP_GAP_S = 3.0
"""A longer gap in telemetry ends a stop (the proposal's ``max_gap_s``)."""


@dataclass(frozen=True, slots=True)
class Recovery:
    """A ``/api/commands/recover`` body, less crane, reason and ``based_on``."""

    to: Literal["idle", "holding"]
    workpiece: str | None = None
    """For ``holding``: the workpiece the crane holds."""
    x: float | None = None
    """For ``idle``: where the held workpiece is put down (None: its last valid coordinates)."""
    y: float | None = None


@dataclass(frozen=True, slots=True)
class Suggestion:
    hypothesis: Hypothesis
    recovery: Recovery
    score: float
    """The suggestion's share of the weights (module docstring); the list's scores sum to 1."""
    summary: str
    """One line an operator reads: what happened, and the correction."""
    evidence: tuple[str, ...] = ()
    """What the hypothesis rests on, one observation a line."""
    distance_mm: float | None = None
    """For a workpiece taken up: its distance from the crane's stop (for one in a furnace, the
    forging station or the exit: the region's, beyond the crane's reach; module docstring)."""
    confidence: float | None = None
    """The confidence of the primitive the hypothesis is about, if it reported one."""


@dataclass(frozen=True, slots=True)
class Stop:
    """A stationary interval of the crane: where it stood (mean point) and when."""

    start: datetime
    end: datetime
    x: float
    y: float
    source: Literal["telemetry", "primitive"]


def stops(positions: Sequence[CranePosition], theta_mm: float) -> list[Stop]:
    """The crane's stationary intervals in its telemetry (eq. 4), at least ``MIN_STOP_S`` long.

    ``positions`` are one crane's, in any order; a run lasts while every step moves at most
    ``theta_mm`` and no gap exceeds ``MAX_STOP_GAP_S``.
    """
    ordered = sorted(positions, key=lambda p: p.time)
    found: list[Stop] = []
    run: list[CranePosition] = []

    def close_run() -> None:
        if len(run) > 1 and (run[-1].time - run[0].time).total_seconds() >= MIN_STOP_S:
            x = sum(p.x for p in run) / len(run)
            y = sum(p.y for p in run) / len(run)
            found.append(Stop(run[0].time, run[-1].time, x, y, "telemetry"))

    for position in ordered:
        if run:
            last = run[-1]
            gap_s = (position.time - last.time).total_seconds()
            step = math.hypot(position.x - last.x, position.y - last.y)
            if gap_s > MAX_STOP_GAP_S or step > theta_mm:
                close_run()
                run = []
        run.append(position)
    close_run()
    return found


@dataclass(slots=True)
class _Candidate:
    hypothesis: Hypothesis
    recovery: Recovery
    weight: float
    summary: str
    evidence: list[str] = field(default_factory=list)
    distance_mm: float | None = None
    confidence: float | None = None


def suggest(
    state: ShopState,
    facts: Iterable[Fact],
    crane: str,
    thresholds: Thresholds,
    positions: Iterable[CranePosition] = (),
    site: Site | None = None,
) -> list[Suggestion]:
    """Ranked corrections for ``crane`` if it is in Error in ``state``; else an empty list.

    ``facts`` are the log's facts up to ``state`` (any crane, any order; at least those since
    the held workpiece was taken up, or since the Fail); ``positions`` the crane's telemetry over
    the same span, if any; ``site`` the site's regions, for the distance to a workpiece inside a
    furnace, the forging station or the exit (module docstring). Ties rank by hypothesis, then
    workpiece id: the order is stable.
    """
    current = state.crane(crane)
    if current.status != "Error" or current.since is None:
        return []
    own = sorted(
        (f for f in facts if getattr(f, "crane", None) == crane), key=lambda fact: fact.time
    )
    telemetry = [p for p in positions if p.crane == crane]
    telemetry += [f for f in own if isinstance(f, CranePosition)]
    failing = _failing_fact(own, current.since)
    later = [
        f
        for f in own
        if isinstance(f, ActivityObserved) and f.activity != "none" and f.time > current.since
    ]
    # A manual Fail explains nothing by itself: only the primitives are hypotheses' material.
    handling = ([failing] if failing is not None else []) + later
    primitives = [f for f in handling if isinstance(f, ActivityObserved)]
    held = current.workpiece
    why = current.error or "unknown cause"

    context = [f"{crane} went into Error at {format_time(current.since)}: {why}"]
    if held is not None:
        context.append(f"{crane} held {held} when it failed (the coupling is suspended)")
    if len(primitives) > 1:
        context.append(
            f"{len(primitives) - 1} more handling primitive(s) since; the last one counts"
        )

    candidates: list[_Candidate]
    if primitives:
        candidates = _explain(state, own, telemetry, primitives[-1], held, thresholds, site)
    else:
        candidates = _manual(state, telemetry, held, crane)
    for candidate in candidates:
        candidate.evidence[:0] = context
    return _rank(state, crane, candidates)


def _failing_fact(own: Sequence[Fact], since: datetime) -> ActivityObserved | CraneFailed | None:
    """The fact that put the crane in Error: the last grasp, release or manual Fail at ``since``."""
    found: ActivityObserved | CraneFailed | None = None
    for fact in own:
        if fact.time > since:
            break
        if isinstance(fact, CraneFailed) or (
            isinstance(fact, ActivityObserved) and fact.activity != "none"
        ):
            found = fact
    return found


def _explain(
    state: ShopState,
    own: Sequence[Fact],
    telemetry: Sequence[CranePosition],
    primitive: ActivityObserved,
    held: str | None,
    thresholds: Thresholds,
    site: Site | None,
) -> list[_Candidate]:
    c = primitive.confidence if primitive.confidence is not None else UNKNOWN_CONFIDENCE
    wrong = 1.0 - c
    where = f"({primitive.x:.0f}, {primitive.y:.0f}) mm"
    seen = f"{primitive.activity} observed at {format_time(primitive.time)} at {where}, " + (
        f"confidence {primitive.confidence:.2f}"
        if primitive.confidence is not None
        else "no confidence reported"
    )
    out: list[_Candidate] = []

    def add(
        hypothesis: Hypothesis,
        recovery: Recovery,
        weight: float,
        summary: str,
        *evidence: str,
        distance_mm: float | None = None,
    ) -> None:
        out.append(
            _Candidate(
                hypothesis,
                recovery,
                weight,
                summary,
                [seen, *evidence],
                distance_mm,
                primitive.confidence,
            )
        )

    if held is None:
        nearest = _nearest_placed(state, primitive.x, primitive.y, site)
        if primitive.activity == "grasp":
            for piece, distance, inside in nearest:
                add(
                    "nearest-workpiece",
                    Recovery("holding", piece),
                    c * _plausible(distance, thresholds.delta_mm),
                    f"grasp missed: RecoverHolding {piece}, the nearest placed workpiece to the "
                    f"crane's last stationary point ({_how_far(distance, inside)})",
                    _whereabouts(piece, distance, inside)
                    if inside is not None
                    else f"{piece} is placed {distance:.0f} mm from that point, beyond the grasp "
                    f"radius delta = {thresholds.delta_mm:.0f} mm: its recorded place is off",
                    distance_mm=distance,
                )
            if not nearest:
                add(
                    "missed-grasp",
                    Recovery("idle"),
                    c * 0.5,
                    "unregistered workpiece: RecoverIdle, then register what the crane holds",
                    "no placed workpiece is registered: the crane took one the log never had",
                )
            add(
                "false-detection",
                Recovery("idle"),
                wrong * FALSE_DETECTION_SHARE,
                "the grasp was a false detection: RecoverIdle, back to the state before the Fail",
                "the crane was Idle before the Fail",
            )
            add(
                "misread-release",
                Recovery("idle"),
                wrong * MISREAD_SHARE,
                "the grasp was a misread release of nothing: RecoverIdle",
            )
        else:
            add(
                "missed-grasp",
                Recovery("idle"),
                c,
                "grasp missed earlier, this release is real: RecoverIdle (the crane is empty now)",
                "a release while Idle means the crane carried something the log never saw "
                "it take up; register it where it was released if it is not registered",
            )
            add(
                "false-detection",
                Recovery("idle"),
                wrong * FALSE_DETECTION_SHARE,
                "the release was a false detection: RecoverIdle, back to the state before the Fail",
                "the crane was Idle before the Fail",
            )
            for piece, distance, inside in nearest:
                add(
                    "misread-grasp",
                    Recovery("holding", piece),
                    wrong * MISREAD_SHARE * _plausible(distance, thresholds.delta_mm),
                    f"the release was a misread grasp: RecoverHolding {piece}, the nearest "
                    f"placed workpiece ({_how_far(distance, inside)})",
                    _whereabouts(piece, distance, inside)
                    if inside is not None
                    else f"{piece} is placed {distance:.0f} mm from the crane's stop",
                    distance_mm=distance,
                )
        return out

    x, y = primitive.x, primitive.y
    if primitive.activity == "release":
        add(
            "release",
            Recovery("idle", x=x, y=y),
            c,
            f"release: RecoverIdle putting {held} down at the crane's last stationary "
            f"position {where}",
            f"the release came while {held}'s crane was in Error",
        )
    else:
        earlier = _stop_before(state, own, telemetry, primitive, held, thresholds)
        if earlier is not None:
            stop_at = f"({earlier.x:.0f}, {earlier.y:.0f}) mm"
            add(
                "missed-release",
                Recovery("idle", x=earlier.x, y=earlier.y),
                c * MISSED_RELEASE_DISCOUNT,
                f"release missed: RecoverIdle putting {held} down at the crane's previous "
                f"stationary position {stop_at}",
                f"a grasp while Holding means {held} was put down unseen; the crane's last "
                f"stop before the grasp was at {stop_at} from {format_time(earlier.start)} to "
                f"{format_time(earlier.end)} ({earlier.source})",
                f"afterwards the crane holds what it grasped at {where}: mark it failed again "
                "and recover it holding that workpiece",
            )
        else:
            add(
                "missed-release",
                Recovery("idle"),
                c * MISSED_RELEASE_DISCOUNT,
                f"release missed: RecoverIdle putting {held} down at its last known place",
                f"a grasp while Holding means {held} was put down unseen; no stop of the crane "
                "is known between taking it up and this grasp",
            )
        add(
            "misread-release",
            Recovery("idle", x=x, y=y),
            wrong * MISREAD_SHARE,
            f"the grasp was a misread release: RecoverIdle putting {held} down at the crane's "
            f"current stationary position {where}",
        )
    add(
        "false-detection",
        Recovery("holding", held),
        wrong * FALSE_DETECTION_SHARE,
        f"the {primitive.activity} was a false detection: RecoverHolding {held}, back to the "
        "state before the Fail",
        f"the crane was Holding {held} before the Fail",
    )
    return out


def _manual(
    state: ShopState, telemetry: Sequence[CranePosition], held: str | None, crane: str
) -> list[_Candidate]:
    """A manual Fail with no handling primitive since: the operator knows best; offer undoing."""
    note = "a manual Fail, and no handling primitive since"
    if held is None:
        return [
            _Candidate(
                "before-fail",
                Recovery("idle"),
                1.0,
                "RecoverIdle, back to the state before the Fail",
                [note, "the crane was Idle before the Fail"],
            )
        ]
    out = [
        _Candidate(
            "before-fail",
            Recovery("holding", held),
            1.0,
            f"RecoverHolding {held}, back to the state before the Fail",
            [note, f"the crane was Holding {held} before the Fail"],
        )
    ]
    latest = max(telemetry, key=lambda p: p.time, default=None)
    current = state.crane(crane)
    x, y, source = None, None, ""
    if latest is not None:
        x, y, source = latest.x, latest.y, f"telemetry at {format_time(latest.time)}"
    elif current.x is not None and current.y is not None:
        x, y, source = current.x, current.y, "its last recorded position"
    if x is not None and y is not None:
        out.append(
            _Candidate(
                "put-down",
                Recovery("idle", x=x, y=y),
                PUT_DOWN_WEIGHT,
                f"RecoverIdle putting {held} down where the crane is, ({x:.0f}, {y:.0f}) mm",
                [note, f"the crane is at ({x:.0f}, {y:.0f}) mm ({source})"],
            )
        )
    return out


def _nearest_placed(
    state: ShopState, x: float, y: float, site: Site | None
) -> list[tuple[str, float, str | None]]:
    """The ``CANDIDATE_WORKPIECES`` Placed workpieces nearest to (x, y), ties by id: each with
    its distance and, for one lying in a furnace, the forging station or the exit, that
    region's name (the distance is then to the region: module docstring)."""
    ranked = []
    for piece in state.placed:
        at = state.active[piece]
        distance = math.hypot(at.x - x, at.y - y)
        region = site.region_at(at.x, at.y) if site is not None else None
        inside = None
        if region is not None and region.kind != "yard":
            reach = max(0.0, region.distance_mm(x, y) - REACH_MM)
            distance, inside = min(distance, reach), region.name
        ranked.append((distance, piece, inside))
    ranked.sort(key=lambda entry: (entry[0], entry[1]))
    return [(piece, distance, inside) for distance, piece, inside in ranked[:CANDIDATE_WORKPIECES]]


def _how_far(distance: float, region: str | None) -> str:
    if region is None:
        return f"{distance:.0f} mm"
    return f"in {region}" if distance == 0 else f"in {region}, {distance:.0f} mm beyond reach"


def _whereabouts(piece: str, distance: float, region: str) -> str:
    reach = (
        "within the crane's reach"
        if distance == 0
        else f"{distance:.0f} mm beyond the crane's reach"
    )
    return (
        f"{piece} lies in {region}, {reach} from that point: the cameras see only its door, so "
        "where inside it lies is a guess and its recorded place may be metres off"
    )


def _plausible(distance_mm: float, delta_mm: float) -> float:
    """L(d): a Gaussian in the localization error, with delta as its standard deviation."""
    return math.exp(-0.5 * (distance_mm / delta_mm) ** 2)


def _stop_before(
    state: ShopState,
    own: Sequence[Fact],
    telemetry: Sequence[CranePosition],
    primitive: ActivityObserved,
    held: str,
    thresholds: Thresholds,
) -> Stop | None:
    """The crane's last stop after it took ``held`` up and before ``primitive``, away from it.

    A stop within delta of the primitive's point is the primitive's own interval, not an
    earlier one; a ``none`` primitive is a stop perception proposed and classified.
    """
    piece = state.piece(held)
    taken = piece.since if piece is not None else None
    candidates = stops(telemetry, thresholds.theta_mm)
    candidates += [
        Stop(f.time, f.time, f.x, f.y, "primitive")
        for f in own
        if isinstance(f, ActivityObserved) and f.activity == "none"
    ]
    earlier = [
        s
        for s in candidates
        if s.end < primitive.time
        and (taken is None or s.start > taken)
        and math.hypot(s.x - primitive.x, s.y - primitive.y) > thresholds.delta_mm
    ]
    return max(earlier, key=lambda s: s.end, default=None)


def _rank(state: ShopState, crane: str, candidates: list[_Candidate]) -> list[Suggestion]:
    """Merge candidates with the same correction, drop what the FSM refuses, normalise, rank."""
    merged: dict[Recovery, _Candidate] = {}
    for candidate in candidates:
        if _refused(state, crane, candidate.recovery):
            continue
        same = merged.get(candidate.recovery)
        if same is None:
            merged[candidate.recovery] = candidate
            continue
        first, second = (same, candidate) if same.weight >= candidate.weight else (candidate, same)
        first.evidence.append(f"also consistent with: {second.summary}")
        first.weight += second.weight
        merged[candidate.recovery] = first
    total = sum(c.weight for c in merged.values())
    ordered = sorted(
        merged.values(),
        key=lambda c: (-c.weight, c.hypothesis, c.recovery.workpiece or ""),
    )
    return [
        Suggestion(
            hypothesis=c.hypothesis,
            recovery=c.recovery,
            score=c.weight / total if total > 0 else 1.0 / len(ordered),
            summary=c.summary,
            evidence=tuple(c.evidence),
            distance_mm=c.distance_mm,
            confidence=c.confidence,
        )
        for c in ordered
    ]


def _refused(state: ShopState, crane: str, recovery: Recovery) -> bool:
    at = state.crane(crane).since or state.at
    assert at is not None  # a crane in Error has a since
    fact = CraneRecovered(
        time=at,
        crane=crane,
        to=recovery.to,
        workpiece=recovery.workpiece,
        x=recovery.x,
        y=recovery.y,
    )
    return check(state, fact) is not None
