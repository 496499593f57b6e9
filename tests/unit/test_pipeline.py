"""The site pipeline (``workers.pipeline``): crops per crane and camera, proposals, clips, facts.

The front end is replaced by a script of hand-built perception steps (tracks, detections, the
localizer's assignment, positions) and the classifier by a fake that records the clips it is
given, so each test says exactly which crops a proposal's clip must hold, when the fact is
decided and what it says. The front end's own routing is tested in ``test_perception``; one
test here checks that the step it returns carries the localizer's assignment.
"""

from __future__ import annotations

import statistics
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any, Literal

import numpy as np
import pytest
from numpy.typing import NDArray

from backend.domain.events import ActivityObserved, CranePosition, Fact, keyed_event_id
from backend.domain.site import Site, Thresholds
from backend.sites import default_site
from sim.examples import START
from workers.activity import LABELS, ActivityDecision, representative_time
from workers.clips import CLIP_FRAMES, CLIP_SIZE, SIDE_FACTOR, crop, crop_window, sample_positions
from workers.detections import CRANE, Detections
from workers.localization import Observation, StepAssignment
from workers.perception import FrontEnd, PerceptionStep, StageSeconds
from workers.pipeline import (
    LOWERED_FIXES,
    WITNESS_WAIT_S,
    Crop,
    CropBuffer,
    Decision,
    LoadSource,
    SitePipeline,
    StreamingSettings,
    crane_crops,
    matched_box,
    observed_fact,
    reach_in_decision,
    view_clips,
)
from workers.proposal import Proposal
from workers.sinks import CollectingSink, EmitterSink, StoreSink
from workers.tracking import Track

_PAPER_SHOP = default_site()
SITE = _PAPER_SHOP.model_copy(
    update={
        "thresholds": _PAPER_SHOP.thresholds.model_copy(
            update={
                "handling_height_mm": None,
                "stillness_median_fixes": 1,
                "min_handling_s": 0,
                "reach_in_min_s": None,
                "reach_in_max_s": None,
                "reach_in_slide_mm": None,
                "grasp_at": 0.5,
                "release_at": 0.5,
            }
        )
    }
)
"""The paper's shop without the handling and duration gates and the reach-in rule, a handling
made out of sight placed in the middle of its hidden stretch, and with eq. 4
on the raw fixes
(the scripts' stops start and end at the fix they say): most tests here are about everything
else."""
CRANE_ID = "crane-1"
HEIGHT, WIDTH = 240, 320
Box = tuple[float, float, float, float]


def at(k: int) -> datetime:
    return START + timedelta(seconds=k)


def image(camera: str, k: int) -> NDArray[np.uint8]:
    """A frame that differs per camera and per instant, so a crop names its frame."""
    rng = np.random.default_rng([ord(camera[-1]), k])
    return rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)


def box_of(camera: str, k: int) -> Box:
    """Where the camera's detector boxes the crane at instant k (moving a pixel a step)."""
    x = 40.0 + 10 * ord(camera[-1]) % 100 + k
    return (x, 60.0, x + 30.0, 100.0)


@dataclass(frozen=True)
class Instant:
    position: CranePosition | None
    cameras: tuple[str, ...]
    """The cameras whose track the localizer gave the crane."""


def stop_and_go(
    stop: range = range(5, 15),
    end: int = 20,
    seen_by: Mapping[str, set[int]] | None = None,
    down: int = 2,
) -> list[Instant]:
    """crane-1 moving 2 m a step, standing still over ``stop`` (10 mm of jitter; hoist down
    to the floor for ``down`` steps in the middle), then moving again. c1 and c3 see it
    throughout, c2 only where ``seen_by`` says (default: two instants of the stop)."""
    seen_by = seen_by or {"c1": set(range(end)), "c2": {7, 8}, "c3": set(range(end))}
    instants = []
    middle = stop.start + len(stop) // 2
    lowered = range(middle - 1, middle - 1 + down)
    for k in range(end):
        if k < stop.start:
            x, z = 10_000.0 + 2_000 * k, 3_000.0
        elif k in stop:
            x = 10_000.0 + 2_000 * stop.start + 10 * (k % 2)
            z = 0.0 if k in lowered else 3_000.0
        else:
            x, z = 10_000.0 + 2_000 * (stop.start + k - stop.stop + 1), 3_000.0
        cameras = tuple(c for c in ("c1", "c2", "c3") if k in seen_by[c])
        position = CranePosition(
            time=at(k),
            crane=CRANE_ID,
            x=x,
            y=8_000.0 + 5 * (k % 3),
            z=z,
            cameras=cameras,
            quality="multi_view",
        )
        instants.append(Instant(position, cameras))
    return instants


class ScriptedFront:
    """A front end that plays a script: each step's tracks, detections and assignment.

    Each track's filter box is 8 px off its detection's box, so a crop cut from the filter's
    box instead of the detection's shows."""

    def __init__(self, script: Sequence[Instant]) -> None:
        self.script = {i.position.time: i for i in script if i.position is not None}
        self.seconds = StageSeconds()

    def step(self, time_: datetime, frames: Mapping[str, NDArray[np.uint8]]) -> PerceptionStep:
        instant = self.script.get(time_)
        k = round((time_ - START).total_seconds())
        tracks: dict[str, list[Track]] = {}
        detections: dict[str, Detections] = {}
        observations: list[Observation] = []
        for camera in frames:
            if instant is None or camera not in instant.cameras:
                tracks[camera], detections[camera] = [], Detections.empty()
                continue
            box = np.array(box_of(camera, k))
            keypoints = np.array(
                [[box[0] + 15, box[3], 1.0], [box[0], box[3], 1.0], [box[2], box[3], 1.0]]
            )
            detections[camera] = Detections(
                np.array([CRANE]), box[None], np.array([0.9]), keypoints[None]
            )
            tracks[camera] = [Track(7, CRANE, box + 8.0, keypoints, 0.9, 5, 5, 0, True)]
            observations.append(Observation(camera, 7, (float(box[0] + 15), float(box[3]))))
        assignment = StepAssignment({CRANE_ID: tuple(observations)}, (), False)
        positions = [] if instant is None or instant.position is None else [instant.position]
        self.seconds.steps += 1
        return PerceptionStep(time_, detections, tracks, positions, assignment)


@dataclass
class FakeClassifier:
    """Always the same decision; records every call's view clips."""

    activity: str = "grasp"
    confidence: float = 0.95
    calls: list[list[NDArray[np.uint8]]] = field(default_factory=list)

    def classify(self, views: Sequence[NDArray[np.uint8]]) -> ActivityDecision:
        self.calls.append(list(views))
        rest = (1.0 - self.confidence) / 2
        probabilities = {
            label: self.confidence if label == self.activity else rest for label in LABELS
        }
        return ActivityDecision(
            self.activity, self.confidence, probabilities, tuple(probabilities for _ in views)
        )


def run(
    script: Sequence[Instant],
    classifier: FakeClassifier | None = None,
    streaming: StreamingSettings | None = None,
    finish: bool = False,
    site: Site = SITE,
    reach_ins_on_return: bool = True,
) -> tuple[SitePipeline, CollectingSink, FakeClassifier, list[Decision]]:
    classifier = classifier or FakeClassifier()
    sink = CollectingSink()
    pipeline = SitePipeline(
        site,
        ScriptedFront(script),
        classifier,
        sink,
        streaming,
        reach_ins_on_return=reach_ins_on_return,
    )
    decided: list[Decision] = []
    for k in range(len(script)):
        frames = {c: image(c, k) for c in ("c1", "c2", "c3")}
        decided.extend(pipeline.step(at(k), frames, decode_s=0.001).decisions)
    if finish:
        decided.extend(pipeline.finish())
    return pipeline, sink, classifier, decided


def handled(sink: CollectingSink) -> list[str]:
    """The activities of the facts the pipeline emitted, in order."""
    return [f.activity for f, _ in sink.facts if isinstance(f, ActivityObserved)]


def expected_clip(camera: str, instants: Sequence[int]) -> NDArray[np.uint8]:
    picked = [instants[int(p)] for p in sample_positions(len(instants), CLIP_FRAMES)]
    return np.stack(
        [
            crop(image(camera, k), crop_window(box_of(camera, k), SIDE_FACTOR), CLIP_SIZE)
            for k in picked
        ]
    )


# --- a crane that stops for 10 s and moves on ----------------------------------------------


