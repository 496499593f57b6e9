"""The per-site streaming pipeline: synchronised frames in, telemetry and activity primitives out.

Paper section 3.2 end to end, one time step at a time (DESIGN.md, "The data flow"):

1. the front end (``workers.perception.FrontEnd``: pose, SORT per camera, multi-view floor
   localization) turns the instant's frames into one ``CranePosition`` per crane it can place;
2. for every crane, each camera whose track the localizer gave that crane contributes the crop
   around that track's box (``workers.clips``), kept in a bounded buffer per crane and camera;
3. the positions go to the sink (telemetry) and to ``ProposalTracker`` (eq. 4);
4. when a proposal closes, one clip per camera that saw the crane in at least
   ``MIN_VIEW_FRAMES`` of the interval's frames (``CLIP_FRAMES`` crops sampled evenly,
   ``sample_positions``) goes to the activity classifier, which fuses the views; a grasp or a
   release becomes an ``ActivityObserved`` fact at t_act (``representative_time``, eq. 5) at
   the median (x, y) of the stand's fixes, with the fused probability as confidence; one made
   before a furnace, the press or the exit is placed inside it (``observed_fact``). A crane
   hidden for a stretch of its stop (``Proposal.longest_hidden``: reaching into a furnace)
   handled while hidden: t_act is then the site's share of that stretch, the middle unless the
   site says later (``thresholds.grasp_at`` and ``release_at``); so is it, of the whole stand,
   for a crane seen along one line of sight only (no measured height for eq. 5). The crops taken
   at a proposal's outliers (one-view sightings elsewhere that were not the crane,
   ``Proposal.outliers``) are no part of its clips.

The handling gate: a grasp or a release lowers the gripper to the workpiece, so a crane that
stands with its gripper high (a loaded crane waiting at travel height, a parked one) is not
handling whatever its clip looks like. When the site sets ``thresholds.handling_height_mm``, a
proposal is classified only if ``LOWERED_FIXES`` of its multi-view fixes (the only ones with a
measured height) lie at or below it (all of them, if it has fewer), or if it has none, or if the
crane was hidden for a stretch of it (nothing then says the gripper stayed up). One low fix is
not enough: a multi-view height is now and then off by more than the handling height's margin.

The duration gate: the gripper coming down, closing or opening and rising again takes time, so
a stand shorter than the site's ``thresholds.min_handling_s`` is not classified either (nor
checked while streaming). Such stands are a crane slowing down, or one-view jitter breaking a
stop into pieces: among the pipeline stands of the activity dataset's training days (its
``pipeline-*.jsonl`` records: start, end, label), 203 of the 671 without a handling were
shorter than 8 s, and 1 of the 226 with one.

The crops are cut the way ``training.activity_data`` cut the training clips from the true
boxes: per frame, around that frame's crane box, a square of ``SIDE_FACTOR`` times the box's
longer side (``crop_window``), resampled to ``CLIP_SIZE`` pixels. That is exactly the centre
``CLIP_SIZE`` window of the stored training crops (``centre_window``), so the classifier sees
the crane at the scale it was trained on. The box is the detection the track matched this frame
(what the detector saw, as the truth box is what a perfect detector sees), not the Kalman
filter's smoothed box, which lags a moving crane; the filter's box is the fallback.

The reach-in rule: a crane whose trolley drives into a furnace, the forging station or the exit
vanishes from every camera and comes back out where it went in, and that is a handling: no crane
reaches in for nothing. The press and the far furnaces are seen by one far camera only, where a
crane is a few pixels wide, so its clips there often say ``none`` or the wrong direction, or
there are too few to classify at all. When the site sets ``thresholds.reach_in_min_s``, a closed
stand whose crane was hidden at least that long, and no longer than ``reach_in_max_s``
(``Proposal.longest_hidden``), before a region it can reach into (``Site.reached_into``) becomes
a primitive whatever its clips show. A clip sure of a grasp or a release (``SURE_HANDLING``)
decides; otherwise the crane's load does: a release if its own latest emitted primitive was a
grasp, a grasp if it was a release; before the crane's first primitive, the likelier of the
two by the classifier (no fact if there is no clip either). The load's fact has the
classifier's probability of a handling (grasp plus release) as confidence, and none when no
clip was classified (``reach_in_decision``). On the twin's validation days (paper, seeds 1001
and 1003) true handlings kept a crane hidden 20-62 s before a furnace or the press. Other
stands there were hidden at most 16 s, but for a crane parked at the press out of the far
camera's sight for 94 s, and one whose stand took another crane's sightings for 48 s (the
classifier called that one a release, too). The crane's load is what the event store
says it holds, when the pipeline is given a view of it (``SitePipeline.loads``): an operator who
corrects a crane's Error in the browser thereby corrects the load too. Where the store cannot
tell (the crane in Error, waiting for the operator) or there is no view, the load is the
pipeline's own latest primitive: a wrong one makes the next reach-in wrong too, until a sure
clip or an operator decides otherwise. Where such a stand stood, when one far
camera placed it before a region that another camera frames and that camera never saw it, is
the nearest other region's front within ``thresholds.reach_in_slide_mm`` whose framing cameras
all saw it (``stand_place``).

Passages: a crane may also be seen neither going in nor coming out. At the twin's press, which
only the far camera c1 sees, a crane driving in from where it parks drops out of sight metres
before the press and comes back in sight leaving it, so no stand holds its hidden stretch; on
the validation day of seed 1004 two press grasps were lost so, and the next reach-in of each
crane, taking it for empty, became a grasp too. With the reach-in rule on, the proposal tracker
also returns such hidden stretches between two places (``Proposal.passage``, 10 s to
``max_occlusion_s`` unseen). A passage is a reach-in where the crane came back in sight before a
region it reaches into (``passage_stand``), if its hidden stretch is within the reach-in window;
its handling is the crane's load's alone (no clip shows it), and nothing before the crane's
first primitive. The stand the crane makes where it came back in sight is the end of the same
visit: it does not emit that handling again (on seed 1003 its clip, which saw the crane come
out of the press, called it the release the passage had already emitted). Where it vanished
says less: the lane before the furnaces is where cranes drive, so a crane last seen there is
before some furnace whether it stopped or drove on. On seed 1004 the two passages that came
back in sight in the middle of the yard were taken, at first, where they had vanished; both
were placed at the wrong furnace (5 and 16 m off). A passage elsewhere is nothing: a crane
driving unseen through the yard handles nothing.

Reach-ins on return (``reach_ins_on_return``, on by default): a stand the reach-in rule decides
by the crane's load is decided once the crane is back in sight after its hidden stretch
(``RETURN_FIXES`` fixes). The load needs no more of the stand, and the crane may stand a while
before it drives off. There the clip so
far gives the fact its confidence but does not decide (it has not seen the crane come out);
before the crane's first primitive, no load is known, so nothing is classified then and the
stand's close decides. Nor is it decided there where the clip so far calls it the other
handling (its likeliest label): at the close, a clip sure of a handling (``SURE_HANDLING``)
overrides a load that an earlier mistake has turned. On the validation day of seed 1003 a
furnace release whose crane the load took for empty was lost when the return decided; its clip
there was 0.68 for a release, and its whole clip at the close 0.98. A stand decided on the
return is not decided again when it closes.

Streaming recognition (issue 5 item 1; off unless ``StreamingSettings`` are given): while a
crane's proposal is open and has at least ``min_fixes`` fixes, its interval so far is classified
every ``every_fixes`` fixes; the fact is emitted as soon as the decision is a grasp or a release
with probability at least ``threshold`` and the same label held for ``agreeing_checks``
consecutive checks. That proposal is then not classified again when it closes.

One visit, one handling: a grasp (release) decided for a stand that began at most
``SAME_VISIT_S`` after the end of the stand the crane's previous grasp (release) came from, while
the store says the crane holds (is empty) after it, is that handling seen again, and is not
emitted (``PipelineCounts.repeated``). No release (grasp) can lie between: the gap is shorter
than the hoist takes to go down and up. One far view alone splits a stand where the tongs go
down: on the validation day of seed 1004 (06:19) c1 alone saw crane-2 grasp at x 55 m, its point
slid 5 m towards c1 at the held height as the tongs went down, and the second half of the
stand became a second grasp, which failed. Where the store cannot tell (no view of it, or the
crane in Error), both are emitted, as before: after a false grasp that failed, the next stand's
grasp may be the real one. A passage's stand and the stand the crane makes where it came back in
sight, which begins as the passage ends, are one visit whatever the store says (passages,
above).

Latency is kept "as if read at real pace": each emitted fact carries a ``Decision`` whose
``decided_at`` is the time of the frame whose step decided it plus the wall seconds that step
had spent up to the decision (decoding, perception, proposals, clips, classification). At real
pace, a pipeline faster than real time finishes each step before the next frame arrives, so that
is when the fact would be committed.

The carry witness (``carry``: a carry classifier, off unless given; ``workers.carrying``): every
crane crop the pipeline cuts is also asked whether the crane carries a workpiece, and the
witness keeps those sightings. It has its say twice:

- The reach-in rule's load is what the witness saw the crane carry just before the stand
  began, where it is sure; else the store's word, as above. A missed grasp no longer turns
  every later reach-in of that crane round.
- A stand the cameras saw whose clip calls it none, or a handling its crane's load before the
  stand rules out (a grasp by a crane that came carrying), is held until the witness has seen
  the crane leave (``WITNESS_WAIT_S`` at most). If it came empty and left carrying,
  the stand was a grasp; carrying and empty, a release; the same both ways, nothing. If the
  witness cannot tell by then, the clip decides, as without it. A stand whose clip fits the load
  it came with is emitted at once, so the witness adds no latency to the facts it agrees with.

Each emitted fact's ``Decision`` carries its keyframes (``workers.evidence``: per view, the crop
nearest t_act and the whole frame of the deciding step) unless ``keep_evidence`` is off.

No I/O of its own: frames come from the caller, output goes to an injected ``PipelineSink``
(``workers.sinks``: the embedded store, the backend's ingest API, a list), and the classifier is
an injected ``ActivityClassifier`` (the ONNX one in process, a Celery task, a fake in tests).
"""

