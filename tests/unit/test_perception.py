"""The perception front end (``workers.perception.FrontEnd``): per instant, pose on every camera's
frame, each camera's tracker, then the localizer.

The pose model is replaced by the twin's exact 2-D ground truth of one instant: the model is
tested elsewhere (``tests/integration/test_perception_on_twin.py``); here the question is only
whether the front end routes frames, tracks and fixes correctly.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import timedelta

import numpy as np
import pytest
from numpy.typing import ArrayLike

from sim.annotate import annotate_targets, targets
from sim.examples import START, typical_snapshot
from tests.unit.test_localization import PINHOLES, SITE
from workers.detections import Detections
from workers.perception import FrontEnd

SNAPSHOT = typical_snapshot()
CAMERA_IDS = tuple(PINHOLES)
# The example instant has crane-1 at the low-x end, unlike the twin's days: say so, or the
# localizer's rail order would (rightly) refuse to place them.
SITE_AS_SHOWN = SITE.model_copy(update={"rail_order": {"bay-1": ("crane-1", "crane-2")}})


class GroundTruthPose:
    """Returns the instant's exact detections for the camera whose index the frame carries in
    its first pixel, and counts the frames it was given."""

    def __init__(self) -> None:
        found = targets(SITE, SNAPSHOT)
        self.detections = [
            Detections.from_annotations(annotate_targets(found, PINHOLES[c], None))
            for c in CAMERA_IDS
        ]
        self.frames_seen = 0

    def detect(self, image: ArrayLike) -> Detections:
        self.frames_seen += 1
        return self.detections[int(np.asarray(image)[0, 0, 0])]

    def detect_batch(self, images: Sequence[ArrayLike]) -> list[Detections]:
        return [self.detect(image) for image in images]


def frame(camera_id: str) -> np.ndarray:
    image = np.zeros((480, 640, 3), dtype=np.uint8)
    image[0, 0, 0] = CAMERA_IDS.index(camera_id)
    return image


def roles_seeing(crane_id: str) -> set[str]:
    """The camera roles whose frame shows both arm tips of the crane."""
    found = targets(SITE, SNAPSHOT)
    roles: set[str] = set()
    for camera_id, camera in PINHOLES.items():
        for a in annotate_targets(found, camera, None):
            if a.object_id == crane_id and all(k.visibility for k in a.keypoints[1:]):
                roles.add(SITE.camera(camera_id).role)
    return roles


def test_a_still_scene_gives_a_crane_seen_in_both_roles_a_multi_view_fix_at_its_point() -> None:
    front = FrontEnd(SITE_AS_SHOWN, GroundTruthPose())
    for k in range(4):  # SORT confirms a track after three hits
        step = front.step(START + timedelta(seconds=k), {c: frame(c) for c in CAMERA_IDS})
    fixes = {p.crane: p for p in step.positions}
    both = [c for c in SNAPSHOT.cranes if len(roles_seeing(c.crane_id)) == 2]
    assert both, "the instant must show at least one crane to both roles"
    for crane in both:
        fix = fixes[crane.crane_id]
        assert fix.quality == "multi_view"
        x, y, z = crane.representative_point
        assert np.hypot(fix.x - x, fix.y - y) < 5.0
        assert abs(fix.z - z) < 5.0
    assert front.seconds.steps == 4
    assert front.seconds.frames == 4 * len(CAMERA_IDS)
    assert front.seconds.total > 0


def test_a_camera_without_a_frame_is_left_out_and_its_tracker_does_not_age() -> None:
    pose = GroundTruthPose()
    front = FrontEnd(SITE_AS_SHOWN, pose)
    front.step(START, {c: frame(c) for c in CAMERA_IDS})
    step = front.step(START + timedelta(seconds=1), {"c1": frame("c1"), "c3": frame("c3")})
    assert set(step.detections) == {"c1", "c3"}
    assert pose.frames_seen == len(CAMERA_IDS) + 2
    assert front.trackers["c2"].frame_count == 1
    assert front.trackers["c1"].frame_count == 2


def test_frames_from_a_camera_the_site_does_not_have_are_refused_naming_it() -> None:
    front = FrontEnd(SITE_AS_SHOWN, GroundTruthPose())
    with pytest.raises(ValueError, match="not in the site: c9"):
        front.step(START, {"c1": frame("c1"), "c9": frame("c1")})
