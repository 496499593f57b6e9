"""The engine of ``forgetrace sim evaluate DIR``: the real pipeline over a run, scored (issue 5).

``evaluate_run(run_dir, ...)`` reads a run that ``forgetrace sim generate`` wrote the way the
product reads files (``workers.file_sources.VideoFileSource`` timed by each video's frame log,
``workers.synchroniser.Synchroniser`` handing out one instant a period, a dropped frame left
out), steps ``workers.pipeline.SitePipeline`` over every instant as fast as the machine allows,
and closes the proposals still open at the end. The workpieces come in as an MES feed would
send them: every fact of ``truth/facts.jsonl`` that perception does not produce (registrations,
dispatches), never its true ``ActivityObserved``. Those and the detected primitives are folded
by the real FSM (``backend.domain.projection.fold``) and the derived events scored by
``backend.domain.metrics.evaluate`` against ``truth/events.jsonl``: the report of
``forgetrace evaluate``, to which this adds

- ``throughput``: shop seconds over the wall seconds of the whole loop (decoding included), and
  the seconds per stage;
- ``latency_breakdown``: the paper's Table 6 over the matched events: the wait for the proposal
  to close (the closing frame's time minus the true instant), the perception of that frame,
  clip generation, classification, and the FSM update (the fold's mean seconds per fact);
- ``pipeline``: telemetry, proposals, classifications, facts, rejected facts;
- ``events``: detected and true derived events by type, Fails per 100 true handling events, and
  the true handlings by how many cameras showed the crane at its instant
  (``truth_handlings_by_views``, ``{"0": n, "1": n, ...}``, from the run's annotations);
- ``crane_eda_by_place``: the crane EDA's true events split by the smallest site region they
  happened in (``backend.domain.metrics.crane_eda_by_place``), each with how many were matched
  within 10 s and 33 s and how many no camera, or one camera only, showed: which places the
  misses come from (a furnace's inside, a station one far camera sees);
- ``corrections``: the twin operator's recoveries (``sim.operator``): each Fail is corrected from
  the truth ``delay_s`` later, as the paper's validation corrected its 34 Fails by hand, so that
  one misclassification costs its own events and not the rest of the run. ``corrections=False``
  folds the detected facts alone (every Fail then stands until the end). ``suggestions`` says
  how often the API's first recovery suggestion at that instant was the truth's correction.
  The corrections also reach the pipeline while it runs, as an operator's reach it through the
  live store: the reach-in rule reads a crane's load from the facts so far and the corrections
  due by then (``sim.operator.OperatedLoads``). There a correction is due ``delay_s`` after
  its Fail's fact was recorded (live, the Fail shows only once its fact is committed); the
  scored fold keeps the protocol above, ``delay_s`` after the Fail's instant.

Latency: each detected fact's ``recorded`` is its ``Decision.decided_at``: the time of the frame
whose step decided it plus the wall seconds that step took up to the decision, which is when it
would have been committed had the videos been read at real pace (with a real-time factor above
1 every step ends before the next frame arrives).
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from backend.cli.common import read_jsonl
from backend.cli.evaluate import TABLE_TOLERANCES_S, format_report
from backend.domain.events import (
    ActivityObserved,
    BadEvent,
    CranePosition,
    CraneRecovered,
    DerivedEvent,
    Fact,
    parse_derived,
)
from backend.domain.metrics import (
    DEFAULT_TOLERANCES_S,
    EntityKind,
    EvaluationReport,
    PlaceEda,
    crane_eda_by_place,
    evaluate,
    matched_pairs,
    quantile,
)
from backend.domain.projection import canonical_order, fold
from backend.domain.site import Site, SiteError
from backend.domain.suggestions import Recovery
from backend.domain.timestamps import format_time, to_ms
from sim.mes_feed import FeedError, mes_facts
from sim.operator import (
    DEFAULT_DELAY_S,
    OperatedLoads,
    SuggestionCheck,
    TrueShop,
    corrected_fold,
)
from sim.recording import RecordingError, read_run
from workers.activity import ActivityDecision, ActivityModelError, OnnxActivityClassifier
from workers.carrying import CarryModelError, OnnxCarryClassifier
from workers.clip_symmetries import DEFAULT_SYMMETRIES
from workers.pipeline import (
    ActivityClassifier,
    Decision,
    PipelineCounts,
    PipelineSeconds,
    SitePipeline,
    StreamingSettings,
)
from workers.pose import PoseEstimator, PoseModelError
from workers.proposal import Proposal
from workers.sinks import CollectingSink
from workers.sources import SourceError

PLACE_TOLERANCES_S: tuple[float, ...] = (10.0, 33.0)
"""The tolerances of the per-place split: issue 5's two (33 s is the paper's Δt)."""
UNPLACED = "unplaced"


class EvaluateRunError(RuntimeError):
    """A run folder, model or file that cannot be evaluated; the message names it."""


@dataclass(frozen=True)
class LatencyRow:
    """One matched detection's latency, split as the paper's Table 6 (seconds)."""

    proposal_wait_s: float
    perception_s: float
    clip_s: float
    classification_s: float
    end_to_end_s: float


@dataclass
class RunEvaluation:
    run: str
    report: EvaluationReport
    truth: list[DerivedEvent]
    derived: list[DerivedEvent]
    facts: list[Fact]
    """Every fact folded, in canonical order (MES facts and detected primitives)."""
    decisions: list[tuple[ActivityObserved, Decision]]
    rejected: int
    latency_rows: list[LatencyRow]
    fsm_s_per_fact: float
    seconds: PipelineSeconds
    counts: PipelineCounts
    wall_s: float
    shop_s: float
    streaming: bool
    reach_ins_on_return: bool
    carry_model: str | None
    """The carry witness's model file name (``workers.carrying``); None: no witness."""
    symmetries: tuple[str, ...] | None
    """The classifier's test-time turns (``workers.clip_symmetries``); None: a classifier of
    another kind, given by the caller."""
    corrections: list[CraneRecovered]
    suggestion_checks: list[SuggestionCheck]
    """Per correction, whether the API's suggestions offered it, and at which rank."""
    operator_delay_s: float | None
    """None: no corrections were made (``corrections=False``)."""
    telemetry: list[CranePosition]
    classifications: list[dict[str, Any]]
    """Every classified interval (``SitePipeline.on_classified``), as JSON objects."""
    places: tuple[PlaceEda, ...] = ()
    """The crane EDA's true events by the site region they happened in (``PLACE_TOLERANCES_S``)."""
    views_of: Mapping[int, int] = field(default_factory=dict)
    """Per true grasp or release (its index into ``truth``), how many cameras showed its crane
    at its instant (``RunRecording.cameras_seeing``): a handling no camera saw can only be
    inferred."""

    @property
    def handling_views(self) -> tuple[int, ...]:
        return tuple(self.views_of.values())

    @property
    def realtime_factor(self) -> float:
        return self.shop_s / self.wall_s if self.wall_s > 0 else math.inf

    def to_json(self) -> dict[str, Any]:
        out = self.report.to_json()
        out["throughput"] = {
            "realtime_factor": round(self.realtime_factor, 3),
            "shop_s": round(self.shop_s, 3),
            "wall_s": round(self.wall_s, 3),
            "stage_s": self.seconds.to_json(),
        }
        out["latency_breakdown"] = self._breakdown()
        out["pipeline"] = {
            "streaming": self.streaming,
            "reach_ins_on_return": self.reach_ins_on_return,
            "symmetries": None if self.symmetries is None else list(self.symmetries),
            "carry_model": self.carry_model,
            **self.counts.to_json(),
            "rejected_facts": self.rejected,
        }
        detected = Counter(e.type for e in self.derived)
        truth = Counter(e.type for e in self.truth)
        handling = truth["Grasp"] + truth["Release"]
        out["corrections"] = {
            "enabled": self.operator_delay_s is not None,
            "delay_s": self.operator_delay_s,
            "count": len(self.corrections),
            "to_idle": sum(1 for c in self.corrections if c.to == "idle"),
            "to_holding": sum(1 for c in self.corrections if c.to == "holding"),
            "suggestions": self._suggestion_figures(),
        }
        out["events"] = {
            "detected": dict(sorted(detected.items())),
            "truth": dict(sorted(truth.items())),
            "fails_per_100_handling": round(100 * detected["Fail"] / handling, 3)
            if handling
            else None,
            "truth_handlings_by_views": {
                str(n): self.handling_views.count(n)
                for n in range(max(self.handling_views, default=0) + 1)
            },
        }
        out["crane_eda_by_place"] = {
            "tolerances_s": list(PLACE_TOLERANCES_S),
            "places": [self._place_json(place) for place in self.places],
        }
        return out

    def _place_json(self, place: PlaceEda) -> dict[str, Any]:
        views = [self.views_of[i] for i in place.truth_indices if i in self.views_of]
        return {
            "place": place.place,
            "truth": place.truth_count,
            "matched": list(place.matched),
            "seen_by_no_camera": views.count(0),
            "seen_by_one_camera": views.count(1),
        }

    def _suggestion_figures(self) -> dict[str, Any]:
        """How often the first (or any of the first three) recovery suggestion was the
        correction the truth calls for (``sim.operator.SuggestionCheck``)."""
        ranks = [check.rank for check in self.suggestion_checks]
        count = len(ranks)

        def share(hits: int) -> float | None:
            return round(hits / count, 3) if count else None

        return {
            "checked": count,
            "first_right": sum(1 for r in ranks if r == 1),
            "first_right_share": share(sum(1 for r in ranks if r == 1)),
            "top3_right_share": share(sum(1 for r in ranks if r is not None and r <= 3)),
            "none_offered": sum(1 for c in self.suggestion_checks if not c.ranked),
            "checks": [
                {
                    "crane": check.correction.crane,
                    "time": format_time(check.correction.time),
                    "right": _recovery_json(check.correction),
                    "offered": [_recovery_json(r) for r in check.ranked[:3]],
                    "rank": check.rank,
                }
                for check in self.suggestion_checks
            ],
        }

    def _breakdown(self) -> dict[str, Any] | None:
        rows = self.latency_rows
        if not rows:
            return None

        def stage(values: Sequence[float]) -> dict[str, float]:
            return {
                "mean_s": round(math.fsum(values) / len(values), 3),
                "median_s": round(quantile(values, 0.5), 3),
            }

        end_to_end = [r.end_to_end_s for r in rows]
        return {
            "count": len(rows),
            "activity_proposal": stage([r.proposal_wait_s for r in rows]),
            "perception": stage([r.perception_s for r in rows]),
            "clip_generation": stage([r.clip_s for r in rows]),
            "activity_classification": stage([r.classification_s for r in rows]),
            "fsm_update": {"mean_s": round(self.fsm_s_per_fact, 6)},
            "end_to_end": {**stage(end_to_end), "p95_s": round(quantile(end_to_end, 0.95), 3)},
        }

    def table(self) -> str:
        lines = [f"Run {self.run}: the pipeline's events against the truth", ""]
        tolerances = tuple(p.tolerance_s for p in self.report.crane)
        default = tolerances == DEFAULT_TOLERANCES_S
        lines.append(format_report(self.report, TABLE_TOLERANCES_S if default else None))
        data = self.to_json()
        breakdown = data["latency_breakdown"]
        if breakdown is not None:
            lines.append(f"Latency breakdown (Table 6, mean s over {breakdown['count']} events):")
            for name in (
                "activity_proposal",
                "perception",
                "clip_generation",
                "activity_classification",
                "fsm_update",
                "end_to_end",
            ):
                lines.append(f"  {name:<24} {breakdown[name]['mean_s']:>9.3f}")
        counts = data["pipeline"]
        events = data["events"]
        lines.append(
            f"Pipeline{' (streaming)' if self.streaming else ''}: {counts['positions']} "
            f"positions, {counts['proposals']} proposals, {counts['classified']} classified, "
            f"{counts['facts']} facts ({counts['streamed']} before their stand closed), "
            f"{counts['rejected_facts']} rejected by the FSM"
        )
        lines.append(f"Events detected: {events['detected']}; truth: {events['truth']}")
        fixes = data["corrections"]
        if fixes["enabled"]:
            lines.append(
                f"Operator corrections ({fixes['delay_s']:g} s after each Fail, from the truth): "
                f"{fixes['to_idle']} RecoverIdle, {fixes['to_holding']} RecoverHolding"
            )
            offered = fixes["suggestions"]
            if offered["checked"]:
                lines.append(
                    f"Recovery suggestions: the first was the right correction for "
                    f"{offered['first_right']} of {offered['checked']} Errors "
                    f"({100 * offered['first_right_share']:.0f} %; in the first three: "
                    f"{100 * offered['top3_right_share']:.0f} %)"
                )
        else:
            lines.append("Operator corrections: none (every Fail stands)")
        if events["fails_per_100_handling"] is not None:
            lines.append(f"Fails per 100 handling events: {events['fails_per_100_handling']:.1f}")
        if self.handling_views:
            by_views = events["truth_handlings_by_views"]
            lines.append(
                f"True handlings whose crane no camera showed: {by_views['0']} of "
                f"{len(self.handling_views)}; one camera only: {by_views.get('1', 0)}"
            )
        if self.places:
            within = " / ".join(f"{t:g} s" for t in PLACE_TOLERANCES_S)
            lines.append(
                f"Crane events by place, matched within {within} "
                "(of them, seen by no camera, by one camera):"
            )
            for place in data["crane_eda_by_place"]["places"]:
                matched = " / ".join(str(m) for m in place["matched"])
                lines.append(
                    f"  {place['place']:<16} {matched} of {place['truth']} "
                    f"({place['seen_by_no_camera']}, {place['seen_by_one_camera']})"
                )
        lines.append(
            f"Throughput: {self.shop_s:.0f} s of shop time in {self.wall_s:.1f} s "
            f"({self.realtime_factor:.1f}x real time)"
        )
        return "\n".join(lines)

    def write_facts(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", encoding="utf-8") as out:
            for fact in self.facts:
                out.write(fact.to_json_line() + "\n")

    def write_trace(self, folder: Path) -> None:
        """What the pipeline saw, for diagnosis: ``telemetry.jsonl`` (every ``CranePosition``)
        and ``classifications.jsonl`` (every classified interval with its probabilities)."""
        folder.mkdir(parents=True, exist_ok=True)
        with (folder / "telemetry.jsonl").open("w", encoding="utf-8") as out:
            for position in self.telemetry:
                out.write(position.to_json_line() + "\n")
        with (folder / "classifications.jsonl").open("w", encoding="utf-8") as out:
            for record in self.classifications:
                out.write(json.dumps(record) + "\n")


def _recovery_json(recovery: Recovery | CraneRecovered) -> dict[str, Any]:
    return {
        "to": recovery.to,
        "workpiece": recovery.workpiece,
        "x": recovery.x,
        "y": recovery.y,
    }


def place_name(site: Site, event: DerivedEvent) -> str:
    """The name of the smallest site region holding ``event``'s position (a furnace, not the
    yard around it); ``UNPLACED`` for an event without a position or outside every region."""
    if event.x is None or event.y is None:
        return UNPLACED
    region = site.region_at(event.x, event.y)
    return region.name if region is not None else UNPLACED


def _require(path: Path, what: str) -> Path:
    if not path.is_file():
        raise EvaluateRunError(f"{path}: no such file ({what})")
    return path


def evaluate_run(
    run_dir: Path,
    *,
    pose_model: Path = Path("models/pose.onnx"),
    activity_model: Path = Path("models/activity.onnx"),
    symmetries: Sequence[str] = DEFAULT_SYMMETRIES,
    carry_model: Path | None = None,
    streaming: StreamingSettings | None = None,
    reach_ins_on_return: bool = True,
    tolerances_s: Iterable[float] = DEFAULT_TOLERANCES_S,
    threads: int = 1,
    estimator: PoseEstimator | None = None,
    classifier: ActivityClassifier | None = None,
    progress: Callable[[int, float], None] | None = None,
    corrections: bool = True,
    operator_delay_s: float = DEFAULT_DELAY_S,
) -> RunEvaluation:
    """Run the pipeline over ``run_dir`` and score it (module docstring). ``estimator`` and
    ``classifier`` replace the models named by path (tests)."""
    from backend.sites import load_site
    from workers.perception import FrontEnd, pipeline_estimator

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise EvaluateRunError(f"{run_dir}: no such run folder (write one with sim generate)")
    site_path = _require(run_dir / "site.yaml", "the run's calibrated site")
    truth_path = _require(run_dir / "truth" / "events.jsonl", "the true derived events")
    facts_path = _require(run_dir / "truth" / "facts.jsonl", "the run's recorded facts")
    operator = _true_shop(run_dir) if corrections else None
    videos = sorted((run_dir / "cameras").glob("*.mp4"))
    if not videos:
        raise EvaluateRunError(f"{run_dir / 'cameras'}: no camera videos (*.mp4)")
    try:
        site = load_site(site_path)
    except SiteError as exc:
        raise EvaluateRunError(str(exc)) from exc
    truth = [event for _, event in read_jsonl(truth_path, parse_derived)]
    try:
        recording = read_run(run_dir)
    except RecordingError as exc:
        raise EvaluateRunError(str(exc)) from exc
    views_of = {
        i: len(recording.cameras_seeing(e.crane, e.time))
        for i, e in enumerate(truth)
        if e.type in ("Grasp", "Release") and e.crane is not None
    }
    try:
        registered = mes_facts(facts_path)
    except FeedError as exc:
        raise EvaluateRunError(str(exc)) from exc
    try:
        estimator = estimator or pipeline_estimator(pose_model, threads)
        classifier = classifier or OnnxActivityClassifier(
            activity_model, threads, symmetries=symmetries
        )
        carry = None if carry_model is None else OnnxCarryClassifier(carry_model, threads)
    except (PoseModelError, ActivityModelError, CarryModelError) as exc:
        raise EvaluateRunError(str(exc)) from exc

    sink = CollectingSink()
    pipeline = SitePipeline(
        site,
        FrontEnd(site, estimator),
        classifier,
        sink,
        streaming,
        reach_ins_on_return=reach_ins_on_return,
        carry=carry,
    )
    if operator is not None:
        # the operator's corrections reach the pipeline's load as they would through the store
        pipeline.loads = OperatedLoads(
            site, operator, registered, lambda: _recorded(sink.facts), operator_delay_s
        )
    classifications: list[dict[str, Any]] = []
    pipeline.on_classified = lambda p, d, views: classifications.append(
        _classification(p, d, views)
    )
    seconds, steps = _replay(run_dir, site, videos, pipeline, progress)
    shop_s = steps / site.cameras[0].fps

    detected = _recorded(sink.facts)
    facts = canonical_order([*registered, *detected])
    began = time.perf_counter()
    made: list[CraneRecovered] = []
    checks: list[SuggestionCheck] = []
    if operator is None:
        folded = fold(facts, site)
    else:
        corrected = corrected_fold(facts, site, operator, operator_delay_s, sink.telemetry)
        folded, made, checks = corrected.result, corrected.corrections, corrected.suggestions
        facts = canonical_order([*facts, *made])
    fsm_s = (time.perf_counter() - began) / max(1, len(facts))
    tolerances = tuple(tolerances_s)
    report = evaluate(truth, folded.derived, tolerances)
    places = crane_eda_by_place(
        truth, folded.derived, lambda e: place_name(site, e), PLACE_TOLERANCES_S
    )
    rows = latency_rows(truth, folded.derived, sink.facts, max(tolerances))
    return RunEvaluation(
        run=run_dir.name,
        report=report,
        truth=truth,
        derived=folded.derived,
        facts=facts,
        decisions=sink.facts,
        rejected=len(folded.rejections),
        latency_rows=rows,
        fsm_s_per_fact=fsm_s,
        seconds=pipeline.seconds,
        counts=pipeline.counts,
        wall_s=seconds,
        shop_s=shop_s,
        streaming=streaming is not None,
        reach_ins_on_return=reach_ins_on_return,
        carry_model=None if carry_model is None else carry_model.name,
        symmetries=classifier.symmetries
        if isinstance(classifier, OnnxActivityClassifier)
        else None,
        corrections=made,
        suggestion_checks=checks,
        operator_delay_s=operator_delay_s if operator is not None else None,
        telemetry=sink.telemetry,
        classifications=classifications,
        places=places,
        views_of=views_of,
    )


def _recorded(decided: Sequence[tuple[ActivityObserved, Decision]]) -> list[Fact]:
    """The pipeline's facts, each ``recorded`` when it was decided (module docstring)."""
    return [fact.model_copy(update={"recorded": d.decided_at}) for fact, d in decided]


def _classification(
    proposal: Proposal, decision: ActivityDecision, views: tuple[str, ...]
) -> dict[str, Any]:
    lowest = min(proposal.fixes, key=lambda f: f.z if f.quality == "multi_view" else math.inf)
    return {
        "crane": proposal.crane,
        "start": format_time(proposal.start),
        "end": format_time(proposal.end),
        "fixes": len(proposal.fixes),
        "multi_view_fixes": sum(1 for f in proposal.fixes if f.quality == "multi_view"),
        "lowest_z": round(lowest.z, 1) if lowest.quality == "multi_view" else None,
        "x": round(lowest.x, 1),
        "y": round(lowest.y, 1),
        "activity": decision.activity,
        "confidence": round(decision.confidence, 4),
        "probabilities": {k: round(v, 4) for k, v in decision.probabilities.items()},
        "views": {
            view: {k: round(v, 4) for k, v in probabilities.items()}
            for view, probabilities in zip(views, decision.views, strict=True)
        },
    }


def _true_shop(run_dir: Path) -> TrueShop:
    """The truth the twin operator looks at: each crane's load and each workpiece's place."""
    records = []
    for name in ("cranes.jsonl", "workpieces.jsonl"):
        path = _require(run_dir / "truth" / name, "the truth the operator corrects from")
        records.append([obj for _, obj in read_jsonl(path, _json_object)])
    try:
        return TrueShop(records[0], records[1])
    except (KeyError, ValueError) as exc:
        raise EvaluateRunError(f"{run_dir / 'truth'}: unreadable truth record: {exc}") from exc


def _json_object(obj: object) -> dict[str, Any]:
    if not isinstance(obj, dict):
        raise BadEvent("not a JSON object")
    return obj


def _replay(
    run_dir: Path,
    site: Site,
    videos: Sequence[Path],
    pipeline: SitePipeline,
    progress: Callable[[int, float], None] | None,
) -> tuple[float, int]:
    """Every instant of the videos through the pipeline; (wall seconds, steps)."""
    from workers.replay import replay_videos

    known = {c.id for c in site.cameras}
    strangers = sorted(v.stem for v in videos if v.stem not in known)
    if strangers:
        raise EvaluateRunError(
            f"{run_dir / 'cameras'}: camera(s) {', '.join(strangers)} are not in its site.yaml"
        )
    try:
        return replay_videos(videos, 1.0 / site.cameras[0].fps, pipeline, progress)
    except SourceError as exc:
        raise EvaluateRunError(str(exc)) from exc


def latency_rows(
    truth: Sequence[DerivedEvent],
    derived: Sequence[DerivedEvent],
    decisions: Iterable[tuple[ActivityObserved, Decision]],
    tolerance_s: float,
) -> list[LatencyRow]:
    """Table 6's split for each detection matched (as ``detection_latency`` pairs them) that a
    detected primitive derived."""
    decision_of = {(fact.crane, to_ms(fact.time)): d for fact, d in decisions}
    truth_of: dict[int, int] = {}
    kinds: tuple[EntityKind, ...] = ("workpiece", "crane")  # crane last: its pairing wins
    for kind in kinds:
        for i, j in matched_pairs(truth, derived, kind, tolerance_s):
            truth_of[j] = i
    rows = []
    for j in sorted(truth_of):
        event = derived[j]
        key = (event.crane or "", to_ms(event.time))
        decision = decision_of.get(key)
        if decision is None:
            continue
        true_ms = to_ms(truth[truth_of[j]].time)
        rows.append(
            LatencyRow(
                proposal_wait_s=(to_ms(decision.closed_at) - true_ms) / 1000,
                perception_s=max(
                    0.0, decision.processing_s - decision.clip_s - decision.classification_s
                ),
                clip_s=decision.clip_s,
                classification_s=decision.classification_s,
                end_to_end_s=(to_ms(decision.decided_at) - true_ms) / 1000,
            )
        )
    return rows