def test_a_ten_second_stop_is_classified_once_from_the_clips_of_the_cameras_that_saw_it() -> None:
    pipeline, sink, classifier, decided = run(stop_and_go())
    assert len(classifier.calls) == 1
    views = classifier.calls[0]
    # c2 saw the crane in 2 of the 10 frames, under MIN_VIEW_FRAMES: only c1 and c3 (by id)
    assert [v.shape for v in views] == [(CLIP_FRAMES, CLIP_SIZE, CLIP_SIZE, 3)] * 2
    assert all(v.dtype == np.uint8 for v in views)
    stop = list(range(5, 15))
    np.testing.assert_array_equal(views[0], expected_clip("c1", stop))
    np.testing.assert_array_equal(views[1], expected_clip("c3", stop))
    assert [d.cameras for d in decided] == [("c1", "c3")]
    assert pipeline.counts.proposals == 1
    assert pipeline.counts.classified == 1
    assert len(sink.telemetry) == 20


def test_the_fact_is_at_t_act_where_its_fixes_put_the_crane_decided_when_it_moved_on() -> None:
    script = stop_and_go()
    _, sink, _, decided = run(script)
    [(fact, decision)] = sink.facts
    fixes = [i.position for i in script[5:15] if i.position is not None]
    t_act = representative_time(fixes)
    assert t_act in (at(9), at(10))  # the hoist's two steps at the bottom
    fix = next(f for f in fixes if f.time == t_act)
    assert isinstance(fact, ActivityObserved)
    assert (fact.time, fact.crane, fact.activity) == (t_act, CRANE_ID, "grasp")
    median = statistics.median(f.x for f in fixes), statistics.median(f.y for f in fixes)
    assert (fact.x, fact.y, fact.z) == (*median, fix.z)  # the height of t_act's fix
    assert fact.confidence == pytest.approx(0.95)
    assert fact.id == keyed_event_id(SITE.name, CRANE_ID, "ActivityObserved", t_act)
    assert decided == [decision]
    assert (decision.start, decision.end) == (at(5), at(14))
    assert decision.closed_at == at(15)  # the first fix that moved again
    assert not decision.streaming
    assert 0.001 <= decision.processing_s < 5.0  # the decoding charged to the step, and more
    assert decision.decided_at == at(15) + timedelta(seconds=decision.processing_s)
    assert decision.classification_s <= decision.processing_s


def test_one_view_placing_the_crane_metres_off_at_t_act_does_not_move_the_fact() -> None:
    fixes = [
        CranePosition(time=at(k), crane=CRANE_ID, x=27000.0 + 20 * (k % 2), y=8000.0, z=1800.0)
        for k in range(9)
    ]
    # the gripper's lowest fix (t_act), seen by one far view 3 m off along its line of sight
    fixes[4] = fixes[4].model_copy(update={"x": 30000.0, "z": 200.0, "quality": "single_view"})
    fused = {"grasp": 0.9, "release": 0.05, "none": 0.05}
    fact = observed_fact(SITE, CRANE_ID, fixes, ActivityDecision("grasp", 0.9, fused, (fused,)))
    assert fact.time == at(4)
    assert (fact.x, fact.y, fact.z) == (27020.0, 8000.0, 200.0)


def test_a_crane_hidden_at_its_stop_handled_in_the_middle_of_the_stretch_it_was_hidden() -> None:
    # behind the other crane in the yard: seen going (y rising) and coming back, hidden for
    # 36 s in between (a stretch hidden at a furnace's door is placed inside: the next test)
    seen = [(0, 7800.0), (1, 8300.0), (2, 8800.0), (3, 9800.0), (40, 9000.0), (41, 8000.0)]
    fixes = [
        CranePosition(time=at(k), crane=CRANE_ID, x=27000.0, y=y, z=1800.0, quality="single_view")
        for k, y in seen
    ]
    fused = {"grasp": 0.05, "release": 0.9, "none": 0.05}
    decision = ActivityDecision("release", 0.9, fused, (fused,))
    fact = observed_fact(SITE, CRANE_ID, fixes, decision, (at(3), at(40)))
    assert fact.time == at(3) + timedelta(seconds=18.5)
    assert (fact.x, fact.y) == (27000.0, 9800.0)  # where it was last seen going
    assert fact.id == keyed_event_id(SITE.name, CRANE_ID, "ActivityObserved", fact.time)


def test_a_crane_hidden_before_a_furnace_handled_inside_it_on_the_hearth() -> None:
    site = default_site()  # furnace-3: x 23.3-34.4 m, y 17-22.8 m
    seen = [(0, 15800.0), (1, 16300.0), (2, 16800.0), (40, 16600.0), (41, 16000.0)]
    fixes = [
        CranePosition(time=at(k), crane=CRANE_ID, x=27000.0, y=y, z=1800.0, quality="single_view")
        for k, y in seen
    ]
    fused = {"grasp": 0.05, "release": 0.9, "none": 0.05}
    decision = ActivityDecision("release", 0.9, fused, (fused,))
    fact = observed_fact(site, CRANE_ID, fixes, decision, (at(2), at(40)))
    assert (fact.x, fact.y) == (27000.0, 19500.0)  # reach_depth_mm past the door line
    region = site.region_at(fact.x, fact.y)
    assert region is not None
    assert region.name == "furnace-3"
    # seen the whole time before the door, it reached in all the same
    seen_throughout = observed_fact(site, CRANE_ID, fixes, decision, None)
    assert (seen_throughout.x, seen_throughout.y) == (27000.0, 19500.0)
    # hidden in the middle of the yard, nothing to reach into: where it was last seen
    yard = [f.model_copy(update={"y": f.y - 8000.0}) for f in fixes]
    assert observed_fact(site, CRANE_ID, yard, decision, (at(2), at(40))).y == 8800.0


def one_view_fixes(seen: list[tuple[int, float, float]]) -> list[CranePosition]:
    """One view's fixes at the travel height, at (seconds after T0, x, y)."""
    return [
        CranePosition(time=at(k), crane=CRANE_ID, x=x, y=y, z=1800.0, quality="single_view")
        for k, x, y in seen
    ]


def sure(activity: Literal["grasp", "release"]) -> ActivityDecision:
    """A one-view decision 0.9 sure of ``activity``."""
    other = "release" if activity == "grasp" else "grasp"
    fused = {activity: 0.9, other: 0.05, "none": 0.05}
    return ActivityDecision(activity, 0.9, fused, (fused,))


def test_one_far_view_placing_the_bridge_off_as_it_reaches_in_does_not_move_the_handling() -> None:
    # at the press, seen by one far camera: its last fix going in put the bridge 5 m short, in
    # front of furnace 5 (x 46.1-57.2 m); the stand's other fixes, before and after, do not
    site = default_site()
    seen = [(0, 59800.0, 15800.0), (1, 60200.0, 16300.0), (2, 54900.0, 16800.0)]
    seen += [(40, 59700.0, 16600.0), (41, 60300.0, 16000.0)]
    fact = observed_fact(site, CRANE_ID, one_view_fixes(seen), sure("grasp"), (at(2), at(40)))
    forging = next(r for r in site.regions if r.name == "forging")
    assert forging.handling_point is not None
    assert (fact.x, fact.y) == tuple(forging.handling_point)  # the anvil, not furnace 5's hearth


def test_a_crane_lost_driving_in_is_placed_where_it_came_back_out() -> None:
    # seen once going in, driving towards the press 7 m short of it (in front of furnace 5,
    # x 46.1-57.2 m), then hidden 34 s, and seen again coming out at the press: it never stood
    # where it was lost, and the middle of the two is furnace 5's front
    site = default_site()
    fixes = one_view_fixes([(0, 53_400.0, 15_800.0), (34, 60_300.0, 16_200.0)])
    decision = sure("release")
    fact = observed_fact(site, CRANE_ID, fixes, decision, (at(0), at(34)))
    assert (fact.x, fact.y) == PAPER_SHOP_ANVIL
    # seen standing where it went in (two fixes there), the stand's median places it
    stood = [fixes[0].model_copy(update={"time": at(-1)}), *fixes]
    placed = observed_fact(site, CRANE_ID, stood, decision, (at(0), at(34)))
    region = site.region_at(placed.x, placed.y)
    assert region is not None
    assert region.name == "furnace-5"