from __future__ import annotations

import math
import statistics
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from backend.domain.events import ActivityObserved, CranePosition, keyed_event_id
from backend.domain.site import Site
from workers.activity import ActivityDecision, representative_time
from workers.carrying import CarryWitness, Sighting, implied_handling
from workers.clips import (
    CLIP_FRAMES,
    CLIP_SIZE,
    MIN_VIEW_FRAMES,
    SIDE_FACTOR,
    crop,
    crop_window,
    sample_positions,
)
from workers.detections import Detections
from workers.evidence import EvidenceImage, keyframes
from workers.perception import PerceptionStep, StageSeconds
from workers.proposal import Proposal, ProposalTracker
from workers.tracking import Track

BUFFER_FRAMES = 900
"""Crops kept per crane and camera: 15 minutes at 1 FPS, 11 MB. A longer stand keeps only its
last 15 minutes for its clip (a crane parked that long is waiting, not handling)."""
RECENT_FACTS = 32
"""Per crane, how many of its latest fact ids are remembered to refuse a repeat."""
EMITTED = frozenset({"grasp", "release"})
"""The primitives that become facts; ``none`` changes no state (Table 1) and is not logged."""
MEASURED_HEIGHTS = 3
"""How many multi-view fixes (the only ones with a measured height) a stand needs for eq. 5's
t_act. With fewer, the other fixes' heights are the last measured one held, the density's
lowest band is the whole stand, and its peak is wherever the crane stood densest: on the twin's
validation days (paper, seeds 1001 and 1003) eq. 5 put the 4 grasps seen by one camera role
only 21-35 s off, the 8 handlings with heights 0-10 s."""
RETURN_FIXES = 2
"""How many fixes after its hidden stretch show that a crane that reached in is back. One is
not enough at the twin's press: its far camera c1 saw a crane once in the middle of a grasp
there (seed 1003, 07:29:39), and the stretch before that sighting was taken for the reach-in,
20 s before the grasp."""
LOWERED_FIXES = 3
"""How many multi-view fixes at or below the site's handling height show that the gripper came
down (the handling gate). The gripper stays low for many seconds of a grasp or a release: on
the twin's paper days 1001, 1002 and 1003, every stand holding a true handling that had
multi-view fixes and was never hidden had at least 9 such fixes; every stand without one had
at most 2. On seed 1002 a loaded stop and an idle wait, the gripper at 1.8 m all along, each
had one fix at 1.44-1.46 m among 20-54, and the classifier called both releases."""
FRAMED_MARGIN_PX = 16.0
"""How far inside a camera's frame a crane's point must lie for the camera to be expected to see
the crane there (``stand_place``): nearer an edge, the crane's box is cut and the pose model may
miss it."""
SAME_VISIT_S = 10.0
"""A stand beginning this soon after the previous one ended is the same visit of the crane
(module docstring, one visit, one handling): the twin's hoists take 10 s to go down alone."""
SURE_HANDLING = 0.9
"""At a reach-in, a clip this sure of a grasp or a release decides over the crane's load: the
load is only the pipeline's own latest primitive, and one false grasp in the yard would turn
every reach-in after it the wrong way round. On the twin's validation days no reach-in clip
this sure named the wrong one of the two."""
WITNESS_WAIT_S = 10.0
"""How long a stand held for the carry witness waits for it to see the crane leave: the
witness needs ``workers.carrying.WINDOW_STEPS`` sightings, and a crane that drives out of
every view for longer is decided by its clip."""


