"""Validation metrics: detected derived events scored against annotated ground truth.

This is the paper's section 4.3 ("Online validation") made exact, for ``forgetrace evaluate``:

- **Event detection accuracy**, equation 12: ``EDA(Δt) = # matched pairs within Δt / |E_gt|``.
  A detected event matches a ground-truth event when their types and entities coincide and
  ``|t_dt - t_gt| <= Δt``; once matched, both are removed (one-to-one). As the paper applies it,
  ``RecoverIdle`` is scored as ``Release`` and ``RecoverHolding`` as ``Grasp``; ``None`` events
  are never scored. EDA is computed twice (Fig. 9): for cranes, keyed by (type, crane), over
  ``Grasp``, ``Release`` and - only when the truth annotates any - ``Fail``; and for workpieces,
  keyed by (type, workpiece), over ``Grasp``, ``Release``, ``Incoming`` and ``Outgoing``.
- **Localization error** at ``Release`` (Fig. 10): the xy distance in mm between a detected and
  a true ``Release`` of the same crane and workpiece, matched within the largest tolerance, with
  the share under 800 mm (the minimum workpiece length).
- **Detection latency** (Table 6, end to end): ``recorded - t_gt`` over the matched detections
  that carry ``recorded``.

Matching is a maximum one-to-one matching, computed per key by a greedy sweep in time order
(see ``match_on_line``). Everything here is pure: events in, small frozen result classes out;
times are compared as integer milliseconds so that a tolerance boundary is exact.

Edge cases, decided: with no truth events of a kind, EDA is 1.0 if nothing of that kind was
detected either and 0.0 otherwise (``EdaPoint.eda``); with no Release pairs, the localization
count is 0 and its mean, std and share are None (``null`` in JSON); with no matched detection
carrying ``recorded``, the latency is None.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal, TypeAlias

from backend.domain.events import DerivedEvent
from backend.domain.timestamps import to_ms

MIN_WORKPIECE_LENGTH_MM = 800.0
"""The paper's yardstick for a good localization: the shortest workpiece in the shop (Fig. 10)."""

DEFAULT_TOLERANCES_S: tuple[float, ...] = tuple(float(s) for s in range(61))
"""Δt from 0 to 60 s in steps of 1 s (DESIGN.md, ``forgetrace evaluate``)."""

EntityKind: TypeAlias = Literal["crane", "workpiece"]
MatchKey: TypeAlias = tuple[str, str]
"""What must coincide for two events to match: (scored type, entity id) for EDA, (crane,
workpiece) for the Release pairs of the localization error."""

_SCORED_AS: Mapping[str, str] = {"RecoverIdle": "Release", "RecoverHolding": "Grasp"}
_CRANE_TYPES = frozenset({"Grasp", "Release"})
_CRANE_TYPES_WITH_FAIL = frozenset({"Grasp", "Release", "Fail"})
_WORKPIECE_TYPES = frozenset({"Grasp", "Release", "Incoming", "Outgoing"})

# Rounding of the JSON report: EDA and shares to 1e-6, millimetres to the micrometre, seconds
# to the millisecond (the resolution of every time in the interchange files).
_FRACTION_DIGITS = 6
_MM_DIGITS = 3
_S_DIGITS = 3


def scored_type(event: DerivedEvent) -> str | None:
    """The type an event is scored as: recoveries as Release/Grasp, ``None`` not at all."""
    if event.type == "None":
        return None
    return _SCORED_AS.get(event.type, event.type)


def _tolerance_ms(tolerance_s: float) -> int:
    if not math.isfinite(tolerance_s) or tolerance_s < 0:
        raise ValueError(f"a tolerance must be a finite number of seconds >= 0, got {tolerance_s}")
    return round(tolerance_s * 1000)


# --- matching -----------------------------------------------------------------------------------