def press_reach_in(cameras: tuple[str, ...]) -> list[CranePosition]:
    """A reach-in at the press seen by ``cameras``, whose fixes all put the bridge 4-5 m short,
    in front of furnace 5 (x 46.1-57.2 m), as the far camera c1 alone did on the twin."""
    seen = [(0, 55_400.0, 15_800.0), (1, 55_100.0, 16_300.0), (2, 55_300.0, 16_600.0)]
    seen += [(40, 55_600.0, 16_300.0), (41, 55_200.0, 15_900.0)]
    return [
        CranePosition(
            time=at(k), crane=CRANE_ID, x=x, y=y, z=1800.0, quality="single_view", cameras=cameras
        )
        for k, x, y in seen
    ]


def grasp_placed(site: Site, fixes: list[CranePosition]) -> tuple[float, float]:
    """Where a grasp at a stand of ``fixes`` hidden from 2 to 40 s is placed."""
    fused = {"grasp": 0.9, "release": 0.05, "none": 0.05}
    fact = observed_fact(
        site, CRANE_ID, fixes, ActivityDecision("grasp", 0.9, fused, (fused,)), (at(2), at(40))
    )
    return fact.x, fact.y


PAPER_SHOP_ANVIL = next(r for r in _PAPER_SHOP.regions if r.name == "forging").handling_point


def test_a_reach_in_that_a_camera_framing_its_place_never_saw_is_handled_where_all_did() -> None:
    site = default_site()
    assert site.thresholds.reach_in_slide_mm == 5000.0
    # c2 frames the front of furnace 5 where the fixes put the crane, and the press only c1
    assert site.cameras_framing(55_300.0, 16_600.0, 1800.0, 16.0) == frozenset({"c1", "c2"})
    assert site.cameras_framing(58_500.0, 16_600.0, 1800.0, 16.0) == frozenset({"c1"})
    assert grasp_placed(site, press_reach_in(("c1",))) == PAPER_SHOP_ANVIL


def test_a_reach_in_every_framing_camera_saw_stays_where_its_fixes_put_it() -> None:
    site = default_site()
    x, y = grasp_placed(site, press_reach_in(("c1", "c2")))
    region = site.region_at(x, y)
    assert region is not None
    assert region.name == "furnace-5"
    assert x == 55_300.0  # the median of its fixes


def test_without_a_slide_or_beyond_it_a_reach_in_stays_where_its_fixes_put_it() -> None:
    site = default_site()
    unset = site.model_copy(
        update={"thresholds": site.thresholds.model_copy(update={"reach_in_slide_mm": None})}
    )
    assert grasp_placed(unset, press_reach_in(("c1",)))[0] == 55_300.0
    short = site.model_copy(
        update={"thresholds": site.thresholds.model_copy(update={"reach_in_slide_mm": 3000.0})}
    )
    assert grasp_placed(short, press_reach_in(("c1",)))[0] == 55_300.0  # 3.2 m to go


def test_a_reach_in_no_nearby_region_explains_better_stays_where_its_fixes_put_it() -> None:
    # before furnace 4 (x 34.7-45.8 m), seen by the transverse c3 alone though c1 and c2 frame it
    # too: furnace 3 and furnace 5 are framed by them as well, so nothing is gained by moving
    site = default_site()
    fixes = [f.model_copy(update={"x": f.x - 13_300.0}) for f in press_reach_in(("c3",))]
    assert site.cameras_framing(42_000.0, 16_600.0, 1800.0, 16.0) == frozenset({"c1", "c2", "c3"})
    x, _ = grasp_placed(site, fixes)
    assert x == 42_000.0


def test_the_same_input_gives_the_same_facts_with_the_same_ids() -> None:
    first = [f.to_json() for f, _ in run(stop_and_go())[1].facts]
    second = [f.to_json() for f, _ in run(stop_and_go())[1].facts]
    assert first == second
    assert len(first) == 1


def test_a_none_decision_emits_no_fact() -> None:
    pipeline, sink, classifier, _ = run(stop_and_go(), FakeClassifier("none", 0.99))
    assert len(classifier.calls) == 1
    assert sink.facts == []
    assert pipeline.counts.facts == 0


def test_a_stop_no_camera_saw_in_four_frames_is_not_classified() -> None:
    seen = {"c1": {5, 6, 7}, "c2": {8, 9, 10}, "c3": {11, 12}}
    pipeline, sink, classifier, _ = run(stop_and_go(seen_by=seen))
    assert classifier.calls == []
    assert pipeline.counts.proposals == 1
    assert pipeline.counts.unseen == 1
    assert sink.facts == []


def test_the_end_of_the_stream_closes_and_decides_the_open_stop() -> None:
    script = stop_and_go(stop=range(5, 20), end=20)
    pipeline, sink, _, _ = run(script)
    assert sink.facts == []
    late = pipeline.finish()
    assert [d.closed_at for d in late] == [at(19)]
    assert len(sink.facts) == 1
    assert pipeline.finish() == []


# --- the handling gate: the gripper must come down --------------------------------------------

GATED = SITE.model_copy(
    update={"thresholds": SITE.thresholds.model_copy(update={"handling_height_mm": 1_000.0})}
)
UNGATED = SITE


def raised(script: Sequence[Instant], quality: str = "multi_view") -> list[Instant]:
    """The script with the gripper never lower than 3 m, every fix of the given quality."""
    out = []
    for instant in script:
        position = instant.position
        if position is not None:
            update = {"z": max(position.z, 3_000.0), "quality": quality}
            position = position.model_copy(update=update)
        out.append(Instant(position, instant.cameras))
    return out


def seen_from_two_views_only_at(script: Sequence[Instant], instants: set[int]) -> list[Instant]:
    """The script with its fixes single-view (no measured height) but at ``instants``."""
    out = []
    for k, instant in enumerate(script):
        position = instant.position
        if position is not None:
            quality = "multi_view" if k in instants else "single_view"
            position = position.model_copy(update={"quality": quality})
        out.append(Instant(position, instant.cameras))
    return out


def test_a_stop_where_the_gripper_came_down_is_classified_under_the_gate() -> None:
    pipeline, sink, classifier, _ = run(stop_and_go(down=LOWERED_FIXES), site=GATED)
    assert len(classifier.calls) == 1
    assert len(sink.facts) == 1
    assert pipeline.counts.raised == 0


def test_a_height_or_two_below_the_gate_in_a_stop_at_travel_height_is_not_handling() -> None:
    # Eight of the stop's ten multi-view heights are 3 m up: the two low ones are not enough.
    assert LOWERED_FIXES == 3
    pipeline, sink, classifier, _ = run(stop_and_go(down=2), site=GATED)
    assert classifier.calls == []
    assert sink.facts == []
    assert pipeline.counts.raised == 1


def test_a_stop_with_fewer_multi_view_fixes_than_the_gate_asks_needs_all_of_them_low() -> None:
    # The stop (5-14) is low at 9 and 10; two views see it there only.
    low_only = seen_from_two_views_only_at(stop_and_go(down=2), {9, 10})
    pipeline, _, classifier, _ = run(low_only, site=GATED)
    assert len(classifier.calls) == 1
    assert pipeline.counts.raised == 0
    # Seen from two views at 8 (3 m up) and 9 (down) only: one of two is not all.
    mixed = seen_from_two_views_only_at(stop_and_go(down=2), {8, 9})
    pipeline, _, classifier, _ = run(mixed, site=GATED)
    assert classifier.calls == []
    assert pipeline.counts.raised == 1


def test_a_stop_with_the_gripper_high_in_every_multi_view_fix_is_not_handling() -> None:
    pipeline, sink, classifier, _ = run(raised(stop_and_go()), site=GATED)
    assert classifier.calls == []
    assert sink.facts == []
    assert pipeline.counts.proposals == 1
    assert pipeline.counts.raised == 1
    # Without the site's handling height there is no gate.
    _, _, ungated, _ = run(raised(stop_and_go()), site=UNGATED)
    assert len(ungated.calls) == 1


def test_a_stop_where_the_crane_was_hidden_for_a_while_passes_the_gate_and_is_handled_then() -> (
    None
):
    # Seen high going in and coming out, hidden for 30 s in between (inside a furnace): nothing
    # says the gripper stayed up, and the handling is in the middle of the hidden stretch.
    script = raised(stop_and_go(stop=range(5, 50), end=55))
    hidden = range(10, 40)
    script = [Instant(None, ()) if k in hidden else i for k, i in enumerate(script)]
    pipeline, sink, classifier, _ = run(script, site=GATED)
    assert len(classifier.calls) == 1
    assert pipeline.counts.raised == 0
    [(fact, _)] = sink.facts
    assert fact.time == at(9) + timedelta(seconds=15.5)