class ActivityClassifier(Protocol):
    """Labels one proposal from its view clips (``workers.activity.OnnxActivityClassifier``)."""

    def classify(self, views: Sequence[NDArray[np.uint8]]) -> ActivityDecision: ...


class CarryClassifier(Protocol):
    """``workers.carrying.OnnxCarryClassifier``'s interface."""

    def probabilities(self, crops: Sequence[NDArray[np.uint8]]) -> NDArray[np.float64]: ...


class Perception(Protocol):
    """The front end (``workers.perception.FrontEnd``): one instant's frames to positions."""

    seconds: StageSeconds

    def step(self, time_: datetime, frames: Mapping[str, NDArray[np.uint8]]) -> PerceptionStep: ...


@dataclass(frozen=True)
class Decision:
    """How and when an emitted fact was decided (for latency, as if read at real pace)."""

    crane: str
    start: datetime
    end: datetime
    """The proposal's interval (for a streaming decision: the interval so far)."""
    cameras: tuple[str, ...]
    """The views classified."""
    activity: str
    confidence: float
    closed_at: datetime
    """The time of the frame whose step decided it (the closing fix, or the streaming check)."""
    processing_s: float
    """Wall seconds that step had spent when the decision was made."""
    clip_s: float
    classification_s: float
    streaming: bool
    """Decided before its stand closed: on a reach-in's return, or by streaming recognition."""
    evidence: tuple[EvidenceImage, ...] = ()
    """The keyframes of the views classified (``workers.evidence``), when the pipeline keeps
    evidence."""

    @property
    def decided_at(self) -> datetime:
        return self.closed_at + timedelta(seconds=self.processing_s)


class LoadSource(Protocol):
    """What the event store says a crane holds (the reach-in rule's load, module docstring;
    ``workers.loads``)."""

    def holding(self, crane: str, now: datetime, after: datetime | None) -> bool | None:
        """True if the store has ``crane`` holding a workpiece at ``now``, False if idle, None
        if it cannot tell: the crane in Error (awaiting an operator), or the store's state of
        it older than ``after``, the time of the pipeline's latest fact about it."""
        ...


class PipelineSink(Protocol):
    """Where the pipeline's output goes: telemetry every step, a fact when one is decided."""

    def positions(self, positions: Sequence[CranePosition]) -> None: ...

    def fact(self, fact: ActivityObserved, decision: Decision) -> None: ...


@dataclass(frozen=True)
class StreamingSettings:
    """Streaming recognition of open proposals (module docstring)."""

    min_fixes: int = 8
    every_fixes: int = 2
    threshold: float = 0.9
    agreeing_checks: int = 2

    def __post_init__(self) -> None:
        if self.min_fixes < 2 or self.every_fixes < 1 or self.agreeing_checks < 1:
            raise ValueError("streaming needs min_fixes >= 2, every_fixes >= 1, agreeing >= 1")
        if not 0.0 < self.threshold <= 1.0:
            raise ValueError(f"streaming threshold must be in (0, 1], got {self.threshold}")


@dataclass
class PipelineSeconds:
    """Wall seconds per stage, summed over steps (throughput; ``total`` is the pipeline's)."""

    decode: float = 0.0
    pose: float = 0.0
    tracking: float = 0.0
    localization: float = 0.0
    proposal: float = 0.0
    clips: float = 0.0
    """Cutting crops every step and assembling clips."""
    classification: float = 0.0
    carry: float = 0.0
    """The carry classifier on every crop (the carry witness; 0 without it)."""
    sink: float = 0.0
    steps: int = 0
    frames: int = 0

    @property
    def total(self) -> float:
        return (
            self.decode
            + self.pose
            + self.tracking
            + self.localization
            + self.proposal
            + self.clips
            + self.classification
            + self.carry
            + self.sink
        )

    def to_json(self) -> dict[str, float | int]:
        stages = ("decode", "pose", "tracking", "localization", "proposal", "clips")
        out: dict[str, float | int] = {s: round(getattr(self, s), 3) for s in stages}
        out["classification"] = round(self.classification, 3)
        out["carry"] = round(self.carry, 3)
        out["sink"] = round(self.sink, 3)
        out["total"] = round(self.total, 3)
        out["steps"], out["frames"] = self.steps, self.frames
        return out


@dataclass
class PipelineCounts:
    positions: int = 0
    proposals: int = 0
    """Proposals closed (at a move, a gap, or the end of the stream)."""
    classified: int = 0
    """Proposals (or open intervals, streaming) given to the classifier."""
    unseen: int = 0
    """Closed proposals no camera saw in ``MIN_VIEW_FRAMES`` frames: not classified (a reach-in
    stand its crane's load decides is not counted here but in ``reached_in``)."""
    raised: int = 0
    """Closed proposals whose gripper stayed above the site's handling height: not classified."""
    brief: int = 0
    """Closed proposals shorter than the site's ``min_handling_s``: not classified."""
    reached_in: int = 0
    """Facts the reach-in rule decided (``thresholds.reach_in_min_s``), clip or none."""
    passages: int = 0
    """Of those, facts of passages (``Proposal.passage``): the crane was seen neither going in
    nor coming out. Passages are not counted in ``proposals``."""
    facts: int = 0
    streaming_checks: int = 0
    streamed: int = 0
    """Facts emitted before their proposal closed: reach-ins decided on the crane's return, and
    streaming recognition's."""
    repeated: int = 0
    """Decisions not emitted: the handling of the crane's previous stand, seen again in the
    next (module docstring, one visit, one handling)."""
    held: int = 0
    """Stands held for the carry witness (module docstring, the carry witness)."""
    witnessed: int = 0
    """Of those, facts emitted as the crane's loads before and after said, against its clip."""
    witness_none: int = 0
    """Of those, handlings the clip called that the loads before and after ruled out."""

    def to_json(self) -> dict[str, int]:
        return dict(vars(self))


@dataclass(frozen=True)
class Crop:
    time: datetime
    image: NDArray[np.uint8]
    """(size, size, 3) RGB: ``CLIP_SIZE`` unless the pipeline cuts training crops."""
    keypoints: NDArray[np.float32] | None = None
    """(K, 3) the matched detection's keypoints in crop pixels (x, y, confidence): what KPGA's
    attention is trained against when the pipeline's own clips become training data."""