def match_on_line(
    truth_ms: Sequence[int], detected_ms: Sequence[int], tolerance_ms: int
) -> list[tuple[int, int]]:
    """A maximum one-to-one matching of instants with ``|t_dt - t_gt| <= tolerance_ms``.

    Returns (truth index, detected index) pairs, indices into the given sequences (which need
    not be sorted). The sweep: take the truth instants in time order; for each, skip the
    detections earlier than ``t_gt - tol`` and take the earliest remaining one if it is no later
    than ``t_gt + tol``.

    Why it is maximum (induction on the sweep): every window ``[t - tol, t + tol]`` has the
    same width, so windows in order of start are also in order of end. Let g be the earliest
    unprocessed truth instant.

    - A detection before ``start(g)`` is before the start of every later window too: it can
      never be matched, and skipping it for good loses nothing.
    - If the earliest remaining detection d lies after ``end(g)``, so do all others: g cannot
      be matched, and leaving it unmatched loses nothing.
    - Otherwise some maximum matching contains (g, d). Take any maximum matching M. If g and d
      are both free in M, M was not maximum. If only one of them is paired, re-pair it so that
      (g, d) replaces its pair. If M has (g, d') and (g', d), then ``d <= d'`` (d is the
      earliest remaining in g's window) and ``g <= g'`` (g is the earliest); (g', d) is valid,
      so ``start(g') <= d <= d'``, and ``d' <= end(g) <= end(g')``: (g', d') is valid too, and
      swapping to (g, d), (g', d') keeps the size.

    ``tests/unit/test_metrics.py`` checks the count against brute force on random inputs.
    """
    if tolerance_ms < 0:
        raise ValueError(f"the tolerance must be >= 0 ms, got {tolerance_ms}")
    truth_order = sorted(range(len(truth_ms)), key=lambda i: truth_ms[i])
    detected_order = sorted(range(len(detected_ms)), key=lambda j: detected_ms[j])
    pairs: list[tuple[int, int]] = []
    next_detected = 0
    for i in truth_order:
        start, end = truth_ms[i] - tolerance_ms, truth_ms[i] + tolerance_ms
        while (
            next_detected < len(detected_order)
            and detected_ms[detected_order[next_detected]] < start
        ):
            next_detected += 1
        if next_detected == len(detected_order):
            break
        j = detected_order[next_detected]
        if detected_ms[j] <= end:
            pairs.append((i, j))
            next_detected += 1
    return pairs


@dataclass(frozen=True, slots=True)
class _Scored:
    """One event as scored for one entity kind: its key, its instant and where it came from."""

    key: MatchKey
    time_ms: int
    index: int


def _scored(
    events: Sequence[DerivedEvent], kind: EntityKind, types: frozenset[str]
) -> list[_Scored]:
    scored = []
    for index, event in enumerate(events):
        scored_as = scored_type(event)
        entity = event.crane if kind == "crane" else event.workpiece
        if scored_as is None or scored_as not in types or entity is None:
            continue
        scored.append(_Scored((scored_as, entity), to_ms(event.time), index))
    return scored


def _release_pairs(events: Sequence[DerivedEvent]) -> list[_Scored]:
    """Releases keyed by crane and workpiece together (the localization pairs of Fig. 10)."""
    scored = []
    for index, event in enumerate(events):
        if scored_type(event) != "Release" or event.crane is None or event.workpiece is None:
            continue
        scored.append(_Scored((event.crane, event.workpiece), to_ms(event.time), index))
    return scored


@dataclass(frozen=True, slots=True)
class _KeyGroup:
    """The truth and detected events of one key, in time order: what ``match_on_line`` sees."""

    truth_ms: list[int]
    truth_index: list[int]
    detected_ms: list[int]
    detected_index: list[int]