def test_a_stop_seen_by_one_view_only_has_no_measured_height_and_is_classified() -> None:
    pipeline, _, classifier, _ = run(raised(stop_and_go(), "single_view"), site=GATED)
    assert len(classifier.calls) == 1
    assert pipeline.counts.raised == 0


def test_streaming_waits_for_the_gripper_to_come_down() -> None:
    pipeline, sink, classifier, _ = run(raised(stop_and_go()), streaming=STREAMING, site=GATED)
    assert classifier.calls == []
    assert pipeline.counts.streaming_checks == 0
    assert sink.facts == []


# --- the duration gate: a handling takes time -------------------------------------------------


def shortest_handling(seconds: float) -> Site:
    return SITE.model_copy(
        update={"thresholds": SITE.thresholds.model_copy(update={"min_handling_s": seconds})}
    )


def test_a_stop_shorter_than_the_shortest_handling_is_not_classified() -> None:
    # stop_and_go stands still from 5 s to 14 s: 9 s
    pipeline, sink, classifier, _ = run(stop_and_go(), site=shortest_handling(10))
    assert classifier.calls == []
    assert sink.facts == []
    assert pipeline.counts.proposals == 1
    assert pipeline.counts.brief == 1
    pipeline, sink, classifier, _ = run(stop_and_go(), site=shortest_handling(9))
    assert len(classifier.calls) == 1
    assert len(sink.facts) == 1
    assert pipeline.counts.brief == 0


def test_streaming_waits_until_the_stop_has_lasted_the_shortest_handling() -> None:
    site = shortest_handling(12)
    _, _, classifier, _ = run(stop_and_go(stop=range(5, 25), end=30), site=site)
    assert len(classifier.calls) == 1
    pipeline, _, classifier, decided = run(
        stop_and_go(stop=range(5, 25), end=30), streaming=STREAMING, site=site
    )
    # checked from the fix 12 s into the stop on (at 17 s), not from its fourth (at 8 s)
    assert pipeline.counts.streaming_checks > 0
    assert [d.closed_at for d in decided] == [at(18)]
    assert [d.streaming for d in decided] == [True]


# --- the reach-in rule: a crane hidden a while before a furnace handled inside it --------------

REACH_IN = SITE.model_copy(
    update={
        "thresholds": SITE.thresholds.model_copy(
            update={"reach_in_min_s": 18.0, "reach_in_max_s": 80.0}
        )
    }
)
YARD = (14_000.0, 8_000.0)
BEFORE_FURNACE_3 = (26_000.0, 15_800.0)
"""1.2 m before furnace-3's door (x 23.3-34.4 m, y from 17 m), where a crane reaches in."""


def route(
    stops: Sequence[tuple[range, tuple[float, float]]], end: int, hidden: range = range(0)
) -> list[Instant]:
    """crane-1, seen by c1 and c3 but over ``hidden``: standing at each stop's (x, y) over its
    range (10 mm of jitter, the hoist down for the middle two steps), and between stops driving
    on along x 2 m a step from where it stood."""
    instants = []
    x, y = 0.0, 8_000.0
    last = -1
    for k in range(end):
        stop = next((s for s in stops if k in s[0]), None)
        if stop is not None:
            (steps, (x, y)), last = stop, k
            middle = steps.start + len(steps) // 2
            point = (x + 10 * (k % 2), y, 0.0 if k in (middle - 1, middle) else 3_000.0)
        else:
            point = (x + 2_000 * (k - last), y, 3_000.0)
        if k in hidden:
            instants.append(Instant(None, ()))
            continue
        position = CranePosition(
            time=at(k),
            crane=CRANE_ID,
            x=point[0],
            y=point[1],
            z=point[2],
            cameras=("c1", "c3"),
            quality="multi_view",
        )
        instants.append(Instant(position, ("c1", "c3")))
    return instants


@dataclass
class ScriptedClassifier(FakeClassifier):
    """Each call's fused probabilities (grasp, release, none) in turn; the likeliest wins."""

    script: list[tuple[float, float, float]] = field(default_factory=list)

    def classify(self, views: Sequence[NDArray[np.uint8]]) -> ActivityDecision:
        self.calls.append(list(views))
        fused = dict(zip(LABELS, self.script[len(self.calls) - 1], strict=True))
        best = max(fused, key=lambda label: fused[label])
        return ActivityDecision(best, fused[best], fused, tuple(fused for _ in views))


GRASPED = (0.9, 0.05, 0.05)
NOTHING = (0.04, 0.06, 0.9)


def grasp_then_reach_in(hidden: range, stand: range = range(18, 58)) -> list[Instant]:
    """A grasp in the yard (2-11 s), then a stand before furnace-3, hidden over ``hidden``."""
    return route([(range(2, 12), YARD), (stand, BEFORE_FURNACE_3)], stand.stop + 4, hidden)


def test_a_loaded_crane_hidden_before_a_furnace_released_there_though_its_clips_say_none() -> None:
    # hidden from 25 s to 49 s: the stretch runs from its last fix, 24 s, to its next, 50 s
    classifier = ScriptedClassifier(script=[GRASPED, NOTHING])
    pipeline, sink, _, _ = run(grasp_then_reach_in(range(25, 50)), classifier, site=REACH_IN)
    grasp, release = (fact for fact, _ in sink.facts)
    assert isinstance(grasp, ActivityObserved)
    assert isinstance(release, ActivityObserved)
    assert (grasp.activity, release.activity) == ("grasp", "release")
    assert release.time == at(37)  # the middle of the hidden stretch
    region = REACH_IN.region_at(release.x, release.y)
    assert region is not None
    assert region.name == "furnace-3"
    # the clips' probability of a handling, grasp or release: the rule, not they, decided
    assert release.confidence == pytest.approx(0.04 + 0.06)
    assert pipeline.counts.reached_in == 1
    # without the rule the clips decide: no release
    _, plain, _, _ = run(
        grasp_then_reach_in(range(25, 50)),
        ScriptedClassifier(script=[GRASPED, NOTHING]),
        site=SITE,
    )
    assert [f.activity for f, _ in plain.facts if isinstance(f, ActivityObserved)] == ["grasp"]


def test_a_crane_seen_neither_going_in_nor_coming_out_handled_where_it_came_back_in_sight() -> None:
    # the grasp in the yard (2-11 s); then out of sight from 14 s, still driving, and back in
    # sight at 50 s before furnace-3, where it stands to 57 s and drives off: no stand held the
    # hidden stretch, 13 s to 50 s, so the passage between them is the reach-in
    script = route([(range(2, 12), YARD), (range(50, 58), BEFORE_FURNACE_3)], 62, range(14, 50))
    pipeline, sink, _, _ = run(script, ScriptedClassifier(script=[GRASPED, NOTHING]), site=REACH_IN)
    facts = [f for f, _ in sink.facts if isinstance(f, ActivityObserved)]
    assert [f.activity for f in facts] == ["grasp", "release"]
    release = facts[1]
    assert release.time == at(31) + timedelta(milliseconds=500)  # the stretch's middle
    region = REACH_IN.region_at(release.x, release.y)
    assert region is not None
    assert region.name == "furnace-3"
    assert release.confidence is None, "no clip of it: the load alone decided"
    assert (pipeline.counts.passages, pipeline.counts.reached_in) == (1, 1)
    # without the reach-in rule, or hidden too briefly to reach in, a passage is nothing
    _, plain, _, _ = run(script, ScriptedClassifier(script=[GRASPED, NOTHING]), site=SITE)
    assert [f.activity for f, _ in plain.facts if isinstance(f, ActivityObserved)] == ["grasp"]
    brief = route([(range(2, 12), YARD), (range(50, 58), BEFORE_FURNACE_3)], 62, range(36, 50))
    _, short, _, _ = run(brief, ScriptedClassifier(script=[GRASPED, NOTHING]), site=REACH_IN)
    assert [f.activity for f, _ in short.facts if isinstance(f, ActivityObserved)] == ["grasp"]