class CropBuffer:
    """The latest crops of each crane per camera, at most ``frames`` each (oldest dropped)."""

    def __init__(self, frames: int = BUFFER_FRAMES) -> None:
        if frames < 1:
            raise ValueError(f"a crop buffer holds at least one frame, not {frames}")
        self.frames = frames
        self._crops: dict[str, dict[str, deque[Crop]]] = {}

    def add(self, crane: str, camera: str, item: Crop) -> None:
        cameras = self._crops.setdefault(crane, {})
        cameras.setdefault(camera, deque(maxlen=self.frames)).append(item)

    def between(self, crane: str, start: datetime, end: datetime) -> dict[str, list[Crop]]:
        """Each camera's crops of ``crane`` with ``start <= time <= end``, by camera id."""
        found = {}
        for camera, crops in sorted(self._crops.get(crane, {}).items()):
            inside = [c for c in crops if start <= c.time <= end]
            if inside:
                found[camera] = inside
        return found

    def forget_before(self, crane: str, instant: datetime) -> None:
        for crops in self._crops.get(crane, {}).values():
            while crops and crops[0].time < instant:
                crops.popleft()

    def __len__(self) -> int:
        return sum(len(c) for cameras in self._crops.values() for c in cameras.values())


def matched_box(track: Track, detections: Detections | None) -> tuple[float, float, float, float]:
    """The box of the detection ``track`` matched this frame: the one whose keypoints it carries
    (a track keeps its last matched detection's keypoints); the filter's box if none is."""
    if detections is not None:
        for k in range(len(detections)):
            if np.array_equal(detections.keypoints[k], track.keypoints):
                x0, y0, x1, y1 = (float(v) for v in detections.boxes_xyxy[k])
                return x0, y0, x1, y1
    x0, y0, x1, y1 = (float(v) for v in track.box_xyxy)
    return x0, y0, x1, y1


def crane_crops(
    step: PerceptionStep,
    frames: Mapping[str, NDArray[np.uint8]],
    size: int = CLIP_SIZE,
    side_factor: float = SIDE_FACTOR,
) -> dict[str, dict[str, Crop]]:
    """Per crane, per camera: the crop around the box of the track the localizer gave it."""
    if step.assignment is None:
        return {}
    out: dict[str, dict[str, Crop]] = {}
    for crane, observations in step.assignment.observations.items():
        for observation in observations:
            camera = observation.camera_id
            image = frames.get(camera)
            track = next(
                (t for t in step.tracks.get(camera, ()) if t.track_id == observation.track_id),
                None,
            )
            if image is None or track is None:
                continue
            box = matched_box(track, step.detections.get(camera))
            if not all(map(math.isfinite, box)):
                continue
            window = crop_window(box, side_factor)
            points = np.array(track.keypoints, dtype=np.float64)
            points[:, :2] = window.to_crop(points[:, :2], size)
            out.setdefault(crane, {})[camera] = Crop(
                step.time, crop(image, window, size), points.astype(np.float32)
            )
    return out


def view_crops(
    crops: Mapping[str, Sequence[Crop]],
    min_view_frames: int = MIN_VIEW_FRAMES,
    frames: int = CLIP_FRAMES,
) -> dict[str, list[Crop]]:
    """Per camera with at least ``min_view_frames`` crops, ``frames`` of them sampled evenly."""
    return {
        camera: [seen[int(p)] for p in sample_positions(len(seen), frames)]
        for camera, seen in crops.items()
        if len(seen) >= min_view_frames
    }


def view_clips(
    crops: Mapping[str, Sequence[Crop]],
    min_view_frames: int = MIN_VIEW_FRAMES,
    frames: int = CLIP_FRAMES,
) -> dict[str, NDArray[np.uint8]]:
    """One (frames, S, S, 3) clip per camera with at least ``min_view_frames`` crops."""
    return {
        camera: np.stack([c.image for c in picked])
        for camera, picked in view_crops(crops, min_view_frames, frames).items()
    }


def observed_fact(
    site: Site,
    crane: str,
    fixes: Sequence[CranePosition],
    decision: ActivityDecision,
    hidden: tuple[datetime, datetime] | None = None,
) -> ActivityObserved:
    """The primitive at t_act, with a deterministic id: eq. 5 over the fixes, or, when the
    crane was hidden for a stretch of its stop (``Proposal.longest_hidden``: inside a furnace,
    at the press), the site's share of that stretch for the activity (``thresholds.grasp_at``
    or ``release_at``; 0.5, the middle, by default), and the same share of the stand when
    fewer than ``MEASURED_HEIGHTS`` of its fixes are multi-view (eq. 5 finds the gripper's
    lowest dwell, and the heights of one view's fixes are held, not measured).

    Where: a crane seen throughout stands where the median (x, y) of its fixes puts it (it
    stands still, and one view alone places it metres off now and then), at the height of the
    fix at t_act; a hidden one at the median x of its fixes and the y where it was last seen
    going in (``stand_point``), moved to another region's front where the cameras that saw it
    say it stood there (``stand_place``). If that stands before a
    furnace, the forging station or the exit of the site (``Site.reached_into``), the crane
    reached into it with its trolley: the primitive is placed inside, at
    ``Region.reach_point`` (no camera sees where; a piece released at the door would lie in
    the yard, and nothing is set down in front of a furnace's door).

    Its confidence is the decision's, clamped to [0, 1]; none for a decision no view clip was
    classified for (``reach_in_decision`` without a clip)."""
    thresholds = site.thresholds
    share = thresholds.grasp_at if decision.activity == "grasp" else thresholds.release_at
    if hidden is not None:
        vanished, reappeared = hidden
        t_act = _to_millisecond(vanished + (reappeared - vanished) * share)
        fix = _going_in(fixes, hidden)
    else:
        if sum(1 for f in fixes if f.quality == "multi_view") < MEASURED_HEIGHTS:
            # eq. 5 looks for the gripper's lowest dwell, and no height of it was measured
            first, last = fixes[0].time, fixes[-1].time
            t_act = _to_millisecond(first + (last - first) * share)
        else:
            t_act = representative_time(fixes)
        fix = min(fixes, key=lambda f: abs((f.time - t_act).total_seconds()))
    x, y = stand_place(site, fixes, hidden)
    region = site.reached_into(x, y)
    if region is not None:
        x, y = region.reach_point(x, y)
    return ActivityObserved(
        id=keyed_event_id(site.name, crane, "ActivityObserved", t_act),
        time=t_act,
        crane=crane,
        activity=decision.activity,
        x=x,
        y=y,
        z=fix.z,
        confidence=min(1.0, max(0.0, decision.confidence)) if decision.views else None,
    )