def _key_groups(truth: Iterable[_Scored], detected: Iterable[_Scored]) -> list[_KeyGroup]:
    """One group per key present in the truth (detections of other keys can never match)."""
    truth_by_key: dict[MatchKey, list[_Scored]] = defaultdict(list)
    detected_by_key: dict[MatchKey, list[_Scored]] = defaultdict(list)
    for item in truth:
        truth_by_key[item.key].append(item)
    for item in detected:
        detected_by_key[item.key].append(item)
    groups = []
    for key, truth_items in truth_by_key.items():
        truth_items.sort(key=lambda s: s.time_ms)
        detected_items = sorted(detected_by_key.get(key, []), key=lambda s: s.time_ms)
        groups.append(
            _KeyGroup(
                [s.time_ms for s in truth_items],
                [s.index for s in truth_items],
                [s.time_ms for s in detected_items],
                [s.index for s in detected_items],
            )
        )
    return groups


def _match_groups(groups: Iterable[_KeyGroup], tolerance_ms: int) -> list[tuple[int, int]]:
    """Matched (truth event index, detected event index) pairs, key by key."""
    pairs: list[tuple[int, int]] = []
    for group in groups:
        for i, j in match_on_line(group.truth_ms, group.detected_ms, tolerance_ms):
            pairs.append((group.truth_index[i], group.detected_index[j]))
    return pairs


def _match(
    truth: Iterable[_Scored], detected: Iterable[_Scored], tolerance_ms: int
) -> list[tuple[int, int]]:
    return _match_groups(_key_groups(truth, detected), tolerance_ms)


def _crane_types(truth: Sequence[DerivedEvent]) -> frozenset[str]:
    """Fail is scored for cranes only when the truth annotates Fail events at all."""
    annotates_fail = any(e.type == "Fail" and e.crane is not None for e in truth)
    return _CRANE_TYPES_WITH_FAIL if annotates_fail else _CRANE_TYPES


def _scored_for(
    truth: Sequence[DerivedEvent], detected: Sequence[DerivedEvent], kind: EntityKind
) -> tuple[list[_Scored], list[_Scored]]:
    types = _crane_types(truth) if kind == "crane" else _WORKPIECE_TYPES
    return _scored(truth, kind, types), _scored(detected, kind, types)


def matched_pairs(
    truth: Sequence[DerivedEvent],
    detected: Sequence[DerivedEvent],
    kind: EntityKind,
    tolerance_s: float,
) -> list[tuple[int, int]]:
    """(truth index, detected index) pairs matched for ``kind`` within ``tolerance_s`` (eq. 12)."""
    scored_truth, scored_detected = _scored_for(truth, detected, kind)
    return _match(scored_truth, scored_detected, _tolerance_ms(tolerance_s))


# --- event detection accuracy -------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class EdaPoint:
    """EDA at one tolerance (eq. 12), with the counts it is computed from."""

    tolerance_s: float
    matched: int
    truth_count: int
    detected_count: int

    @property
    def eda(self) -> float:
        """Matched pairs over truth events, a fraction in [0, 1].

        With no truth events of this kind the ratio is undefined; it is taken as 1.0 when
        nothing was detected either (nothing to find, nothing invented) and 0.0 when something
        was detected (every detection is spurious).
        """
        if self.truth_count == 0:
            return 1.0 if self.detected_count == 0 else 0.0
        return self.matched / self.truth_count

    def to_json(self) -> dict[str, float]:
        return {
            "tolerance_s": _json_seconds(self.tolerance_s),
            "eda": round(self.eda, _FRACTION_DIGITS),
        }


def eda_curve(
    truth: Sequence[DerivedEvent],
    detected: Sequence[DerivedEvent],
    kind: EntityKind,
    tolerances_s: Iterable[float] = DEFAULT_TOLERANCES_S,
) -> tuple[EdaPoint, ...]:
    """EDA of ``kind`` (crane or workpiece) at each tolerance, in the order given (Fig. 9)."""
    scored_truth, scored_detected = _scored_for(truth, detected, kind)
    groups = _key_groups(scored_truth, scored_detected)
    return tuple(
        EdaPoint(
            tolerance_s=float(tolerance_s),
            matched=len(_match_groups(groups, _tolerance_ms(tolerance_s))),
            truth_count=len(scored_truth),
            detected_count=len(scored_detected),
        )
        for tolerance_s in tolerances_s
    )