def test_the_stand_where_a_passage_came_back_in_sight_does_not_repeat_its_handling() -> None:
    script = route([(range(2, 12), YARD), (range(50, 58), BEFORE_FURNACE_3)], 62, range(14, 50))
    released = (0.05, 0.9, 0.05)  # its clip saw the crane come out, and calls it a release
    classifier = ScriptedClassifier(script=[GRASPED, released])
    _, sink, _, _ = run(script, classifier, site=REACH_IN)
    assert len(classifier.calls) == 2
    facts = [f for f, _ in sink.facts if isinstance(f, ActivityObserved)]
    assert [f.activity for f in facts] == ["grasp", "release"]
    assert facts[1].confidence is None, "the passage's release, not the stand's"
    # a stand that shows another handling there is emitted
    regrasped = ScriptedClassifier(script=[GRASPED, GRASPED])
    _, sink, _, _ = run(script, regrasped, site=REACH_IN)
    activities = [f.activity for f, _ in sink.facts if isinstance(f, ActivityObserved)]
    assert activities == ["grasp", "release", "grasp"]


def test_a_passage_that_comes_back_in_sight_in_the_yard_is_no_handling() -> None:
    far_yard = (40_000.0, 8_000.0)
    through_the_yard = route([(range(2, 12), YARD), (range(50, 58), far_yard)], 62, range(14, 50))
    # last seen before furnace-3 says less: the lane before the furnaces is where cranes drive
    from_the_lane = route(
        [(range(2, 12), YARD), (range(14, 17), BEFORE_FURNACE_3), (range(50, 58), far_yard)],
        62,
        range(17, 50),
    )
    for script in (through_the_yard, from_the_lane):
        classifier = ScriptedClassifier(script=[GRASPED, NOTHING, NOTHING])
        pipeline, sink, _, _ = run(script, classifier, site=REACH_IN)
        assert [f.activity for f, _ in sink.facts if isinstance(f, ActivityObserved)] == ["grasp"]
        assert pipeline.counts.passages == 0


@dataclass
class ToldLoads:
    """The store's answer to every question about a crane's load, and the questions asked."""

    answer: bool | None
    asked: list[tuple[str, datetime, datetime | None]] = field(default_factory=list)

    def holding(self, crane: str, now: datetime, after: datetime | None) -> bool | None:
        self.asked.append((crane, now, after))
        return self.answer


def test_a_reach_in_follows_the_load_the_store_gives_over_the_pipelines_own() -> None:
    # the pipeline saw the crane grasp in the yard; the store says it is idle (an operator
    # corrected that grasp away): its reach-in at the furnace is a grasp, not a release
    def reach_in_with(loads: ToldLoads) -> list[str]:
        classifier = ScriptedClassifier(script=[GRASPED, NOTHING])
        sink = CollectingSink()
        script = grasp_then_reach_in(range(25, 50))
        front = ScriptedFront(script)
        pipeline = SitePipeline(REACH_IN, front, classifier, sink, loads=loads)
        for k in range(len(script)):
            pipeline.step(at(k), {c: image(c, k) for c in ("c1", "c2", "c3")})
        return handled(sink)

    corrected = ToldLoads(False)
    assert reach_in_with(corrected) == ["grasp", "grasp"]
    # asked at the crane's return, naming the pipeline's own grasp as what it must know, and
    # once more before the grasp there is emitted (was it the yard's grasp seen again?)
    asked, again = corrected.asked
    assert asked[0] == again[0] == "crane-1"
    assert asked[2] is not None
    assert asked[2] < asked[1]
    assert again[2] == asked[2]  # nothing emitted between the two questions
    # the store cannot tell (the crane in Error): the pipeline's own grasp says it holds
    assert reach_in_with(ToldLoads(None)) == ["grasp", "release"]


def test_a_grasp_seen_again_in_the_next_stand_of_the_same_visit_is_not_emitted_twice() -> None:
    # one far view splits a stand in two where the tongs go down: the crane's point slides
    # along its line of sight (here 6 m down x over 3 s), and each half is called a grasp
    split = route([(range(2, 12), YARD), (range(15, 25), (YARD[0] + 6_000.0, YARD[1]))], 28)

    def grasps(loads: ToldLoads | None, script: list[Instant] = split) -> tuple[list[str], int]:
        """The facts emitted, and how many decisions were the previous stand's seen again."""
        sink = CollectingSink()
        classifier = ScriptedClassifier(script=[GRASPED, GRASPED])
        pipeline = SitePipeline(SITE, ScriptedFront(script), classifier, sink, loads=loads)
        for k in range(len(script)):
            pipeline.step(at(k), {c: image(c, k) for c in ("c1", "c2", "c3")})
        assert len(classifier.calls) == 2
        return handled(sink), pipeline.counts.repeated

    # the store took the first grasp: the crane holds, and no release fits in 3 s
    assert grasps(ToldLoads(True)) == (["grasp"], 1)
    # the store cannot tell (the first grasp failed and waits for an operator), or has no view
    assert grasps(ToldLoads(None)) == (["grasp", "grasp"], 0)
    assert grasps(None) == (["grasp", "grasp"], 0)
    # a stand begun well after the last one ended is another visit
    later = route([(range(2, 12), YARD), (range(30, 40), (YARD[0] + 6_000.0, YARD[1]))], 44)
    assert grasps(ToldLoads(True), later) == (["grasp", "grasp"], 0)


LATE = REACH_IN.model_copy(
    update={
        "thresholds": REACH_IN.thresholds.model_copy(update={"grasp_at": 0.65, "release_at": 0.58})
    }
)
"""The reach-in rule, with grasps placed at 65 % and releases at 58 % of what no height shows."""


def test_a_handling_made_out_of_sight_lies_at_the_sites_share_of_the_hidden_stretch() -> None:
    # hidden from 25 s to 49 s: the stretch runs from its last fix, 24 s, to its next, 50 s
    classifier = ScriptedClassifier(script=[GRASPED, NOTHING])
    _, sink, _, _ = run(grasp_then_reach_in(range(25, 50)), classifier, site=LATE)
    _, release = (fact for fact, _ in sink.facts)
    assert release.time == at(24) + timedelta(seconds=26 * 0.58)
    # an empty crane grasps there, at its own share
    script = route([(range(18, 58), BEFORE_FURNACE_3)], 62, range(25, 50))
    _, sink, _, _ = run(script, ScriptedClassifier(script=[(0.1, 0.05, 0.85)]), site=LATE)
    [(grasp, _)] = sink.facts
    assert isinstance(grasp, ActivityObserved)
    assert grasp.activity == "grasp"
    assert grasp.time == at(24) + timedelta(seconds=26 * 0.65)


def test_a_stand_seen_along_one_line_of_sight_only_is_handled_at_the_sites_share_of_it() -> None:
    # Every fix single-view: the heights are held, not measured, so eq. 5 has no bottom to
    # find. The stand's fixes run from 5 s to 14 s.
    _, sink, _, _ = run(raised(stop_and_go(), "single_view"), site=LATE)
    [(grasp, _)] = sink.facts
    assert grasp.time == at(5) + timedelta(seconds=9 * 0.65)
    # Two views measured every height of it: eq. 5 finds the gripper's lowest dwell.
    _, sink, _, _ = run(stop_and_go(), site=LATE)
    [(grasp, _)] = sink.facts
    assert grasp.time in (at(9), at(10))


def test_an_empty_crane_hidden_before_a_furnace_grasps_there_though_its_clips_say_release() -> None:
    released = (0.05, 0.9, 0.05)
    script = route(
        [(range(2, 12), YARD), (range(18, 58), BEFORE_FURNACE_3), (range(64, 104), YARD)],
        108,
        range(25, 50),
    )
    unsure = (0.3, 0.6, 0.1)
    # the clip at the crane's return leans to a release too, so the close decides, by its whole
    # clip, which is no surer
    classifier = ScriptedClassifier(script=[released, unsure, unsure, released])
    _, sink, _, _ = run(script, classifier, site=REACH_IN)
    # released in the yard, so empty at the furnace: a grasp; then loaded, so the yard's clips
    # saying release are right
    assert [f.activity for f, _ in sink.facts if isinstance(f, ActivityObserved)] == [
        "release",
        "grasp",
        "release",
    ]


def test_a_reach_in_too_few_frames_showed_to_classify_is_a_handling_without_a_confidence() -> None:
    # seen at 18 s, then hidden until 55 s: three frames of the stand, too few for a clip
    classifier = ScriptedClassifier(script=[GRASPED])
    pipeline, sink, _, decided = run(grasp_then_reach_in(range(19, 56)), classifier, site=REACH_IN)
    assert len(classifier.calls) == 1  # the yard's stand only
    _, release = (fact for fact, _ in sink.facts)
    assert isinstance(release, ActivityObserved)
    assert release.activity == "release"
    assert release.confidence is None
    assert decided[-1].cameras == ()
    assert pipeline.counts.unseen == 0
    assert pipeline.counts.reached_in == 1
    # the few crops it has are still the operator's evidence
    assert {image.camera for image in decided[-1].evidence} == {"c1", "c3"}