def _to_millisecond(time_: datetime) -> datetime:
    """The log keeps times to the millisecond: a fact's id must be the one its stored time
    gives."""
    return time_.replace(microsecond=time_.microsecond // 1000 * 1000)


def stand_point(
    fixes: Sequence[CranePosition], hidden: tuple[datetime, datetime] | None = None
) -> tuple[float, float]:
    """Where a crane stood (``observed_fact``): the median (x, y) of its fixes, or, hidden for
    a stretch, the median x of its fixes and the y where it was last seen going in.

    The bridge stands still while the trolley reaches in and out (y), so every fix of the stand,
    before and after the hidden stretch, sights one x. One far view alone places the bridge
    metres off now and then: at the twin's press, seen by its far camera only, the last fix
    going in put it in front of furnace 5 at two grasps of the validation day (seed 1003) and one
    of the held-out day (seed 1002), where the stand's median x put it at the press (an ad hoc
    replay of their telemetry; one furnace grasp of seed 1002, whose stand went on while the
    crane drove off unseen, went the other way).

    A stand with one fix before its hidden stretch is placed by its fixes after it. Such a
    crane never stood where it was seen going in: it was lost driving in, and the stand holds
    that one fix only because eq. 4 compares each fix's median over the last five, which still
    stood still when the crane came back. On the validation day of seed 1003 a crane lost 7 m
    before the press at 1.2 m/s came back out at it 34 s later; the median of those two fixes
    put its release in front of furnace 5, and its next grasp at the press failed (07:54). In
    an ad hoc replay of the validation days' proposals (seeds 1001, 1003, 1004), the 13 hidden
    stands holding a true handling with one fix going in were placed as well or better so,
    but for two at the press that stayed inside the forging station."""
    if hidden is None:
        return statistics.median(f.x for f in fixes), statistics.median(f.y for f in fixes)
    before = [f for f in fixes if f.time <= hidden[0]]
    after = [f for f in fixes if f.time >= hidden[1]]
    # seen once going in, it never stood there: it was lost driving in (above)
    placing = after if len(before) == 1 and after else fixes
    return statistics.median(f.x for f in placing), _going_in(fixes, hidden).y


def stand_place(
    site: Site, fixes: Sequence[CranePosition], hidden: tuple[datetime, datetime] | None
) -> tuple[float, float]:
    """Where a crane stood at its stop (``observed_fact``): ``stand_point``, but for a hidden
    stand before a region it reaches into, with ``thresholds.reach_in_slide_mm`` set. If a
    camera frames the crane in front of that region and never saw it, the stand moves along
    the rails to the nearest other such region's front, within that distance, that every
    camera framing it there did see; if there is none, it stays.

    A camera whose frame holds a place (``Site.cameras_framing``, at least ``FRAMED_MARGIN_PX``
    inside) and never saw the crane in a stand of many seconds says it stood elsewhere. The
    twin's press is framed by its far camera c1 only, 60 m off, where a pixel is 0.7 m of
    floor; c1's fixes of the reach-ins there lay 3-6 m short, in front of furnace 5, which c2
    frames too, 10-20 m off. The true furnace-5 stands of the validation days (paper, seeds
    1001, 1003 and 1004) were all seen by c2 or c3; on seed 1003, 5 of the 9 press stands seen
    by c1 alone were placed in furnace 5 (an ad hoc replay of the days' telemetry)."""
    x, y = stand_point(fixes, hidden)
    slide = site.thresholds.reach_in_slide_mm
    if hidden is None or slide is None:
        return x, y
    here = site.reached_into(x, y)
    saw = frozenset(camera for f in fixes for camera in f.cameras or ())
    if here is None or not saw:
        return x, y
    z = _going_in(fixes, hidden).z

    def unexplained(at_x: float) -> bool:
        framing = site.cameras_framing(at_x, y, z, FRAMED_MARGIN_PX)
        return framing is not None and not framing <= saw

    if not unexplained(here.front_x(x)):
        return x, y
    found: tuple[float, float] | None = None
    for region in site.regions:
        if region.kind == "yard" or region.name == here.name:
            continue
        front = region.front_x(x)
        distance = abs(front - x)
        reached = site.reached_into(front, y)
        if distance > slide or reached is None or reached.name != region.name:
            continue
        if not unexplained(front) and (found is None or distance < found[0]):
            found = (distance, front)
    return (found[1], y) if found is not None else (x, y)


def _going_in(fixes: Sequence[CranePosition], hidden: tuple[datetime, datetime]) -> CranePosition:
    """The crane's last fix before its hidden stretch; for a passage's stand, seen only coming
    out (``passage_stand``), its first fix after."""
    before = [f for f in fixes if f.time <= hidden[0]]
    if not before:
        return min(fixes, key=lambda f: f.time)
    return max(before, key=lambda f: f.time)


def passage_stand(site: Site, passage: Proposal) -> Proposal | None:
    """The stand a passage (``Proposal.passage``) may have hidden (module docstring, passages):
    at its end, where the crane came back in sight, if that stands before a region a crane
    reaches into (``Site.reached_into``); else None. The stand is that one fix, hidden for the
    passage's stretch."""
    reappeared = passage.fixes[-1]
    if site.reached_into(reappeared.x, reappeared.y) is None:
        return None
    return Proposal(passage.crane, passage.start, passage.end, (reappeared,), passage.hidden)


def reach_in_decision(
    holding: bool | None, classified: ActivityDecision | None, *, by_clip: bool = True
) -> ActivityDecision | None:
    """The primitive of a stand the crane reached in at (module docstring, the reach-in rule):
    the classifier's when it is at least ``SURE_HANDLING`` sure of a grasp or a release; else
    from the crane's load when it is known, else the likelier handling by the classifier, with
    the classifier's probability of a handling as confidence. ``None``: nothing tells.
    ``by_clip=False``: the load alone says which (the clip only gives the confidence), and
    nothing tells before the crane's first primitive."""
    if (
        by_clip
        and classified is not None
        and classified.activity in EMITTED
        and classified.confidence >= SURE_HANDLING
    ):
        return classified
    if holding is None and (classified is None or not by_clip):
        return None
    if holding is None:
        assert classified is not None
        p = classified.probabilities
        activity = "grasp" if p["grasp"] >= p["release"] else "release"
    else:
        activity = "release" if holding else "grasp"
    if classified is None:
        return ActivityDecision(activity, 0.0, {}, ())
    handling = classified.probabilities["grasp"] + classified.probabilities["release"]
    return ActivityDecision(activity, handling, classified.probabilities, classified.views)


def _back_in_sight(run: Proposal) -> bool:
    """Whether the crane has been seen ``RETURN_FIXES`` times since its run's longest hidden
    stretch so far (module docstring, reach-ins on return)."""
    hidden = run.longest_hidden
    assert hidden is not None
    return sum(1 for f in run.fixes if f.time >= hidden[1]) >= RETURN_FIXES


def _leans_against(decision: ActivityDecision) -> bool:
    """Whether the clip behind a load's ``decision`` calls it the other handling: that is the
    likeliest of its three labels."""
    p = decision.probabilities
    if not p:
        return False
    other = "release" if decision.activity == "grasp" else "grasp"
    return max(p, key=lambda label: p[label]) == other


@dataclass
class _Streamed:
    """Streaming state of one crane's open run (identified by its start)."""

    start: datetime
    label: str | None = None
    agreeing: int = 0
    emitted: bool = False
    reach_in_checked: bool = False
    """Whether the reach-in rule has had its say on the run (once, when the crane came back)."""


@dataclass(frozen=True)
class _Held:
    """A closed stand waiting for the carry witness to see its crane leave."""

    proposal: Proposal
    decision: ActivityDecision | None
    """The clip's decision, if the stand had a clip."""
    cameras: tuple[str, ...]
    clip_s: float
    classification_s: float
    before: bool
    """What the witness saw the crane carry as it came."""


def fits_load(decision: ActivityDecision | None, before: bool) -> bool:
    """Whether ``decision`` is a handling a crane that came carrying (or not) can do."""
    if decision is None or decision.activity not in EMITTED:
        return False
    return (decision.activity == "grasp") != before


@dataclass(frozen=True)
class StepResult:
    perceived: PerceptionStep
    proposals: tuple[Proposal, ...]
    """Proposals closed this step."""
    decisions: tuple[Decision, ...]
    """Facts emitted this step."""


@dataclass
class SitePipeline:
    """The streaming pipeline of one site (module docstring)."""

    site: Site
    front: Perception
    classifier: ActivityClassifier
    sink: PipelineSink
    streaming: StreamingSettings | None = None
    reach_ins_on_return: bool = True
    """Decide a stand the reach-in rule takes by the crane's load when the crane comes back in
    sight, not when it drives off (module docstring, reach-ins on return)."""
    min_view_frames: int = MIN_VIEW_FRAMES
    buffer_frames: int = BUFFER_FRAMES
    seconds: PipelineSeconds = field(default_factory=PipelineSeconds)
    counts: PipelineCounts = field(default_factory=PipelineCounts)
    on_classified: Callable[[Proposal, ActivityDecision, tuple[str, ...]], None] | None = None
    """Told of every classification (the interval, the fused and per-view decision, the views),
    ``none`` and unemitted ones included: diagnostics."""
    keep_evidence: bool = True
    """Give each emitted fact's ``Decision`` its keyframes (two JPEG encodes per view)."""
    loads: LoadSource | None = None
    """Where the reach-in rule reads a crane's load first: the store, corrected by operators.
    Where it cannot tell (or None), the pipeline's own latest primitive says."""
    crop_size: int = CLIP_SIZE
    crop_side_factor: float = SIDE_FACTOR
    """How crops are cut: the classifier's input unless the pipeline's own clips are being
    kept as training data (``training.pipeline_clips``: the wider stored window)."""
    carry: CarryClassifier | None = None
    """The carry witness's classifier (module docstring, the carry witness); None: no witness."""

    def __post_init__(self) -> None:
        if self.carry is not None and (
            self.crop_size != CLIP_SIZE or self.crop_side_factor != SIDE_FACTOR
        ):
            raise ValueError(
                "the carry witness reads the classifier's crops; it cannot run while the "
                f"pipeline cuts {self.crop_size} px crops at {self.crop_side_factor:g} x the box"
            )
        self.witness = CarryWitness()
        self._held: list[_Held] = []
        thresholds = self.site.thresholds
        self.proposals = ProposalTracker(
            thresholds.theta_mm,
            smoothing_fixes=thresholds.stillness_median_fixes,
            passages=thresholds.reach_in_min_s is not None,
        )
        self.crops = CropBuffer(self.buffer_frames)
        self._last_fix: dict[str, datetime] = {}
        self._streamed: dict[str, _Streamed] = {}
        self._emitted: dict[str, deque[str]] = {}
        """Per crane, the ids of its latest facts: a fact is never emitted twice."""
        self._latest: dict[str, ActivityObserved] = {}
        """Per crane, its latest emitted primitive: its own idea of the load (the reach-in
        rule), and what the store must have folded before its word counts."""
        self._stand_ends: dict[str, datetime] = {}
        """Per crane, where the stand of its latest emitted primitive (``_latest``) ended."""
        self._last_time: datetime | None = None
        self._frames: Mapping[str, NDArray[np.uint8]] = {}
        """The latest step's frames: a fact's keyframes show its camera's frame as decided."""

    def step(
        self, time_: datetime, frames: Mapping[str, NDArray[np.uint8]], *, decode_s: float = 0.0
    ) -> StepResult:
        """One synchronised instant: (H, W, 3) uint8 RGB frames by camera id, and the seconds
        the caller spent decoding them (charged to this step's processing)."""
        began = time.perf_counter() - decode_s
        seconds = self.seconds
        seconds.decode += decode_s
        before = _front_seconds(self.front.seconds)
        perceived = self.front.step(time_, frames)
        after = _front_seconds(self.front.seconds)
        seconds.pose += after[0] - before[0]
        seconds.tracking += after[1] - before[1]
        seconds.localization += after[2] - before[2]
        seconds.steps += 1
        seconds.frames += len(frames)
        self._last_time = time_
        self._frames = frames

        mark = time.perf_counter()
        cut = crane_crops(perceived, frames, self.crop_size, self.crop_side_factor)
        for crane, by_camera in cut.items():
            for camera, item in by_camera.items():
                self.crops.add(crane, camera, item)
        seconds.clips += time.perf_counter() - mark
        if self.carry is not None:
            mark = time.perf_counter()
            self._witness_step(time_, cut, self.carry)
            seconds.carry += time.perf_counter() - mark

        mark = time.perf_counter()
        self.sink.positions(perceived.positions)
        seconds.sink += time.perf_counter() - mark
        self.counts.positions += len(perceived.positions)

        mark = time.perf_counter()
        closed: list[Proposal] = []
        grown: list[str] = []
        for position in perceived.positions:
            closed.extend(self.proposals.update(position))
            if position.quality != "predicted":
                self._last_fix[position.crane] = position.time
                grown.append(position.crane)
        seconds.proposal += time.perf_counter() - mark

        decisions = [d for p in closed if (d := self._closed(p, time_, began)) is not None]
        decisions.extend(self._witnessed(time_, began))
        runs = {crane: self.proposals.open_run(crane) for crane in self._last_fix}
        if self.streaming is not None or self.reach_ins_on_return:
            decisions.extend(
                d
                for crane in grown
                if (run := runs[crane]) is not None
                and (d := self._decide_open(run, time_, began)) is not None
            )
        for crane, last in self._last_fix.items():
            run = runs[crane]
            # a stand held for the witness keeps its crops for its fact's keyframes
            held = [h.proposal.start for h in self._held if h.proposal.crane == crane]
            self.crops.forget_before(crane, min([run.start if run is not None else last, *held]))
        return StepResult(perceived, tuple(closed), tuple(decisions))

    def finish(self) -> list[Decision]:
        """The stream is over: close every open proposal and decide it (at the last step)."""
        if self._last_time is None:
            return []
        began = time.perf_counter()
        closed = self.proposals.close_all()
        last = self._last_time
        decisions = [d for p in closed if (d := self._closed(p, last, began)) is not None]
        decisions.extend(self._witnessed(last, began, final=True))
        self._streamed.clear()
        return decisions

    # ----------------------------------------------------------------------------------------

    def _closed(self, proposal: Proposal, now: datetime, began: float) -> Decision | None:
        if proposal.passage:
            return self._passed(proposal, now, began)
        self.counts.proposals += 1
        streamed = self._streamed.pop(proposal.crane, None)
        if streamed is not None and streamed.start == proposal.start and streamed.emitted:
            return None
        if not self._lowered(proposal):
            self.counts.raised += 1
            return None
        if self._brief(proposal):
            self.counts.brief += 1
            return None
        reached_in = self._reached_in(proposal)
        decision, cameras, clip_s, classification_s = self._decide(proposal, reached_in)
        if self.carry is not None and not reached_in:
            before = self.witness.before(proposal.crane, proposal.start)
            if before is not None and not fits_load(decision, before):
                held = _Held(proposal, decision, cameras, clip_s, classification_s, before)
                self._held.append(held)
                self.counts.held += 1
                return None
        if decision is None:
            # no clip to classify, or reached in but neither its load nor a clip says how
            self.counts.unseen += 1
            return None
        if decision.activity not in EMITTED:
            return None
        if reached_in:
            self.counts.reached_in += 1
        return self._emit(proposal, decision, cameras, now, began, clip_s, classification_s, False)

    def _passed(self, passage: Proposal, now: datetime, began: float) -> Decision | None:
        """A passage's fact, if the reach-in rule takes its stand (module docstring, passages):
        by the crane's load alone, as nothing of the crane was seen while it handled."""
        stand = passage_stand(self.site, passage)
        if stand is None or not self._reached_in(stand):
            return None
        decision = reach_in_decision(self._load(stand.crane, stand.start), None, by_clip=False)
        if decision is None:
            return None  # no load known yet: a passage is no evidence of which handling
        record = self._emit(stand, decision, (), now, began, 0.0, 0.0, False)
        if record is not None:
            self.counts.passages += 1
            self.counts.reached_in += 1
        return record

    def _decide(
        self,
        proposal: Proposal,
        reached_in: bool,
        *,
        by_clip: bool = True,
        load: bool | None = None,
    ) -> tuple[ActivityDecision | None, tuple[str, ...], float, float]:
        """The proposal's clips classified, and the reach-in rule applied if it reached in
        (``reach_in_decision``, ``by_clip``; the crane's ``load`` if the caller already asked
        for it): the decision (None if nothing says), the views classified, the clip and
        classification seconds."""
        outcome = self._classify(proposal)
        classified: ActivityDecision | None = None
        cameras: tuple[str, ...] = ()
        clip_s = classification_s = 0.0
        if outcome is not None:
            classified, cameras, clip_s, classification_s = outcome
            self._notify(proposal, classified, cameras)
        if not reached_in:
            return classified, cameras, clip_s, classification_s
        if load is None:
            load = self._load(proposal.crane, proposal.start)
        decision = reach_in_decision(load, classified, by_clip=by_clip)
        return decision, cameras, clip_s, classification_s

    def _load(self, crane: str, before: datetime) -> bool | None:
        """Whether ``crane`` holds a workpiece at the stand that began at ``before``: what the
        carry witness saw it carry just before then, where it is sure; else the store's word
        where it has one (an operator's correction included), else the crane's latest emitted
        primitive."""
        if self.carry is not None:
            seen = self.witness.before(crane, before)
            if seen is not None:
                return seen
        told = self._told(crane)
        if told is not None:
            return told
        latest = self._latest.get(crane)
        return None if latest is None else latest.activity == "grasp"

    def _told(self, crane: str) -> bool | None:
        """Whether the store says ``crane`` holds a workpiece, once it has folded the crane's
        latest emitted primitive; None where it cannot tell or there is no view of it."""
        if self.loads is None or self._last_time is None:
            return None
        latest = self._latest.get(crane)
        return self.loads.holding(crane, self._last_time, None if latest is None else latest.time)

    def _decide_open(self, run: Proposal, now: datetime, began: float) -> Decision | None:
        """A crane's open run decided before it closes, if it can be: a reach-in on the crane's
        return (``reach_ins_on_return``), else streaming recognition (``streaming``)."""
        state = self._streamed.get(run.crane)
        if state is None or state.start != run.start:
            state = self._streamed[run.crane] = _Streamed(run.start)
        if state.emitted:
            return None
        if (
            self.reach_ins_on_return
            and not state.reach_in_checked
            and self._reached_in(run)
            and _back_in_sight(run)
        ):
            state.reach_in_checked = True
            return self._on_return(run, state, now, began)
        if self.streaming is None:
            return None
        return self._stream(run, state, self.streaming, now, began)

    def _on_return(
        self, run: Proposal, state: _Streamed, now: datetime, began: float
    ) -> Decision | None:
        """A reach-in decided by the crane's load, now that it is back in sight (module
        docstring, reach-ins on return)."""
        # The clip so far shows the crane going in, not coming out with or without the piece:
        # on the validation day (paper, seed 1003) it was sure of the wrong handling at a
        # furnace grasp, whose whole clip was sure of the right one. So it does not decide
        # here; but where it calls it the other handling, the close, with the whole clip, does.
        load = self._load(run.crane, run.start)
        if load is None:
            return None  # no load yet: the stand's close decides, with its whole clip
        decision, cameras, clip_s, classification_s = self._decide(
            run, True, by_clip=False, load=load
        )
        assert decision is not None  # the load is known: it decides
        if _leans_against(decision):
            return None
        state.emitted = True
        self.counts.reached_in += 1
        self.counts.streamed += 1
        return self._emit(run, decision, cameras, now, began, clip_s, classification_s, True)

    def _stream(
        self,
        run: Proposal,
        state: _Streamed,
        settings: StreamingSettings,
        now: datetime,
        began: float,
    ) -> Decision | None:
        """Streaming recognition's check of the open run (module docstring). It waits for the
        gripper to come down: a run that has not been low yet is not handling so far."""
        count = len(run.fixes)
        if count < settings.min_fixes or self._brief(run) or not self._lowered(run):
            return None
        if (count - settings.min_fixes) % settings.every_fixes:
            return None
        self.counts.streaming_checks += 1
        outcome = self._classify(run)
        if outcome is None:
            return None
        decision, cameras, clip_s, classification_s = outcome
        self._notify(run, decision, cameras)
        confident = decision.activity in EMITTED and decision.confidence >= settings.threshold
        if confident and decision.activity == state.label:
            state.agreeing += 1
        else:
            state.label = decision.activity if confident else None
            state.agreeing = 1 if confident else 0
        if state.agreeing < settings.agreeing_checks:
            return None
        state.emitted = True
        self.counts.streamed += 1
        return self._emit(run, decision, cameras, now, began, clip_s, classification_s, True)

    def _witness_step(
        self, time_: datetime, cut: Mapping[str, Mapping[str, Crop]], carry: CarryClassifier
    ) -> None:
        """Every crop of this step asked whether its crane carries a workpiece."""
        seen = [
            (crane, camera, item) for crane, views in cut.items() for camera, item in views.items()
        ]
        if not seen:
            return
        probabilities = carry.probabilities([item.image for _, _, item in seen])
        for (crane, camera, _), p in zip(seen, probabilities, strict=True):
            self.witness.add(crane, Sighting(time_, camera, float(p)))

    def _witnessed(self, now: datetime, began: float, *, final: bool = False) -> list[Decision]:
        """The held stands the witness can now decide, or that waited long enough (all of them
        when the stream is over): decided by the loads before and after where it saw both,
        else by the clip (module docstring, the carry witness)."""
        decisions = []
        waiting = []
        for held in self._held:
            proposal = held.proposal
            after = self.witness.after(proposal.crane, proposal.end)
            waited = (now - proposal.end).total_seconds()
            if after is None and waited < WITNESS_WAIT_S and not final:
                waiting.append(held)
                continue
            decision = held.decision
            if after is not None:
                implied = implied_handling(held.before, after)
                if implied == "none":
                    if decision is not None and decision.activity in EMITTED:
                        self.counts.witness_none += 1
                    continue
                p = decision.probabilities if decision is not None else {}
                views = decision.views if decision is not None else ()
                decision = ActivityDecision(implied, float(p.get(implied, 0.0)), p, views)
                self.counts.witnessed += 1
            if decision is None or decision.activity not in EMITTED:
                continue
            record = self._emit(
                proposal,
                decision,
                held.cameras,
                now,
                began,
                held.clip_s,
                held.classification_s,
                False,
            )
            if record is not None:
                decisions.append(record)
        self._held = waiting
        return decisions

    def proposal_crops(self, proposal: Proposal) -> dict[str, list[Crop]]:
        """Each camera's crops of the proposal's crane over its interval, but those of its
        outliers (``Proposal.outliers``: what was seen then was not this crane)."""
        found = self.crops.between(proposal.crane, proposal.start, proposal.end)
        if not proposal.outliers:
            return found
        aside = set(proposal.outliers)
        kept = {
            camera: [c for c in crops if c.time not in aside] for camera, crops in found.items()
        }
        return {camera: crops for camera, crops in kept.items() if crops}

    def _lowered(self, proposal: Proposal) -> bool:
        """Whether the gripper may have come down to handle (module docstring, the gate)."""
        limit = self.site.thresholds.handling_height_mm
        if limit is None or proposal.hidden:
            # a crane hidden at its stop may have come down unseen
            return True
        heights = [f.z for f in proposal.fixes if f.quality == "multi_view"]
        low = sum(1 for z in heights if z <= limit)
        return low >= min(LOWERED_FIXES, len(heights))

    def _brief(self, proposal: Proposal) -> bool:
        """Whether the stand is too short to hold a handling (module docstring, the gates)."""
        return proposal.duration_s < self.site.thresholds.min_handling_s

    def _reached_in(self, proposal: Proposal) -> bool:
        """Whether the crane reached into a furnace, the press or the exit at this stand
        (module docstring, the reach-in rule)."""
        thresholds = self.site.thresholds
        low, high = thresholds.reach_in_min_s, thresholds.reach_in_max_s
        hidden = proposal.longest_hidden
        if low is None or hidden is None:
            return False
        seconds = (hidden[1] - hidden[0]).total_seconds()
        if seconds < low or (high is not None and seconds > high):
            return False
        return self.site.reached_into(*stand_point(proposal.fixes, hidden)) is not None

    def _classify(
        self, proposal: Proposal
    ) -> tuple[ActivityDecision, tuple[str, ...], float, float] | None:
        mark = time.perf_counter()
        clips = view_clips(self.proposal_crops(proposal), self.min_view_frames)
        clip_s = time.perf_counter() - mark
        self.seconds.clips += clip_s
        if not clips:
            return None
        mark = time.perf_counter()
        decision = self.classifier.classify(list(clips.values()))
        classification_s = time.perf_counter() - mark
        self.seconds.classification += classification_s
        self.counts.classified += 1
        return decision, tuple(clips), clip_s, classification_s

    def _notify(
        self, proposal: Proposal, decision: ActivityDecision, cameras: tuple[str, ...]
    ) -> None:
        if self.on_classified is not None:
            self.on_classified(proposal, decision, cameras)

    def _emit(
        self,
        proposal: Proposal,
        decision: ActivityDecision,
        cameras: tuple[str, ...],
        now: datetime,
        began: float,
        clip_s: float,
        classification_s: float,
        streaming: bool,
    ) -> Decision | None:
        if self._seen_again(proposal, decision.activity):
            self.counts.repeated += 1
            return None
        fact = observed_fact(
            self.site, proposal.crane, proposal.fixes, decision, proposal.longest_hidden
        )
        recent = self._emitted.setdefault(proposal.crane, deque(maxlen=RECENT_FACTS))
        if fact.event_id in recent:
            return None
        recent.append(fact.event_id)
        evidence: tuple[EvidenceImage, ...] = ()
        if self.keep_evidence:
            crops = self.crops.between(proposal.crane, proposal.start, proposal.end)
            # a reach-in fact without a clip still shows the few crops its stand has
            shown = cameras or tuple(crops)
            evidence = keyframes(
                {camera: [(c.time, c.image) for c in crops.get(camera, [])] for camera in shown},
                {camera: self._frames[camera] for camera in shown if camera in self._frames},
                self._last_time or now,
                fact.time,
            )
        record = Decision(
            crane=proposal.crane,
            start=proposal.start,
            end=proposal.end,
            cameras=cameras,
            activity=decision.activity,
            confidence=float(fact.confidence or 0.0),
            closed_at=now,
            processing_s=time.perf_counter() - began,
            clip_s=clip_s,
            classification_s=classification_s,
            streaming=streaming,
            evidence=evidence,
        )
        mark = time.perf_counter()
        self.sink.fact(fact, record)
        self.seconds.sink += time.perf_counter() - mark
        self.counts.facts += 1
        self._latest[proposal.crane] = fact
        self._stand_ends[proposal.crane] = proposal.end
        return record

    def _seen_again(self, proposal: Proposal, activity: str) -> bool:
        """Whether ``activity`` at ``proposal`` is the handling of the crane's previous stand
        seen again (module docstring, one visit, one handling)."""
        latest = self._latest.get(proposal.crane)
        if latest is None or latest.activity != activity:
            return False
        gap = (proposal.start - self._stand_ends[proposal.crane]).total_seconds()
        if gap == 0.0:
            # a passage's stand ends where the crane came back in sight, and the stand it
            # makes there begins: the end of that visit (module docstring, passages)
            return True
        return gap <= SAME_VISIT_S and self._told(proposal.crane) == (activity == "grasp")


def _front_seconds(seconds: StageSeconds) -> tuple[float, float, float]:
    return seconds.pose, seconds.tracking, seconds.localization