@dataclass(frozen=True, slots=True)
class PlaceEda:
    """Crane EDA over the true events at one place: where the misses are."""

    place: str
    truth_count: int
    matched: tuple[int, ...]
    """Matched true events at each tolerance, in the order given."""
    truth_indices: tuple[int, ...]
    """The place's true events (indices into the truth sequence)."""


def crane_eda_by_place(
    truth: Sequence[DerivedEvent],
    detected: Sequence[DerivedEvent],
    place_of: Callable[[DerivedEvent], str],
    tolerances_s: Iterable[float],
) -> tuple[PlaceEda, ...]:
    """The crane EDA's true events split by ``place_of`` (a region name, say), each place with
    how many of its events the whole run's matching paired at each tolerance: the matching is
    the one ``eda_curve`` counts, so the places' matched counts add up to its. Places in order
    of first appearance in the truth."""
    scored_truth, scored_detected = _scored_for(truth, detected, "crane")
    groups = _key_groups(scored_truth, scored_detected)
    matched_at = [{i for i, _ in _match_groups(groups, _tolerance_ms(t))} for t in tolerances_s]
    by_place: dict[str, list[int]] = {}
    for item in scored_truth:
        by_place.setdefault(place_of(truth[item.index]), []).append(item.index)
    return tuple(
        PlaceEda(
            place=place,
            truth_count=len(indices),
            matched=tuple(sum(1 for i in indices if i in matched) for matched in matched_at),
            truth_indices=tuple(sorted(indices)),
        )
        for place, indices in by_place.items()
    )


# --- localization error at Release --------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class LocalizationError:
    """xy errors (mm) of detected Releases against the truth; statistics are None when empty."""

    errors_mm: tuple[float, ...]

    @property
    def count(self) -> int:
        return len(self.errors_mm)

    @property
    def mean_mm(self) -> float | None:
        return math.fsum(self.errors_mm) / self.count if self.errors_mm else None

    @property
    def std_mm(self) -> float | None:
        """Population standard deviation (divides by the count, not count - 1)."""
        mean = self.mean_mm
        if mean is None:
            return None
        return math.sqrt(math.fsum((e - mean) ** 2 for e in self.errors_mm) / self.count)

    @property
    def share_under_800mm(self) -> float | None:
        """Fraction of errors strictly below ``MIN_WORKPIECE_LENGTH_MM``."""
        if not self.errors_mm:
            return None
        return sum(1 for e in self.errors_mm if e < MIN_WORKPIECE_LENGTH_MM) / self.count

    def to_json(self) -> dict[str, float | int | None]:
        return {
            "count": self.count,
            "mean_mm": _round(self.mean_mm, _MM_DIGITS),
            "std_mm": _round(self.std_mm, _MM_DIGITS),
            "share_under_800mm": _round(self.share_under_800mm, _FRACTION_DIGITS),
        }


def localization_error(
    truth: Sequence[DerivedEvent], detected: Sequence[DerivedEvent], tolerance_s: float
) -> LocalizationError:
    """Errors over Release pairs (same crane and workpiece) matched within ``tolerance_s``.

    Releases include ``RecoverIdle`` (scored as Release). Events are matched first and pairs
    kept where both events carry x and y; pairs are listed in the truth's time order.
    """
    pairs = _match(_release_pairs(truth), _release_pairs(detected), _tolerance_ms(tolerance_s))
    errors = []
    for i, j in sorted(pairs, key=lambda p: (to_ms(truth[p[0]].time), p[0])):
        t, d = truth[i], detected[j]
        if t.x is None or t.y is None or d.x is None or d.y is None:
            continue
        errors.append(math.hypot(d.x - t.x, d.y - t.y))
    return LocalizationError(tuple(errors))


# --- detection latency --------------------------------------------------------------------------


def quantile(values: Sequence[float], q: float) -> float:
    """The q-quantile by linear interpolation between order statistics (numpy's default)."""
    if not values:
        raise ValueError("the quantile of no values is undefined")
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"q must lie in [0, 1], got {q}")
    ordered = sorted(values)
    position = (len(ordered) - 1) * q
    below = math.floor(position)
    above = min(below + 1, len(ordered) - 1)
    return ordered[below] + (position - below) * (ordered[above] - ordered[below])