def test_before_its_first_primitive_a_crane_reaching_in_does_what_its_clips_make_likelier() -> None:
    script = route([(range(18, 58), BEFORE_FURNACE_3)], 62, range(25, 50))
    _, sink, _, _ = run(script, ScriptedClassifier(script=[NOTHING]), site=REACH_IN)
    assert [f.activity for f, _ in sink.facts] == ["release"]  # 0.06 against 0.04
    # and with no clip either, nothing says which: no fact
    script = route([(range(18, 58), BEFORE_FURNACE_3)], 62, range(19, 56))
    pipeline, sink, classifier, _ = run(script, ScriptedClassifier(), site=REACH_IN)
    assert classifier.calls == []
    assert sink.facts == []
    assert pipeline.counts.unseen == 1


@pytest.mark.parametrize(
    ("why", "stand", "hidden", "where"),
    [
        ("hidden 16 s: no time to drive in and out", range(18, 58), range(25, 40), None),
        ("hidden 85 s: parked out of sight", range(18, 120), range(25, 109), None),
        ("in the yard: nothing to reach into", range(18, 58), range(25, 50), (26_000.0, 8_000.0)),
    ],
)
def test_outside_the_rule_the_clips_decide(
    why: str, stand: range, hidden: range, where: tuple[float, float] | None
) -> None:
    script = route(
        [(range(2, 12), YARD), (stand, where or BEFORE_FURNACE_3)], stand.stop + 4, hidden
    )
    classifier = ScriptedClassifier(script=[GRASPED, NOTHING])
    pipeline, sink, _, _ = run(script, classifier, site=REACH_IN)
    assert len(classifier.calls) == 2, why  # the second stand was classified: its clip said none
    assert [f.activity for f, _ in sink.facts] == ["grasp"], why
    assert pipeline.counts.reached_in == 0


def test_the_reach_in_window_must_be_a_window() -> None:
    thresholds = SITE.thresholds.model_dump()
    with pytest.raises(ValueError, match="reach_in_max_s needs reach_in_min_s"):
        Thresholds.model_validate({**thresholds, "reach_in_max_s": 80.0})
    with pytest.raises(ValueError, match=r"reach_in_max_s \(10 s\) is shorter than reach_in_min"):
        Thresholds.model_validate({**thresholds, "reach_in_min_s": 18.0, "reach_in_max_s": 10.0})
    assert Thresholds.model_validate({**thresholds, "reach_in_min_s": 18.0}).reach_in_max_s is None


def test_a_reach_in_decided_at_its_close_follows_a_clip_sure_of_a_handling_over_the_load() -> None:
    # a false grasp in the yard leaves the crane "loaded"; the furnace's clip is sure of a grasp
    sure = (0.95, 0.03, 0.02)
    classifier = ScriptedClassifier(script=[GRASPED, sure])
    script = grasp_then_reach_in(range(25, 50))
    _, sink, _, _ = run(script, classifier, site=REACH_IN, reach_ins_on_return=False)
    _, grasp = (fact for fact, _ in sink.facts)
    assert isinstance(grasp, ActivityObserved)
    assert grasp.activity == "grasp"
    assert grasp.confidence == pytest.approx(0.95)
    # by default the crane's return would decide, but its clip so far says grasp too: the
    # close decides as above
    on_return = ScriptedClassifier(script=[GRASPED, sure, sure])
    _, returned, _, _ = run(script, on_return, site=REACH_IN)
    _, (again, decision) = returned.facts
    assert again == grasp
    assert not decision.streaming
    assert len(on_return.calls) == 3


@pytest.mark.parametrize(
    ("holding", "fused", "expected"),
    [
        (True, (0.85, 0.1, 0.05), "release"),
        (False, (0.05, 0.85, 0.1), "grasp"),
        (None, (0.3, 0.2, 0.5), "grasp"),
        (None, (0.2, 0.3, 0.5), "release"),
    ],
)
def test_reach_in_decision_follows_the_load_and_else_the_likelier_handling(
    holding: bool | None, fused: tuple[float, float, float], expected: str
) -> None:
    probabilities = dict(zip(LABELS, fused, strict=True))
    classified = ActivityDecision("none", 0.5, probabilities, (probabilities,))
    decision = reach_in_decision(holding, classified)
    assert decision is not None
    assert decision.activity == expected
    assert decision.confidence == pytest.approx(fused[0] + fused[1])
    assert reach_in_decision(None, None) is None
    unclassified = reach_in_decision(True, None)
    assert unclassified is not None
    assert (unclassified.activity, unclassified.views) == ("release", ())


def test_reach_in_decision_by_the_load_alone_ignores_even_a_sure_clip() -> None:
    probabilities = {"grasp": 0.95, "release": 0.03, "none": 0.02}
    sure = ActivityDecision("grasp", 0.95, probabilities, (probabilities,))
    assert reach_in_decision(True, sure) == sure
    by_load = reach_in_decision(True, sure, by_clip=False)
    assert by_load is not None
    assert by_load.activity == "release"
    assert by_load.confidence == pytest.approx(0.98)
    assert reach_in_decision(None, sure, by_clip=False) is None  # no load, nothing tells


def test_the_observer_is_told_of_every_classification_none_included() -> None:
    told: list[tuple[str, str, tuple[str, ...]]] = []
    classifier = FakeClassifier("none", 0.99)
    sink = CollectingSink()
    pipeline = SitePipeline(SITE, ScriptedFront(stop_and_go()), classifier, sink)
    pipeline.on_classified = lambda p, d, views: told.append((p.crane, d.activity, views))
    for k in range(20):
        pipeline.step(at(k), {c: image(c, k) for c in ("c1", "c2", "c3")})
    assert told == [(CRANE_ID, "none", ("c1", "c3"))]
    assert sink.facts == []


def test_a_proposals_clip_leaves_out_the_crops_of_its_outliers() -> None:
    pipeline = SitePipeline(SITE, ScriptedFront(stop_and_go()), FakeClassifier(), CollectingSink())
    blank = np.zeros((CLIP_SIZE, CLIP_SIZE, 3), np.uint8)
    for k in range(6):
        pipeline.crops.add(CRANE_ID, "c1", Crop(at(k), blank))
    pipeline.crops.add(CRANE_ID, "c2", Crop(at(3), blank))
    # at 3 and 4 what c1 and c2 took for the crane was not it (Proposal.outliers)
    proposal = Proposal(CRANE_ID, at(0), at(5), (), (), (at(3), at(4)))
    kept = pipeline.proposal_crops(proposal)
    assert [c.time for c in kept["c1"]] == [at(0), at(1), at(2), at(5)]
    assert "c2" not in kept


def test_telemetry_goes_to_the_sink_every_step() -> None:
    script = stop_and_go()
    _, sink, _, _ = run(script)
    assert sink.telemetry == [i.position for i in script]


# --- streaming recognition -----------------------------------------------------------------


STREAMING = StreamingSettings(min_fixes=4, every_fixes=1, threshold=0.9, agreeing_checks=2)


def test_streaming_emits_once_confident_and_stable_before_the_stop_ends_and_not_again() -> None:
    pipeline, sink, classifier, decided = run(stop_and_go(), streaming=STREAMING)
    [(fact, decision)] = sink.facts
    assert decision.streaming
    # checks at the 4th (t=8) and 5th (t=9) fix of the stop; the second agrees: emitted at t=9
    assert decision.closed_at == at(9)
    assert decision.closed_at < at(15)
    assert (decision.start, decision.end) == (at(5), at(9))
    assert at(5) <= fact.time <= at(9)
    assert len(classifier.calls) == 2  # and not again when the stop closed
    assert decided == [decision]
    assert pipeline.counts.streamed == 1
    assert pipeline.counts.proposals == 1


def test_streaming_that_is_never_confident_leaves_the_decision_to_the_closed_stop() -> None:
    classifier = FakeClassifier("grasp", 0.6)
    pipeline, sink, _, _ = run(stop_and_go(), classifier, streaming=STREAMING)
    [(_, decision)] = sink.facts
    assert not decision.streaming
    assert decision.closed_at == at(15)
    assert pipeline.counts.streaming_checks == 7  # fixes 4 to 10 of the stop
    assert len(classifier.calls) == 8


