"""The activity classifier's data as the live pipeline cuts it: clips of its own proposals.

``training.activity_data`` cuts clips over the true stationary intervals, around the true crane
boxes: what a perfect detector and a perfect localizer would give. The pipeline classifies
something else: the intervals its proposal rule finds in its own telemetry, around the boxes
the pose model found. Those include runs bridged over a crane hidden in a furnace
(``workers.proposal``: the crane goes in empty and comes out holding), a parked crane seen a
few pixels wide at the far end of a view, and stands that begin or end a few seconds off the
true ones. ``forgetrace sim evaluate`` showed a classifier trained on truth clips alone calling
most bridged furnace handlings ``none`` and many far parked stands grasps or releases, so
these clips are cut as training data too.

``extract_pipeline_clips`` runs the real pipeline over a generated run (the shipped pose model,
SORT, the localizer, the proposal rule and the handling and duration gates, exactly as ``sim
evaluate`` does) and keeps, for every proposal the pipeline would classify, the view clips it
would classify: the same cameras and the same sampled frames, but cut at the training crops'
wider stored window (``STORED_SIDE_FACTOR``, ``STORED_SIZE``) so training can jitter it, with
the matched detections' keypoints for KPGA's attention. The classifier itself is not run: what the
pipeline proposes does not depend on it.

Labels come from the run's truth: a proposal of crane C over [start, end] is a grasp (release)
if the truth has exactly one handling by C within ``LABEL_SLACK_S`` of it, ``none`` if it has
none. A proposal holding two handlings (a grasp and the release after it, bridged into one
stand) is left out: no single label is right for it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path
from typing import Final

import numpy as np
from numpy.typing import NDArray

from backend.domain.events import BadEvent, iter_jsonl, parse_derived
from backend.domain.timestamps import format_time
from training.activity_data import ActivityDataError, ClipRecord, ViewClip
from workers.activity import LABELS, ActivityDecision
from workers.clips import STORED_SIDE_FACTOR, STORED_SIZE
from workers.pipeline import Crop, SitePipeline, view_crops
from workers.proposal import Proposal

LABEL_SLACK_S: Final = 1.0
"""One frame at 1 FPS: a stand's first or last fix may be the frame beside the handling."""
SOURCE: Final = "pipeline"
"""``ClipRecord.source`` of these clips (the truth-cut ones are ``truth``)."""


@dataclass(frozen=True)
class Handling:
    crane: str
    activity: str
    time: datetime


def true_handlings(run_dir: Path) -> list[Handling]:
    """The run's grasps and releases from ``truth/events.jsonl`` (the truth's derived events,
    read as ``forgetrace evaluate`` reads them)."""
    path = run_dir / "truth" / "events.jsonl"
    found = []
    try:
        for number, obj in iter_jsonl(path.read_text(encoding="utf-8").splitlines()):
            try:
                event = parse_derived(obj)
            except BadEvent as exc:
                raise BadEvent(f"line {number}: {exc}") from exc
            if event.type in ("Grasp", "Release"):
                if event.crane is None:
                    raise BadEvent(f"line {number}: a {event.type} names no crane")
                found.append(Handling(event.crane, event.type.lower(), event.time))
    except (OSError, UnicodeDecodeError, BadEvent) as exc:
        raise ActivityDataError(f"{path}: cannot read the true events ({exc})") from exc
    return found


def label_of(proposal: Proposal, handlings: Sequence[Handling]) -> Handling | str | None:
    """The true handling inside the proposal, ``"none"`` if there is none, None if several."""
    slack = timedelta(seconds=LABEL_SLACK_S)
    inside = [
        h
        for h in handlings
        if h.crane == proposal.crane and proposal.start - slack <= h.time <= proposal.end + slack
    ]
    if not inside:
        return "none"
    return inside[0] if len(inside) == 1 else None


class _Unclassified:
    """Stands in for the classifier: the pipeline's proposals do not depend on its answer. It
    answers in full, every primitive's probability, as the reach-in rule reads them all."""

    def classify(self, views: Sequence[NDArray[np.uint8]]) -> ActivityDecision:
        sure = {label: float(label == "none") for label in LABELS}
        return ActivityDecision("none", 1.0, sure, tuple(dict(sure) for _ in views))


def _keypoints(crops: Sequence[Crop]) -> NDArray[np.float32]:
    rows = [np.zeros((3, 3), np.float32) if c.keypoints is None else c.keypoints[:3] for c in crops]
    return np.stack(rows).astype(np.float32)


def extract_pipeline_clips(
    run_dir: Path,
    pose_model: Path,
    *,
    threads: int = 1,
    log: Callable[[str], None] | None = None,
) -> Iterator[ViewClip]:
    """Every view clip the pipeline would classify over ``run_dir`` (module docstring)."""
    from backend.sites import load_site
    from workers.perception import FrontEnd, pipeline_estimator
    from workers.replay import replay_videos
    from workers.sinks import CollectingSink

    run_dir = Path(run_dir)
    videos = sorted((run_dir / "cameras").glob("*.mp4"))
    if not videos:
        raise ActivityDataError(f"{run_dir / 'cameras'}: no camera videos (*.mp4)")
    handlings = true_handlings(run_dir)
    site = load_site(run_dir / "site.yaml")
    pipeline = SitePipeline(
        site,
        FrontEnd(site, pipeline_estimator(pose_model, threads)),
        _Unclassified(),
        CollectingSink(),
        keep_evidence=False,
        reach_ins_on_return=False,  # every stand's whole clip, cut when it closes
        crop_size=STORED_SIZE,
        crop_side_factor=STORED_SIDE_FACTOR,
    )
    clips: list[ViewClip] = []
    ambiguous = 0

    def keep(proposal: Proposal, _: ActivityDecision, views: tuple[str, ...]) -> None:
        nonlocal ambiguous
        label = label_of(proposal, handlings)
        if label is None:
            ambiguous += 1
            return
        seen = pipeline.proposal_crops(proposal)
        picked = view_crops(seen, pipeline.min_view_frames)
        for camera in views:
            crops = picked[camera]
            record = ClipRecord(
                run=run_dir.name,
                crane=proposal.crane,
                camera=camera,
                label=label if isinstance(label, str) else label.activity,
                start=format_time(proposal.start),
                end=format_time(proposal.end),
                handling_time=None if isinstance(label, str) else format_time(label.time),
                frames_seen=len(seen[camera]),
                times=tuple(format_time(c.time) for c in crops),
                source=SOURCE,
            )
            clips.append(ViewClip(record, np.stack([c.image for c in crops]), _keypoints(crops)))

    pipeline.on_classified = keep
    replay_videos(videos, 1.0 / site.cameras[0].fps, pipeline)
    if log is not None:
        log(
            f"{run_dir.name}: {pipeline.counts.proposals} proposals, "
            f"{pipeline.counts.classified} classified, {ambiguous} with two handlings left out"
        )
    yield from clips