@dataclass(frozen=True, slots=True)
class Latency:
    """Detection latencies in seconds, ``recorded - t_gt`` per matched detection (non-empty)."""

    latencies_s: tuple[float, ...]

    def __post_init__(self) -> None:
        if not self.latencies_s:
            raise ValueError("a Latency needs at least one measurement")

    @property
    def count(self) -> int:
        return len(self.latencies_s)

    @property
    def median_s(self) -> float:
        return quantile(self.latencies_s, 0.5)

    @property
    def p95_s(self) -> float:
        return quantile(self.latencies_s, 0.95)

    @property
    def mean_s(self) -> float:
        return math.fsum(self.latencies_s) / self.count

    def to_json(self) -> dict[str, float | int]:
        return {
            "count": self.count,
            "median_s": round(self.median_s, _S_DIGITS),
            "p95_s": round(self.p95_s, _S_DIGITS),
            "mean_s": round(self.mean_s, _S_DIGITS),
        }


def detection_latency(
    truth: Sequence[DerivedEvent], detected: Sequence[DerivedEvent], tolerance_s: float
) -> Latency | None:
    """Latency over the crane and workpiece matches within ``tolerance_s``; None if unmeasured.

    Each detected event counts once: a detection matched both as a crane event and as a
    workpiece event is measured against its crane match. Detections without ``recorded`` are
    left out; with none left the latency is None.
    """
    truth_of: dict[int, int] = {}
    for kind in ("workpiece", "crane"):  # crane last: its pairing wins
        for i, j in matched_pairs(truth, detected, kind, tolerance_s):
            truth_of[j] = i
    latencies = []
    for j in sorted(truth_of):
        recorded = detected[j].recorded
        if recorded is not None:
            latencies.append((to_ms(recorded) - to_ms(truth[truth_of[j]].time)) / 1000)
    return Latency(tuple(latencies)) if latencies else None


# --- the report ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class EvaluationReport:
    """What ``forgetrace evaluate`` reports: EDA curves, localization error, latency."""

    crane: tuple[EdaPoint, ...]
    workpiece: tuple[EdaPoint, ...]
    localization: LocalizationError
    latency: Latency | None

    def to_json(self) -> dict[str, object]:
        """Exactly the DESIGN.md contract of ``forgetrace evaluate --json``."""
        return {
            "eda": {
                "crane": [p.to_json() for p in self.crane],
                "workpiece": [p.to_json() for p in self.workpiece],
            },
            "localization": self.localization.to_json(),
            "latency": None if self.latency is None else self.latency.to_json(),
        }


def evaluate(
    truth: Sequence[DerivedEvent],
    detected: Sequence[DerivedEvent],
    tolerances_s: Iterable[float] = DEFAULT_TOLERANCES_S,
) -> EvaluationReport:
    """Score detections against truth at each tolerance (sorted, duplicates dropped).

    Localization and latency use the largest tolerance. Raises ``ValueError`` when no
    tolerance is given or one is negative or not finite.
    """
    tolerances = sorted({float(t) for t in tolerances_s})
    if not tolerances:
        raise ValueError("give at least one tolerance")
    for tolerance in tolerances:
        _tolerance_ms(tolerance)
    largest = tolerances[-1]
    return EvaluationReport(
        crane=eda_curve(truth, detected, "crane", tolerances),
        workpiece=eda_curve(truth, detected, "workpiece", tolerances),
        localization=localization_error(truth, detected, largest),
        latency=detection_latency(truth, detected, largest),
    )


def _json_seconds(value: float) -> float:
    """Whole seconds as ints (``0``, not ``0.0``), fractions to the millisecond."""
    return int(value) if float(value).is_integer() else round(value, _S_DIGITS)


def _round(value: float | None, digits: int) -> float | None:
    return None if value is None else round(value, digits)