REACH_IN_STREAMING = StreamingSettings(min_fixes=100)
"""Streaming whose checks of open stands never start (no stand here has 100 fixes): only the
reach-in rule streams."""


def test_streaming_decides_a_reach_in_by_the_load_when_the_crane_comes_back() -> None:
    # A grasp in the yard, then before furnace-3 from 18 s to 57 s, hidden from 25 s to 49 s.
    # The clip so far makes a grasp likelier than a release: it saw the crane go in, not come
    # out, and calls it neither.
    so_far = (0.3, 0.2, 0.5)
    classifier = ScriptedClassifier(script=[GRASPED, so_far])
    script = grasp_then_reach_in(range(25, 50))
    pipeline, sink, _, decided = run(
        script, classifier, streaming=REACH_IN_STREAMING, site=REACH_IN
    )
    _, (release, decision) = sink.facts
    assert isinstance(release, ActivityObserved)
    assert release.activity == "release"  # loaded: the load decides, not the clip
    assert release.confidence == pytest.approx(0.3 + 0.2)  # the clip's handling
    assert release.time == at(37)  # the middle of the hidden stretch, as at the close
    assert decision.streaming
    assert decision.closed_at == at(51)  # its second fix after the hidden stretch
    assert decided[-1] == decision  # and nothing more when the stand closed at 58 s
    assert len(classifier.calls) == 2
    assert pipeline.counts.reached_in == 1
    assert pipeline.counts.streamed == 1
    # Without streaming it is decided so all the same (reach-ins on return)
    _, plain, _, _ = run(script, ScriptedClassifier(script=[GRASPED, so_far]), site=REACH_IN)
    _, (returned, returned_at) = plain.facts
    assert (returned, returned_at.closed_at) == (release, at(51))
    # Decided at the close instead, the same stand waits for the crane to drive off, and its
    # whole clip, here sure of a grasp, decides.
    sure_grasp = (0.95, 0.03, 0.02)
    _, closing, _, _ = run(
        script,
        ScriptedClassifier(script=[GRASPED, sure_grasp]),
        site=REACH_IN,
        reach_ins_on_return=False,
    )
    _, (closed_fact, closed) = closing.facts
    assert not closed.streaming
    assert closed.closed_at == at(58)
    assert isinstance(closed_fact, ActivityObserved)
    assert closed_fact.activity == "grasp"


def test_one_sighting_in_the_middle_of_a_reach_in_is_not_the_crane_coming_back() -> None:
    # hidden from 20 s to 69 s but for one far sighting at 40 s; back in sight from 70 s
    first = grasp_then_reach_in(range(20, 40), stand=range(18, 78))
    second = grasp_then_reach_in(range(41, 70), stand=range(18, 78))
    script = [first[k] if k <= 40 else second[k] for k in range(len(first))]
    classifier = ScriptedClassifier(script=[GRASPED, NOTHING])
    _, sink, _, _ = run(script, classifier, site=REACH_IN)
    _, (release, decision) = sink.facts
    assert isinstance(release, ActivityObserved)
    assert release.activity == "release"
    assert release.time == at(55)  # the middle of the longer stretch, 40 s to 70 s
    assert decision.closed_at == at(71)


def test_a_reach_in_before_the_cranes_first_primitive_is_decided_at_the_close() -> None:
    # No load yet when the crane comes back at 50 s: the stand's close decides, by its whole
    # clip, which makes a release likelier.
    script = route([(range(18, 58), BEFORE_FURNACE_3)], 62, range(25, 50))
    unsure = (0.1, 0.2, 0.7)
    classifier = ScriptedClassifier(script=[unsure])
    pipeline, sink, _, _ = run(script, classifier, streaming=REACH_IN_STREAMING, site=REACH_IN)
    [(fact, decision)] = sink.facts
    assert not decision.streaming
    assert decision.closed_at == at(58)
    assert isinstance(fact, ActivityObserved)
    assert fact.activity == "release"
    assert len(classifier.calls) == 1  # at the close: coming back, without a load, told nothing
    assert pipeline.counts.reached_in == 1
    assert pipeline.counts.streamed == 0


def test_streaming_settings_refuse_nonsense() -> None:
    with pytest.raises(ValueError, match="threshold"):
        StreamingSettings(threshold=0.0)
    with pytest.raises(ValueError, match="min_fixes"):
        StreamingSettings(min_fixes=1)


# --- the parts -----------------------------------------------------------------------------


def test_the_crop_comes_from_the_matched_detection_box_not_the_filter_box() -> None:
    box = np.array([10.0, 20.0, 40.0, 60.0])
    keypoints = np.array([[25.0, 60.0, 1.0], [10.0, 60.0, 1.0], [40.0, 60.0, 1.0]])
    other = Detections(
        np.array([CRANE, CRANE]),
        np.array([[100.0, 100.0, 120.0, 130.0], box]),
        np.array([0.8, 0.9]),
        np.stack([keypoints + np.array([90.0, 90.0, 0.0]), keypoints]),
    )
    track = Track(3, CRANE, box + 5.0, keypoints, 0.9, 4, 4, 0, True)
    assert matched_box(track, other) == tuple(box)
    assert matched_box(track, Detections.empty()) == tuple(box + 5.0)
    assert matched_box(track, None) == tuple(box + 5.0)


def test_crane_crops_cut_each_assigned_camera_and_skip_a_camera_without_a_frame() -> None:
    front = ScriptedFront(stop_and_go())
    frames = {c: image(c, 6) for c in ("c1", "c2", "c3")}
    step = front.step(at(6), frames)
    crops = crane_crops(step, {"c1": frames["c1"]})
    assert list(crops) == [CRANE_ID]
    assert list(crops[CRANE_ID]) == ["c1"]
    window = crop_window(box_of("c1", 6), SIDE_FACTOR)
    cut = crops[CRANE_ID]["c1"]
    assert cut.time == at(6)
    np.testing.assert_array_equal(cut.image, crop(frames["c1"], window, CLIP_SIZE))
    assert crane_crops(PerceptionStep(at(6), {}, {}, [], None), frames) == {}


def test_a_crops_keypoints_are_the_tracks_in_crop_pixels() -> None:
    front = ScriptedFront(stop_and_go())
    frames = {c: image(c, 6) for c in ("c1", "c2", "c3")}
    step = front.step(at(6), frames)
    track = next(t for t in step.tracks["c1"])
    for size in (CLIP_SIZE, 80):
        cut = crane_crops(step, frames, size=size, side_factor=2.5)[CRANE_ID]["c1"]
        window = crop_window(box_of("c1", 6), 2.5)
        assert cut.image.shape == (size, size, 3)
        assert cut.keypoints is not None
        np.testing.assert_allclose(
            cut.keypoints[:, :2], window.to_crop(track.keypoints[:, :2], size), atol=1e-4
        )
        np.testing.assert_allclose(cut.keypoints[:, 2], track.keypoints[:, 2], atol=1e-6)


@pytest.mark.parametrize(
    ("count", "clipped"), [(0, False), (3, False), (4, True), (10, True), (40, True)]
)
def test_view_clips_sample_evenly_and_need_four_frames(count: int, clipped: bool) -> None:
    crops = [Crop(at(k), np.full((CLIP_SIZE, CLIP_SIZE, 3), k, np.uint8)) for k in range(count)]
    clips = view_clips({"c1": crops} if crops else {})
    assert ("c1" in clips) == clipped
    if clipped:
        first_pixels = clips["c1"][:, 0, 0, 0].tolist()
        assert first_pixels == [int(p) for p in sample_positions(count, CLIP_FRAMES)]
        assert (first_pixels[0], first_pixels[-1]) == (0, count - 1)


def test_the_crop_buffer_is_bounded_and_forgets_before_an_instant() -> None:
    buffer = CropBuffer(frames=3)
    blank = np.zeros((2, 2, 3), np.uint8)
    for k in range(5):
        buffer.add(CRANE_ID, "c1", Crop(at(k), blank))
    assert len(buffer) == 3
    assert [c.time for c in buffer.between(CRANE_ID, at(0), at(9))["c1"]] == [at(2), at(3), at(4)]
    buffer.forget_before(CRANE_ID, at(4))
    assert len(buffer) == 1
    assert buffer.between("crane-2", at(0), at(9)) == {}
    with pytest.raises(ValueError, match="at least one frame"):
        CropBuffer(frames=0)


