"""Training the project's pose network (``training.pose_*``): labels, crops, targets and loss.

The targets are specified against the cell geometry that ``ExportedPoseNet`` decodes (the
``training.pose_model`` docstring): stride 8, cell (row i, column j) centred at (j + 0.5, i + 0.5)
in stride units, box (dx, dy, log w, log h) and keypoints (kx, ky) around that centre. The round
trip below is the contract between the two sides: targets turned into the maps a perfect network
would output, decoded in the exported graph, give back every labelled object.

The keypoint slots are the dataset's (``sim.datasets``): a crane has [gripper centre, left arm
tip, right arm tip], a door [padding ``0 0 0``, left edge, right edge]; a horizontal flip swaps
slots 1 and 2.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from numpy.typing import NDArray
from torch import Tensor

from training.pose_data import (
    MIN_SIGMA,
    REGRESSION_LEVEL,
    Augmenter,
    Crop,
    LabelledImage,
    PoseDataError,
    Targets,
    _photometric,
    encode_targets,
    parse_label_file,
    read_split,
)
from training.pose_model import (
    CLASS_COUNT,
    HEAT_CHANNEL_OF_SLOT,
    KEYPOINTS,
    STRIDE,
    ExportedPoseNet,
    KeypointRefinement,
    PoseNet,
    RawMaps,
)
from training.pose_train import box_iou, collate, pose_loss
from workers.pose import LetterboxTransform, decode_ultralytics_pose

CRANE, DOOR = 0, 1
SIZE = 288  # 36 x 36 cells

# Three objects in a 288 x 288 crop, their centres in distinct cells far apart:
# a crane (centre (84, 64): cell row 8, column 10), a door with only slots 1 and 2 labelled
# (centre (220, 200): cell 25, 27), and a far crane 6 px wide with a hidden arm tip
# (centre (203.5, 33.25): cell 4, 25, off the cell centre in both axes).
CLASSES = np.array([CRANE, DOOR, CRANE], dtype=np.int64)
BOXES = np.array(
    [[60.0, 40.0, 108.0, 88.0], [180.0, 150.0, 260.0, 250.0], [200.5, 30.25, 206.5, 36.25]],
    dtype=np.float32,
)
KEYPOINT_LABELS = np.array(
    [
        [[84.0, 86.5, 2], [62.25, 45.0, 2], [106.0, 44.75, 2]],
        [[0.0, 0.0, 0], [182.0, 201.0, 2], [257.5, 199.0, 1]],
        [[203.5, 35.0, 2], [201.0, 31.0, 1], [206.0, 31.5, 2]],
    ],
    dtype=np.float32,
)


def three_objects() -> Crop:
    image = np.zeros((SIZE, SIZE, 3), dtype=np.uint8)
    return Crop(image, CLASSES, BOXES, KEYPOINT_LABELS)


def centre_cell(box: NDArray[np.float32]) -> tuple[int, int]:
    """(row, column) of the cell holding the box centre: floor(centre / 8)."""
    return math.floor((box[1] + box[3]) / 2 / STRIDE), math.floor((box[0] + box[2]) / 2 / STRIDE)


def perfect_maps(targets: Targets) -> RawMaps:
    """What a perfect network outputs for ``targets``: confident scores at the centres only."""

    def batch(array: NDArray[np.float32]) -> Tensor:
        return torch.from_numpy(array.copy())[None]

    return RawMaps(
        scores=batch(np.where(targets.heat == 1.0, 10.0, -10.0).astype(np.float32)),
        box=batch(targets.box),
        keypoints=batch(targets.keypoints),
        visibility=batch(np.where(targets.keypoint_mask > 0, 10.0, -10.0).astype(np.float32)),
        keypoint_heat=batch(np.where(targets.keypoint_heat == 1.0, 10.0, -10.0).astype(np.float32)),
        keypoint_offset=batch(targets.keypoint_offset),
    )


class FixedMaps(PoseNet):
    """A "network" that outputs the given maps whatever its input."""

    def __init__(self, maps: RawMaps) -> None:
        super().__init__()
        self.maps = maps

    def forward(self, x: Tensor) -> RawMaps:
        return self.maps


def decoded(targets: Targets, height: int = SIZE, width: int = SIZE) -> NDArray[np.float32]:
    """``ExportedPoseNet``'s output for the perfect maps, as (cells, 4 + nc + 3k) rows."""
    exported = ExportedPoseNet(PoseNet(), height, width).eval()
    exported.net = FixedMaps(perfect_maps(targets))
    with torch.no_grad():
        out = exported(torch.zeros(1, 3, height, width))
    assert out.shape == (1, 4 + CLASS_COUNT + 3 * KEYPOINTS, (height // 8) * (width // 8))
    rows: NDArray[np.float32] = out[0].T.numpy()
    return rows


# --- the round trip: targets -> perfect maps -> exported decoding -> the labels -----------------


def test_perfect_maps_decode_to_every_object_s_box_and_labelled_keypoints() -> None:
    crop = three_objects()
    rows = decoded(encode_targets(crop))
    cells_per_row = SIZE // STRIDE
    for k, (cls, box, keypoints) in enumerate(zip(CLASSES, BOXES, KEYPOINT_LABELS, strict=True)):
        i, j = centre_cell(box)
        row = rows[i * cells_per_row + j]
        centre = [(box[0] + box[2]) / 2, (box[1] + box[3]) / 2]
        size = [box[2] - box[0], box[3] - box[1]]
        np.testing.assert_allclose(row[0:2], centre, atol=1e-4, err_msg=f"object {k} centre")
        np.testing.assert_allclose(row[2:4], size, atol=1e-4, err_msg=f"object {k} size")
        scores = row[4 : 4 + CLASS_COUNT]
        assert scores[cls] > 0.99, f"object {k}: its class scores {scores[cls]}"
        assert scores[1 - cls] < 1e-3, f"object {k}: the other class scores {scores[1 - cls]}"
        predicted = row[4 + CLASS_COUNT :].reshape(KEYPOINTS, 3)
        for m in range(KEYPOINTS):
            if keypoints[m, 2] > 0:
                np.testing.assert_allclose(
                    predicted[m, :2], keypoints[m, :2], atol=1e-4, err_msg=f"object {k} kp {m}"
                )
                assert predicted[m, 2] > 0.99
            else:
                assert predicted[m, 2] < 1e-3, f"object {k}: unlabelled keypoint {m} is visible"
    centres = {i * cells_per_row + j for i, j in map(centre_cell, BOXES)}
    others = np.delete(rows[:, 4 : 4 + CLASS_COUNT], sorted(centres), axis=0)
    assert others.max() <= 0.5, "a cell that is no object's centre scores"


def test_only_the_peak_of_a_spread_out_score_scores() -> None:
    # a network whose scores are the heat maps themselves: the cells beside each centre score
    # above 0.5 too (the door's ~0.8), and the exported 3 x 3 peak test must leave the centres
    targets = encode_targets(three_objects())
    heat = np.clip(targets.heat, 1e-6, 1 - 1e-6)
    perfect = perfect_maps(targets)
    maps = replace(perfect, scores=torch.from_numpy(np.log(heat / (1 - heat)))[None])
    exported = ExportedPoseNet(PoseNet(), SIZE, SIZE).eval()
    exported.net = FixedMaps(maps)
    with torch.no_grad():
        scores = exported(torch.zeros(1, 3, SIZE, SIZE))[0, 4 : 4 + CLASS_COUNT].numpy()
    assert (targets.heat > 0.5).sum() > 3 * len(CLASSES)
    cells_per_row = SIZE // STRIDE
    scoring = {(int(c), int(a)) for c, a in zip(*np.nonzero(scores > 0.5), strict=True)}
    expected = {
        (int(cls), i * cells_per_row + j)
        for cls, (i, j) in zip(CLASSES, map(centre_cell, BOXES), strict=True)
    }
    assert scoring == expected


def test_the_inference_decoder_reads_the_exported_output_back_into_the_labels() -> None:
    rows = decoded(encode_targets(three_objects()))
    identity = LetterboxTransform(1.0, 0.0, 0.0, SIZE, SIZE)
    detections = decode_ultralytics_pose(
        rows.T[None],
        identity,
        class_count=CLASS_COUNT,
        conf_threshold=0.5,
        iou_threshold=0.7,
        max_detections=100,
    )
    assert len(detections.class_ids) == len(CLASSES)
    order = np.argsort(detections.boxes_xyxy[:, 0])  # as labelled: by x0
    np.testing.assert_array_equal(detections.class_ids[order], CLASSES)
    np.testing.assert_allclose(detections.boxes_xyxy[order], BOXES, atol=1e-3)
    door = detections.keypoints[order[1]]
    # the door's model keypoints 1, 2 land in Detections' slots 0, 1; slot 2 is unused
    np.testing.assert_allclose(door[:2, :2], KEYPOINT_LABELS[1, 1:, :2], atol=1e-3)
    assert door[2, 2] == 0.0


# --- keypoint heat maps and the snap to their peaks ---------------------------------------------


def exported_rows(maps: RawMaps, refinement: KeypointRefinement | None) -> NDArray[np.float32]:
    exported = ExportedPoseNet(PoseNet(), SIZE, SIZE, refinement).eval()
    exported.net = FixedMaps(maps)
    with torch.no_grad():
        rows: NDArray[np.float32] = exported(torch.zeros(1, 3, SIZE, SIZE))[0].T.numpy()
    return rows


def keypoints_at_centre(rows: NDArray[np.float32], box: NDArray[np.float32]) -> NDArray[np.float32]:
    i, j = centre_cell(box)
    row = rows[i * (SIZE // STRIDE) + j]
    keypoints: NDArray[np.float32] = row[4 + CLASS_COUNT :].reshape(KEYPOINTS, 3)[:, :2]
    return keypoints


def with_regression_off(maps: RawMaps, box: NDArray[np.float32], dx: float) -> RawMaps:
    """``maps`` with every keypoint the cell centred on ``box`` regresses ``dx`` cells off in x."""
    i, j = centre_cell(box)
    keypoints = maps.keypoints.clone()
    keypoints[0, 0::2, i, j] += dx
    return replace(maps, keypoints=keypoints)


def test_each_visible_keypoint_peaks_at_1_in_its_kind_s_map_with_its_sub_cell_offset() -> None:
    targets = encode_targets(three_objects())
    crane, door, far = KEYPOINT_LABELS
    expected = {  # (channel, row, column) -> the keypoint, for the visible ones only
        (channel(CRANE, 0), *cell_of(crane[0])): crane[0],
        (channel(CRANE, 1), *cell_of(crane[1])): crane[1],
        (channel(CRANE, 2), *cell_of(crane[2])): crane[2],
        (channel(DOOR, 1), *cell_of(door[1])): door[1],
        (channel(CRANE, 0), *cell_of(far[0])): far[0],
        (channel(CRANE, 2), *cell_of(far[2])): far[2],
    }
    peaks = {tuple(int(v) for v in index) for index in np.argwhere(targets.keypoint_peak > 0)}
    assert peaks == set(expected)  # the hidden door edge and far-crane arm tip have none
    assert HEAT_CHANNEL_OF_SLOT[CRANE][1] == HEAT_CHANNEL_OF_SLOT[CRANE][2]  # tips: one kind
    for (c, i, j), keypoint in expected.items():
        assert targets.keypoint_heat[c, i, j] == 1.0
        x, y = targets.keypoint_offset[2 * c, i, j], targets.keypoint_offset[2 * c + 1, i, j]
        np.testing.assert_allclose(
            [(x + j + 0.5) * STRIDE, (y + i + 0.5) * STRIDE], keypoint[:2], atol=1e-4
        )
    assert targets.keypoint_heat.max() <= 1.0
    assert (targets.keypoint_heat == 1.0).sum() == len(expected)


def channel(cls: int, slot: int) -> int:
    kind = HEAT_CHANNEL_OF_SLOT[cls][slot]
    assert kind is not None
    return kind


def cell_of(keypoint: NDArray[np.float32]) -> tuple[int, int]:
    return math.floor(keypoint[1] / STRIDE), math.floor(keypoint[0] / STRIDE)


def test_a_large_object_s_keypoints_regressed_off_snap_to_the_peaks_of_their_kind() -> None:
    maps = with_regression_off(perfect_maps(encode_targets(three_objects())), BOXES[0], 1.25)
    crane = KEYPOINT_LABELS[0]
    plain = keypoints_at_centre(exported_rows(maps, None), BOXES[0])
    np.testing.assert_allclose(plain, crane[:, :2] + [1.25 * STRIDE, 0.0], atol=1e-4)
    snapped = keypoints_at_centre(exported_rows(maps, KeypointRefinement()), BOXES[0])
    # 10 px off is within the gate (0.4 of the 48 px box): each point finds its own peak, the
    # two arm tips (one map) each the nearer one
    np.testing.assert_allclose(snapped, crane[:, :2], atol=1e-4)


def test_a_small_object_keeps_its_regressed_keypoints() -> None:
    maps = with_regression_off(perfect_maps(encode_targets(three_objects())), BOXES[2], 0.25)
    far = keypoints_at_centre(exported_rows(maps, KeypointRefinement()), BOXES[2])
    # 6 px wide: under min_object_px, so the 2 px of regression error stays
    np.testing.assert_allclose(far[0], KEYPOINT_LABELS[2, 0, :2] + [2.0, 0.0], atol=1e-4)


def test_a_peak_beyond_the_gate_or_below_the_score_floor_is_not_taken() -> None:
    perfect = perfect_maps(encode_targets(three_objects()))
    far_off = with_regression_off(perfect, BOXES[0], 3.0)  # 24 px: beyond 0.4 x 48 px
    kept = keypoints_at_centre(exported_rows(far_off, KeypointRefinement()), BOXES[0])
    np.testing.assert_allclose(kept[0], KEYPOINT_LABELS[0, 0, :2] + [24.0, 0.0], atol=1e-4)
    faint = replace(
        with_regression_off(perfect, BOXES[0], 1.25),
        keypoint_heat=torch.where(perfect.keypoint_heat > 0, -1.0, -10.0),  # sigmoid 0.27 ...
    )
    weak = KeypointRefinement(min_peak=0.3)  # ... under this floor
    kept = keypoints_at_centre(exported_rows(faint, weak), BOXES[0])
    np.testing.assert_allclose(kept[0], KEYPOINT_LABELS[0, 0, :2] + [10.0, 0.0], atol=1e-4)


def test_a_door_s_edges_snap_to_door_edge_peaks_not_to_a_crane_s() -> None:
    targets = encode_targets(three_objects())
    maps = with_regression_off(perfect_maps(targets), BOXES[1], -0.75)
    door = keypoints_at_centre(exported_rows(maps, KeypointRefinement()), BOXES[1])
    np.testing.assert_allclose(door[1], KEYPOINT_LABELS[1, 1, :2], atol=1e-4)  # visible: snapped
    # the hidden right edge has no peak of its own and the left edge's is 75 px away: kept
    np.testing.assert_allclose(door[2], KEYPOINT_LABELS[1, 2, :2] - [6.0, 0.0], atol=1e-4)


# --- the heat map and the regression cells ------------------------------------------------------


def one_object(cls: int, box: list[float], keypoints: list[list[float]], size: int = 160) -> Crop:
    return Crop(
        np.zeros((size, size, 3), dtype=np.uint8),
        np.array([cls], dtype=np.int64),
        np.array([box], dtype=np.float32),
        np.array([keypoints], dtype=np.float32),
    )


def test_the_heat_peaks_at_exactly_1_on_the_centre_cell_and_falls_off_as_a_gaussian() -> None:
    # centre (100, 60) px = (12.5, 7.5) cells: cell row 7, column 12; 48 x 24 px = 6 x 3 cells
    crop = one_object(CRANE, [76.0, 48.0, 124.0, 72.0], [[100, 70, 2], [80, 50, 2], [120, 50, 2]])
    targets = encode_targets(crop)
    heat = targets.heat[CRANE]
    assert targets.heat.shape == (CLASS_COUNT, 20, 20)
    assert heat[7, 12] == 1.0
    assert np.count_nonzero(heat == 1.0) == 1
    assert not targets.heat[DOOR].any()
    # sigma: a sixth of the box size per axis in cells, at least MIN_SIGMA
    sx, sy = max(6 / 6, MIN_SIGMA), max(3 / 6, MIN_SIGMA)
    rows, cols = np.mgrid[0:20, 0:20]
    gaussian = np.exp(-((cols - 12) ** 2) / (2 * sx * sx) - (rows - 7) ** 2 / (2 * sy * sy))
    np.testing.assert_allclose(heat, gaussian, rtol=1e-5, atol=1e-7)
    assert np.all(np.diff(heat[7, 12:]) < 0)
    assert np.all(np.diff(heat[7, :13]) > 0)

    # the box is regressed where the Gaussian reaches REGRESSION_LEVEL, weighted by it
    assert targets.weight[7, 12] == 1.0
    np.testing.assert_allclose(
        targets.weight, np.where(gaussian >= REGRESSION_LEVEL, gaussian, 0.0), rtol=1e-5
    )
    assert targets.weight[7, 13] > 0
    assert targets.weight[8, 12] == 0
    for col in (11, 12, 13):  # each cell regresses the same box around its own centre
        np.testing.assert_allclose(
            targets.box[:, 7, col], [12.5 - (col + 0.5), 0.0, math.log(6), math.log(3)], atol=1e-6
        )
        np.testing.assert_allclose(
            targets.keypoints[:, 7, col],
            [12.5 - (col + 0.5), 8.75 - 7.5, 10 - (col + 0.5), 6.25 - 7.5, 15 - (col + 0.5), -1.25],
            atol=1e-6,
        )
    assert targets.keypoint_mask[:, 7, 12].tolist() == [1.0, 1.0, 1.0]
    assert not targets.keypoint_mask[:, targets.weight == 0].any()


def test_a_small_object_still_gets_its_centre_cell_weighted() -> None:
    # 4 x 4 px: sigma clamps to MIN_SIGMA, only the centre cell reaches the regression level
    crop = one_object(CRANE, [41.0, 41.0, 45.0, 45.0], [[43, 43, 2], [41, 41, 1], [45, 41, 2]])
    targets = encode_targets(crop)
    assert targets.heat[CRANE, 5, 5] == 1.0
    assert np.count_nonzero(targets.weight) == 1
    assert targets.weight[5, 5] == 1.0
    np.testing.assert_allclose(
        targets.box[:, 5, 5], [43 / 8 - 5.5, 43 / 8 - 5.5, math.log(0.5), math.log(0.5)], atol=1e-6
    )


def test_objects_of_two_classes_in_separate_cells_keep_their_own_maps() -> None:
    crop = three_objects()
    targets = encode_targets(crop)
    (ci, cj), (di, dj) = centre_cell(BOXES[0]), centre_cell(BOXES[1])
    assert (ci, cj) == (8, 10)
    assert (di, dj) == (25, 27)
    assert targets.heat[CRANE, ci, cj] == 1.0
    assert targets.heat[DOOR, di, dj] == 1.0
    assert targets.heat[DOOR, ci, cj] < 1e-6
    assert targets.heat[CRANE, di, dj] < 1e-6
    for (i, j), box, keypoints in (
        ((ci, cj), BOXES[0], KEYPOINT_LABELS[0]),
        ((di, dj), BOXES[1], KEYPOINT_LABELS[1]),
    ):
        assert targets.weight[i, j] == 1.0
        expected_box = [
            (box[0] + box[2]) / 2 / STRIDE - (j + 0.5),
            (box[1] + box[3]) / 2 / STRIDE - (i + 0.5),
            math.log((box[2] - box[0]) / STRIDE),
            math.log((box[3] - box[1]) / STRIDE),
        ]
        np.testing.assert_allclose(targets.box[:, i, j], expected_box, atol=1e-6)
        labelled = keypoints[:, 2] > 0
        np.testing.assert_array_equal(targets.keypoint_mask[:, i, j], labelled.astype(np.float32))
        offsets = keypoints[:, :2] / STRIDE - [j + 0.5, i + 0.5]
        np.testing.assert_allclose(
            targets.keypoints[:, i, j].reshape(KEYPOINTS, 2)[labelled], offsets[labelled], atol=1e-6
        )
    # the door's padding slot 0 is neither regressed nor its visibility taught as visible
    assert targets.keypoint_mask[0, di, dj] == 0.0
    assert targets.keypoints[0:2, di, dj].tolist() == [0.0, 0.0]


def test_an_object_centred_outside_the_crop_leaves_no_target() -> None:
    crop = one_object(CRANE, [150.0, 10.0, 190.0, 30.0], [[170, 20, 2], [155, 12, 2], [185, 12, 2]])
    targets = encode_targets(crop)
    assert not targets.heat.any()
    assert not targets.weight.any()


# --- the augmenter ------------------------------------------------------------------------------


def write_image(path: Path, rgb: NDArray[np.uint8]) -> Path:
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return path


def labelled(
    path: Path, boxes: list[list[float]], keypoints: list[list[list[float]]]
) -> LabelledImage:
    return LabelledImage(
        path,
        np.zeros(len(boxes), dtype=np.int64),
        np.array(boxes, dtype=np.float32).reshape(-1, 4),
        np.array(keypoints, dtype=np.float32).reshape(-1, KEYPOINTS, 3),
    )


def test_a_horizontal_flip_mirrors_x_and_swaps_the_left_and_right_keypoints(tmp_path: Path) -> None:
    # 64 x 64, bright left half: the crop is the whole image (scale 1, crop size = image size),
    # so a flipped crop is the one whose right half is bright
    rgb = np.zeros((64, 64, 3), dtype=np.uint8)
    rgb[:, :32] = 255
    box = [10.0, 20.0, 30.0, 44.0]
    kps = [[20.0, 40.0, 2.0], [12.0, 22.0, 2.0], [28.0, 23.0, 1.0]]
    item = labelled(write_image(tmp_path / "half.png", rgb), [box], [kps])
    augment = Augmenter(crop_size=64, scale_range=(1.0, 1.0))

    seen = set()
    for seed in range(40):
        crop = augment(item, random.Random(seed))
        flipped = crop.image[:, 32:].mean() > crop.image[:, :32].mean()
        seen.add(flipped)
        if flipped:
            np.testing.assert_allclose(crop.boxes[0], [63 - 30, 20, 63 - 10, 44])
            # slot 0 stays (mirrored), slots 1 and 2 swap: the old right tip is the new left
            np.testing.assert_allclose(
                crop.keypoints[0], [[63 - 20, 40, 2], [63 - 28, 23, 1], [63 - 12, 22, 2]]
            )
        else:
            np.testing.assert_allclose(crop.boxes[0], box)
            np.testing.assert_allclose(crop.keypoints[0], kps)
        if seen == {True, False}:
            break
    assert seen == {True, False}, "40 seeds never both flipped and kept a crop"


def test_a_flipped_crop_s_left_keypoint_is_on_its_left(tmp_path: Path) -> None:
    rgb = np.zeros((64, 64, 3), dtype=np.uint8)
    item = labelled(
        write_image(tmp_path / "black.png", rgb),
        [[10.0, 20.0, 50.0, 44.0]],
        [[[30.0, 40.0, 2.0], [12.0, 22.0, 2.0], [48.0, 23.0, 2.0]]],
    )
    augment = Augmenter(crop_size=64, scale_range=(1.0, 1.0))
    for seed in range(10):
        crop = augment(item, random.Random(seed))
        assert crop.keypoints[0, 1, 0] < crop.keypoints[0, 2, 0], f"seed {seed}"
        assert crop.boxes[0, 0] < crop.boxes[0, 2], f"seed {seed}"


@pytest.mark.parametrize(("height", "width"), [(96, 128), (40, 50)])
def test_crops_are_uint8_of_the_crop_size_and_the_labels_follow_the_pixels(
    tmp_path: Path, height: int, width: int
) -> None:
    # one bright 3 x 3 dot at the crane's gripper keypoint on a dark grey image; the crop is
    # scaled, placed, maybe flipped and jittered, and the dot must stay under its keypoint
    # (the 40 x 50 image is smaller than the crop: padded)
    rgb = np.full((height, width, 3), 40, dtype=np.uint8)
    x, y = width // 2 + 3, height // 2 - 2
    rgb[y - 1 : y + 2, x - 1 : x + 2] = 255
    item = labelled(
        write_image(tmp_path / "dot.png", rgb),
        [[x - 8.0, y - 8.0, x + 8.0, y + 8.0]],
        [[[x, y, 2.0], [x - 6.0, y - 6.0, 2.0], [x + 6.0, y - 6.0, 2.0]]],
    )
    augment = Augmenter(crop_size=64, aimed_share=1.0)
    for seed in range(8):
        crop = augment(item, random.Random(seed))
        assert crop.image.dtype == np.uint8, f"seed {seed}"
        assert crop.image.shape == (64, 64, 3), f"seed {seed}"
        grey = crop.image.astype(np.float32).mean(axis=2)
        peak_y, peak_x = np.unravel_index(np.argmax(grey), grey.shape)
        kx, ky = crop.keypoints[0, 0, :2]
        distance = max(abs(peak_x - kx), abs(peak_y - ky))
        assert distance <= 1.5, (
            f"seed {seed}: the dot is at ({peak_x}, {peak_y}), its keypoint at ({kx}, {ky})"
        )
        centre = (crop.boxes[0, :2] + crop.boxes[0, 2:]) / 2
        assert np.hypot(*(centre - [kx, ky])) < 1.5, f"seed {seed}: box and keypoint parted"


def test_the_same_seed_gives_the_same_crop(tmp_path: Path) -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (80, 96, 3), dtype=np.uint8)
    item = labelled(
        write_image(tmp_path / "noise.png", rgb), [[20, 20, 40, 40]], [[[30, 30, 2]] * 3]
    )
    augment = Augmenter(crop_size=64)
    first, second = augment(item, random.Random(7)), augment(item, random.Random(7))
    np.testing.assert_array_equal(first.image, second.image)
    np.testing.assert_array_equal(first.keypoints, second.keypoints)


# --- box IoU and the loss -----------------------------------------------------------------------


def box_map(dx: float, dy: float, w: float, h: float) -> Tensor:
    """A (1, 4, 1, 1) box map of one cell: a w x h box (stride units) centred at (dx, dy)."""
    return torch.tensor([dx, dy, math.log(w), math.log(h)], dtype=torch.float32).view(1, 4, 1, 1)


def test_box_iou_of_identical_maps_is_1() -> None:
    generator = torch.Generator().manual_seed(3)
    boxes = torch.rand(2, 4, 5, 6, generator=generator) * 2 - 1
    iou = box_iou(boxes, boxes.clone())
    assert iou.shape == (2, 5, 6)
    torch.testing.assert_close(iou, torch.ones_like(iou))


def test_box_iou_of_disjoint_boxes_is_0() -> None:
    assert box_iou(box_map(0, 0, 2, 2), box_map(3, 0, 2, 2)).item() == 0.0
    assert box_iou(box_map(0, 0, 2, 2), box_map(0, -2.5, 1, 2)).item() == 0.0


def test_box_iou_of_overlapping_boxes() -> None:
    # shifted by half its width: intersection 1/2 of a unit box, union 3/2
    assert box_iou(box_map(0, 0, 1, 1), box_map(0.5, 0, 1, 1)).item() == pytest.approx(1 / 3)
    # the right half of a 2 x 1 box is a 1 x 1 box: IoU 1/2, whichever is predicted
    assert box_iou(box_map(0, 0, 2, 1), box_map(0.5, 0, 1, 1)).item() == pytest.approx(0.5)
    assert box_iou(box_map(0.5, 0, 1, 1), box_map(0, 0, 2, 1)).item() == pytest.approx(0.5)
    # unit boxes moved (0.75, 0.75) apart: intersection 1/4 x 1/4
    assert box_iou(box_map(0, 0, 1, 1), box_map(0.75, 0.75, 1, 1)).item() == pytest.approx(
        (1 / 16) / (2 - 1 / 16)
    )


def loss_batch() -> tuple[RawMaps, dict[str, Tensor], Targets]:
    crop = three_objects()
    targets = encode_targets(crop)
    return perfect_maps(targets), collate([crop.image], [targets]), targets


def test_the_loss_of_perfect_maps_is_nearly_0() -> None:
    maps, batch, _ = loss_batch()
    parts = pose_loss(maps, batch)
    assert set(parts) == {
        "total",
        "focal",
        "box",
        "iou",
        "keypoints",
        "visibility",
        "keypoint_heat",
        "keypoint_offset",
    }
    assert parts["box"].item() < 1e-6
    assert parts["iou"].item() < 1e-5
    assert parts["keypoints"].item() < 1e-6
    assert 0 <= parts["focal"].item() < 1e-3
    assert 0 <= parts["visibility"].item() < 1e-3
    assert 0 <= parts["keypoint_heat"].item() < 1e-3
    assert parts["keypoint_offset"].item() < 1e-6
    assert parts["total"].item() < 3e-3


def test_a_wrong_keypoint_raises_the_keypoint_term_and_only_it() -> None:
    maps, batch, targets = loss_batch()
    i, j = centre_cell(BOXES[0])
    wrong = maps.keypoints.clone()
    wrong[0, 2, i, j] += 1.0  # the crane's left arm tip 1 cell off in x at its centre cell
    parts = pose_loss(replace(maps, keypoints=wrong), batch)
    base = pose_loss(maps, batch)
    labelled_weight = float((targets.keypoint_mask * targets.weight).sum() * 2)
    # the error is weighted by the centre cell's weight (1) over the labelled coordinates' weight
    assert parts["keypoints"].item() == pytest.approx(1.0 / labelled_weight, rel=1e-4)
    for name in ("focal", "box", "iou", "visibility", "keypoint_heat", "keypoint_offset"):
        assert parts[name].item() == pytest.approx(base[name].item(), abs=1e-9), name


def swap_tips(keypoints: Tensor, i: int, j: int) -> Tensor:
    """The keypoint maps with the cell's slots 1 and 2 (x, y each) exchanged."""
    swapped = keypoints.clone()
    swapped[0, 2:4, i, j], swapped[0, 4:6, i, j] = keypoints[0, 4:6, i, j], keypoints[0, 2:4, i, j]
    return swapped


def test_a_crane_with_its_arm_tips_exchanged_costs_nothing_a_door_with_its_edges_does() -> None:
    maps, batch, _ = loss_batch()
    i, j = centre_cell(BOXES[0])
    crane = replace(maps, keypoints=swap_tips(maps.keypoints, i, j))
    assert pose_loss(crane, batch)["keypoints"].item() < 1e-6
    i, j = centre_cell(BOXES[1])
    door = replace(maps, keypoints=swap_tips(maps.keypoints, i, j))
    assert pose_loss(door, batch)["keypoints"].item() > 1e-3


def test_an_unlabelled_keypoint_costs_nothing() -> None:
    maps, batch, _ = loss_batch()
    i, j = centre_cell(BOXES[1])
    junk = maps.keypoints.clone()
    junk[0, 0:2, i, j] = 5.0  # the door's padding slot 0
    assert pose_loss(replace(maps, keypoints=junk), batch)["keypoints"].item() < 1e-6


def test_a_wrong_box_raises_the_box_and_iou_terms() -> None:
    maps, batch, _ = loss_batch()
    i, j = centre_cell(BOXES[0])
    wrong = maps.box.clone()
    wrong[0, 0, i, j] += 2.0  # 2 cells off: this 6-cell box keeps IoU 4/8 = 1/2
    parts = pose_loss(replace(maps, box=wrong), batch)
    assert parts["box"].item() > 0.01
    assert parts["iou"].item() > 0.01


def test_a_missed_centre_raises_the_focal_term() -> None:
    maps, batch, _ = loss_batch()
    i, j = centre_cell(BOXES[0])
    missed = maps.scores.clone()
    missed[0, CRANE, i, j] = -10.0
    parts = pose_loss(replace(maps, scores=missed), batch)
    assert parts["focal"].item() > 1.0  # one of three centres at log(sigmoid(-10)) ~ -10


def test_a_wrong_keypoint_offset_raises_only_the_offset_term() -> None:
    maps, batch, targets = loss_batch()
    channel, i, j = (int(v) for v in np.argwhere(targets.keypoint_peak > 0)[0])
    wrong = maps.keypoint_offset.clone()
    wrong[0, 2 * channel, i, j] += 0.5
    parts = pose_loss(replace(maps, keypoint_offset=wrong), batch)
    peaks = float(targets.keypoint_peak.sum())
    assert parts["keypoint_offset"].item() == pytest.approx(0.5 / (2 * peaks), rel=1e-4)
    assert parts["keypoint_heat"].item() < 1e-3


def test_a_missed_keypoint_peak_raises_the_keypoint_heat_term() -> None:
    maps, batch, targets = loss_batch()
    channel, i, j = (int(v) for v in np.argwhere(targets.keypoint_peak > 0)[0])
    missed = maps.keypoint_heat.clone()
    missed[0, channel, i, j] = -10.0
    parts = pose_loss(replace(maps, keypoint_heat=missed), batch)
    assert parts["keypoint_heat"].item() > 1.0  # one of six peaks at log(sigmoid(-10)) ~ -10


# --- label files --------------------------------------------------------------------------------

CRANE_LINE = "0 0.5 0.5 0.25 0.5 0.5 0.6 2 0.4 0.3 2 0.6 0.3 1"
DOOR_LINE = "1 0.25 0.75 0.125 0.25 0 0 0 0.2 0.75 2 0.3 0.75 2"


def label_file(tmp_path: Path, *lines: str) -> Path:
    path = tmp_path / "frame_0001.txt"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def test_a_label_file_is_read_in_pixels(tmp_path: Path) -> None:
    path = label_file(tmp_path, CRANE_LINE, "", DOOR_LINE)
    classes, boxes, keypoints = parse_label_file(path, 640, 480)
    assert classes.tolist() == [CRANE, DOOR]
    np.testing.assert_allclose(boxes, [[240, 120, 400, 360], [120, 300, 200, 420]])
    np.testing.assert_allclose(
        keypoints,
        [[[320, 288, 2], [256, 144, 2], [384, 144, 1]], [[0, 0, 0], [128, 360, 2], [192, 360, 2]]],
        rtol=1e-6,
    )


def test_an_empty_label_file_is_a_background_image(tmp_path: Path) -> None:
    classes, boxes, keypoints = parse_label_file(label_file(tmp_path, ""), 640, 480)
    assert classes.shape == (0,)
    assert boxes.shape == (0, 4)
    assert keypoints.shape == (0, KEYPOINTS, 3)


@pytest.mark.parametrize(
    ("bad_line", "problem"),
    [
        ("0 0.5 0.5 0.25 0.5", "5 values, expected 14"),
        ("0 0.5 0.5 0.25 0.5 0.5 0.6 2 0.4 0.3 2 0.6 0.3 x", "not a number"),
        ("crane 0.5 0.5 0.25 0.5 0.5 0.6 2 0.4 0.3 2 0.6 0.3 1", "not a number"),
        ("2 0.5 0.5 0.25 0.5 0.5 0.6 2 0.4 0.3 2 0.6 0.3 1", "class 2 is not in 0..1"),
        ("-1 0.5 0.5 0.25 0.5 0.5 0.6 2 0.4 0.3 2 0.6 0.3 1", "class -1"),
        ("0 nan 0.5 0.25 0.5 0.5 0.6 2 0.4 0.3 2 0.6 0.3 1", "not finite"),
        ("0 0.5 0.5 -0.25 0.5 0.5 0.6 2 0.4 0.3 2 0.6 0.3 1", "negative box size"),
        ("0 0.5 0.5 0.25 0.5 0.5 0.6 7 0.4 0.3 2 0.6 0.3 1", "visibility 7 is not 0, 1 or 2"),
    ],
)
def test_a_bad_label_line_is_named_by_file_and_line(
    tmp_path: Path, bad_line: str, problem: str
) -> None:
    path = label_file(tmp_path, CRANE_LINE, DOOR_LINE, bad_line)
    with pytest.raises(PoseDataError) as caught:
        parse_label_file(path, 640, 480)
    message = str(caught.value)
    assert message.startswith(f"{path}:3: ")
    assert problem in message


def test_a_split_without_a_label_file_names_it(tmp_path: Path) -> None:
    (tmp_path / "images" / "train").mkdir(parents=True)
    (tmp_path / "labels" / "train").mkdir(parents=True)
    write_image(tmp_path / "images" / "train" / "a.jpg", np.zeros((480, 640, 3), dtype=np.uint8))
    with pytest.raises(PoseDataError, match=r"a\.txt: missing label file for a\.jpg"):
        read_split(tmp_path, "train")
    label_file(tmp_path, CRANE_LINE).rename(tmp_path / "labels" / "train" / "a.txt")
    (item,) = read_split(tmp_path, "train")
    np.testing.assert_allclose(item.boxes, [[240, 120, 400, 360]])
    with pytest.raises(PoseDataError, match="images/val: no such folder"):
        read_split(tmp_path, "val")


@pytest.mark.parametrize("suffix", [".jpg", ".png"])
def test_labels_are_scaled_by_the_image_s_own_size(tmp_path: Path, suffix: str) -> None:
    (tmp_path / "images" / "train").mkdir(parents=True)
    (tmp_path / "labels" / "train").mkdir(parents=True)
    write_image(tmp_path / "images" / "train" / f"a{suffix}", np.zeros((300, 452, 3), np.uint8))
    label_file(tmp_path, CRANE_LINE).rename(tmp_path / "labels" / "train" / "a.txt")
    (item,) = read_split(tmp_path, "train")
    np.testing.assert_allclose(item.boxes, [[0.375 * 452, 75, 0.625 * 452, 225]])


def test_photometric_jitter_changes_levels_never_where_things_are() -> None:
    """Noise is drawn afresh: no frame carries over memory of an earlier one."""
    rgb = np.zeros((64, 64, 3), dtype=np.uint8)
    rgb[:, 32:] = 255
    for seed in range(100):
        out = _photometric(rgb.copy(), random.Random(seed))
        assert out.shape == rgb.shape
        assert out.dtype == np.uint8
        assert out[:, 32:].mean() > out[:, :32].mean() + 100, f"seed {seed}"