def test_the_front_ends_step_carries_the_localizers_assignment() -> None:
    from tests.unit.test_perception import CAMERA_IDS, SITE_AS_SHOWN, GroundTruthPose, frame

    front = FrontEnd(SITE_AS_SHOWN, GroundTruthPose())
    for k in range(4):
        step = front.step(at(k), {c: frame(c) for c in CAMERA_IDS})
    assert step.assignment is front.localizer.last_assignment
    assert step.assignment is not None
    crops = crane_crops(step, {c: frame(c) for c in CAMERA_IDS})
    placed = {p.crane for p in step.positions if p.quality != "predicted"}
    assert set(crops) == placed
    for crane, by_camera in crops.items():
        assert set(by_camera) == {o.camera_id for o in step.assignment.observations[crane]}


# --- sinks ---------------------------------------------------------------------------------


@dataclass
class FakeStore:
    facts: list[Fact] = field(default_factory=list)
    positions: list[CranePosition] = field(default_factory=list)

    def append(self, facts: Any, expected_position: int | None = None) -> None:
        self.facts.extend(facts)

    def append_positions(self, positions: Sequence[CranePosition]) -> int:
        self.positions.extend(positions)
        return len(positions)


@dataclass
class FakeEmitter:
    facts: list[Fact] = field(default_factory=list)
    positions: list[CranePosition] = field(default_factory=list)
    evidence: list[dict[str, Any]] = field(default_factory=list)

    def emit_fact(self, fact: Fact) -> None:
        self.facts.append(fact)

    def emit_position(self, position: CranePosition) -> None:
        self.positions.append(position)

    def emit_evidence(self, item: Mapping[str, Any]) -> None:
        self.evidence.append(dict(item))


def test_the_store_and_emitter_sinks_pass_everything_on() -> None:
    script = stop_and_go()
    store, emitter = FakeStore(), FakeEmitter()
    for sink in (StoreSink(store), EmitterSink(emitter)):
        pipeline = SitePipeline(SITE, ScriptedFront(script), FakeClassifier(), sink)
        for k in range(len(script)):
            pipeline.step(at(k), {c: image(c, k) for c in ("c1", "c2", "c3")})
    for target in (store, emitter):
        assert [f.type for f in target.facts] == ["ActivityObserved"]
        assert target.positions == [i.position for i in script]
    assert store.facts == emitter.facts
    (fact,) = emitter.facts
    assert emitter.evidence  # the fact's keyframes go with it, keyed by its id
    assert {item["event_id"] for item in emitter.evidence} == {fact.event_id}
    assert {item["kind"] for item in emitter.evidence} == {"crop", "frame"}


# --- the carry witness ----------------------------------------------------------------------


@dataclass
class ScriptedCarry:
    """A carry classifier that answers every crop of step ``k`` with ``load(k)`` (the test
    loop sets ``k``); records how many crops each call had."""

    load: Callable[[int], float]
    k: int = 0
    calls: list[int] = field(default_factory=list)

    def probabilities(self, crops: Sequence[NDArray[np.uint8]]) -> NDArray[np.float64]:
        self.calls.append(len(crops))
        assert all(c.shape == (CLIP_SIZE, CLIP_SIZE, 3) for c in crops)
        return np.full(len(crops), self.load(self.k))


def witnessed(
    script: Sequence[Instant],
    carry: ScriptedCarry,
    classifier: FakeClassifier,
    site: Site = SITE,
    loads: LoadSource | None = None,
) -> tuple[SitePipeline, CollectingSink, list[Decision]]:
    sink = CollectingSink()
    pipeline = SitePipeline(site, ScriptedFront(script), classifier, sink, carry=carry, loads=loads)
    decided: list[Decision] = []
    for k in range(len(script)):
        carry.k = k
        frames = {c: image(c, k) for c in ("c1", "c2", "c3")}
        decided.extend(pipeline.step(at(k), frames).decisions)
    decided.extend(pipeline.finish())
    return pipeline, sink, decided


def empty_then_carrying(k: int) -> float:
    return 0.05 if k < 10 else 0.95


def test_a_stand_the_clip_calls_none_whose_crane_came_empty_and_left_carrying_is_a_grasp() -> None:
    # the stand is 5-14 s; the crane moves again at 15 s, and its third sighting after the
    # stand, at 17 s, lets the witness say it left carrying
    carry = ScriptedCarry(empty_then_carrying)
    pipeline, sink, decided = witnessed(stop_and_go(), carry, FakeClassifier("none", 0.8))
    assert handled(sink) == ["grasp"]
    assert decided[0].closed_at == at(17)
    (fact, _) = sink.facts[0]
    assert isinstance(fact, ActivityObserved)
    assert fact.confidence == pytest.approx(0.1)  # the clip's probability of a grasp
    assert (pipeline.counts.held, pipeline.counts.witnessed) == (1, 1)
    assert carry.calls[0] == 2  # c1's and c3's crops of the first step, in one call
    # without the witness the clip decides: nothing
    _, plain, _, _ = run(stop_and_go(), FakeClassifier("none", 0.8))
    assert handled(plain) == []


def test_a_grasp_by_a_crane_that_came_and_left_carrying_is_no_handling() -> None:
    pipeline, sink, _ = witnessed(
        stop_and_go(), ScriptedCarry(lambda k: 0.95), FakeClassifier("grasp", 0.95)
    )
    assert handled(sink) == []
    assert (pipeline.counts.held, pipeline.counts.witness_none) == (1, 1)


def test_a_clip_that_fits_the_load_the_crane_came_with_is_emitted_at_the_close() -> None:
    pipeline, sink, decided = witnessed(
        stop_and_go(), ScriptedCarry(empty_then_carrying), FakeClassifier("grasp", 0.95)
    )
    assert handled(sink) == ["grasp"]
    assert decided[0].closed_at == at(15)  # as without the witness: no wait
    assert pipeline.counts.held == 0


def test_a_held_stand_whose_crane_is_not_seen_leaving_is_decided_by_its_clip_in_the_end() -> None:
    # came empty, the clip says release; after the stand no camera sees the crane
    unseen_after = {c: set(range(15)) for c in ("c1", "c3")} | {"c2": {7, 8}}
    script = stop_and_go(end=30, seen_by=unseen_after)
    pipeline, sink, decided = witnessed(
        script, ScriptedCarry(lambda k: 0.05), FakeClassifier("release", 0.95)
    )
    assert handled(sink) == ["release"]
    assert decided[0].closed_at == at(14) + timedelta(seconds=WITNESS_WAIT_S)
    assert (pipeline.counts.held, pipeline.counts.witnessed) == (1, 0)


def test_a_reach_in_follows_the_load_the_witness_saw_over_the_stores() -> None:
    # the store says the crane is idle; the cameras saw it drive to the furnace carrying
    # (from 12 s, after the yard's grasp): its reach-in there is a release
    carry = ScriptedCarry(lambda k: 0.05 if k < 12 else 0.95)
    _, sink, _ = witnessed(
        grasp_then_reach_in(range(25, 50)),
        carry,
        ScriptedClassifier(script=[GRASPED, NOTHING]),
        site=REACH_IN,
        loads=ToldLoads(False),
    )
    assert handled(sink) == ["grasp", "release"]
    # unsure sightings leave the store's word
    _, unsure, _ = witnessed(
        grasp_then_reach_in(range(25, 50)),
        ScriptedCarry(lambda k: 0.05 if k < 12 else 0.6),
        ScriptedClassifier(script=[GRASPED, NOTHING]),
        site=REACH_IN,
        loads=ToldLoads(False),
    )
    assert handled(unsure) == ["grasp", "grasp"]


def test_the_witness_cannot_read_the_wider_training_crops() -> None:
    with pytest.raises(ValueError, match="the carry witness reads the classifier's crops"):
        SitePipeline(
            SITE,
            ScriptedFront([]),
            FakeClassifier(),
            CollectingSink(),
            carry=ScriptedCarry(lambda k: 0.5),
            crop_size=80,
        )


def test_a_fact_the_witness_decided_later_still_shows_its_stands_crops() -> None:
    _, sink, _ = witnessed(
        stop_and_go(), ScriptedCarry(empty_then_carrying), FakeClassifier("none", 0.8)
    )
    (_, decision) = sink.facts[0]
    crops = [e for e in decision.evidence if e.kind == "crop"]
    assert {e.camera for e in crops} == {"c1", "c3"}  # the views its clip had
    assert all(at(5) <= e.time <= at(14) for e in crops)
