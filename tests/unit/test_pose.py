"""Pose inference (issue 4 item 1): letterbox, the Ultralytics decoders, NMS, the ONNX estimator.

The decoders are specified on tensors built by hand: a 64 x 64 input (A = 64 + 16 + 4 = 84
anchors), two classes (crane 0, door 1) and three keypoints, so 4 + 2 + 3 x 3 = 15 channels. The
frame is 100 px wide and 80 px high: the letterbox scales it by 0.64 to 64 x 51 and pads 6 px
above, so an input pixel (x, y) is the image pixel (x / 0.64, (y - 6) / 0.64).

The keypoints are laid out as the project's YOLO-pose data (``sim.datasets``) lays them out, so
as ``DEFAULT_CLASS_KEYPOINTS`` reads them: the crane's gripper centre, left and right arm tips are
model keypoints 0, 1 and 2; the door's left and right edges are model keypoints 1 and 2, and its
keypoint 0 is padding, which the hand-built outputs fill with junk a decoder must not read.

The project's own ("forgetrace") model is specified the same way on a rectangular input 32 px
high and 64 px wide at stride 8, so A = (32 / 8) x (64 / 8) = 32 cells, with the same 15
channels. Its frame is 128 px wide and 48 px high: the letterbox scales it by 0.5 to 64 x 24 and
pads 4 px above, so an input pixel (x, y) is the image pixel (2 x, 2 (y - 4)).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from onnx import TensorProto, helper, numpy_helper

from workers.detections import CRANE, DOOR, Detections
from workers.pose import (
    DEFAULT_CLASS_KEYPOINTS,
    ForgetracePoseLayout,
    LetterboxTransform,
    OnnxPoseEstimator,
    PoseEstimatorConfig,
    PoseInputError,
    PoseModelError,
    PoseOutputError,
    UltralyticsNmsPoseLayout,
    UltralyticsPoseLayout,
    decode_ultralytics_pose,
    decode_ultralytics_pose_nms,
    letterbox,
    non_max_suppression,
)

SIZE = 64
ANCHORS = 84
CHANNELS = 15
FRAME_WIDTH, FRAME_HEIGHT = 100, 80
SCALE, PAD_X, PAD_Y = 0.64, 0.0, 6.0
TRANSFORM = LetterboxTransform(SCALE, PAD_X, PAD_Y, FRAME_WIDTH, FRAME_HEIGHT)


def image_px(x: float, y: float) -> tuple[float, float]:
    """An input pixel of the 100 x 80 frame's letterbox, in the frame's pixels."""
    return ((x - PAD_X) / SCALE, (y - PAD_Y) / SCALE)


WIDE_INPUT = (32, 64)  # (height, width) of the forgetrace model's input
WIDE_ANCHORS = 32
WIDE_FRAME_WIDTH, WIDE_FRAME_HEIGHT = 128, 48
WIDE_TRANSFORM = LetterboxTransform(0.5, 0.0, 4.0, WIDE_FRAME_WIDTH, WIDE_FRAME_HEIGHT)


def wide_image_px(x: float, y: float) -> tuple[float, float]:
    """An input pixel of the 128 x 48 frame's letterbox into 32 x 64, in the frame's pixels."""
    return (x / 0.5, (y - 4.0) / 0.5)


# --- letterbox ---------------------------------------------------------------------------------

SHAPES = {
    "landscape": (80, 100),
    "portrait": (120, 50),
    "square": (64, 64),
    "small square (upscaled)": (30, 30),
}


INPUTS = {"square input": SIZE, "wide input": WIDE_INPUT, "tall input": (64, 32)}


@pytest.mark.parametrize("size", INPUTS.values(), ids=INPUTS.keys())
@pytest.mark.parametrize(("height", "width"), SHAPES.values(), ids=SHAPES.keys())
def test_letterbox_keeps_the_aspect_ratio_centred_on_grey(
    height: int, width: int, size: int | tuple[int, int]
) -> None:
    input_height, input_width = (size, size) if isinstance(size, int) else size
    image = np.zeros((height, width, 3), dtype=np.uint8)
    tensor, transform = letterbox(image, size)
    assert tensor.shape == (1, 3, input_height, input_width)
    assert tensor.dtype == np.float32
    assert transform.scale == pytest.approx(min(input_height / height, input_width / width))
    content = tensor[0, 0] == 0.0  # the black image; the padding is grey
    rows, cols = np.flatnonzero(content.any(axis=1)), np.flatnonzero(content.any(axis=0))
    assert (cols[0], rows[0]) == (transform.pad_x, transform.pad_y)
    right_pad, bottom_pad = input_width - 1 - cols[-1], input_height - 1 - rows[-1]
    assert right_pad - transform.pad_x in (0, 1)  # centred, the odd pixel right / below
    assert bottom_pad - transform.pad_y in (0, 1)
    assert min(transform.pad_x, transform.pad_y) == 0
    np.testing.assert_allclose(tensor[0][:, ~content], 114 / 255, rtol=1e-6)


def test_letterbox_of_the_test_frames_matches_the_constants_used_below() -> None:
    _, transform = letterbox(np.zeros((FRAME_HEIGHT, FRAME_WIDTH, 3), np.uint8), SIZE)
    assert transform == TRANSFORM
    wide = np.zeros((WIDE_FRAME_HEIGHT, WIDE_FRAME_WIDTH, 3), np.uint8)
    _, transform = letterbox(wide, WIDE_INPUT)
    assert transform == WIDE_TRANSFORM


def test_letterbox_takes_height_then_width() -> None:
    # 48 x 128 into 64 high x 32 wide: the width binds, scale 0.25 to 32 x 12, 26 px above
    tensor, transform = letterbox(np.zeros((48, 128, 3), np.uint8), (64, 32))
    assert tensor.shape == (1, 3, 64, 32)
    assert transform == LetterboxTransform(0.25, 0.0, 26.0, 128, 48)


def test_a_frame_of_the_input_size_goes_in_unscaled() -> None:
    image = np.random.default_rng(1).integers(0, 256, (480, 640, 3), np.uint8)
    tensor, transform = letterbox(image, (480, 640))
    assert transform == LetterboxTransform(1.0, 0.0, 0.0, 640, 480)
    np.testing.assert_array_equal(tensor[0], image.transpose(2, 0, 1).astype(np.float32) / 255)


@pytest.mark.parametrize(("height", "width"), SHAPES.values(), ids=SHAPES.keys())
def test_a_marker_maps_back_to_where_it_was(height: int, width: int) -> None:
    image = np.zeros((height, width, 3), dtype=np.uint8)
    y0, x0 = height // 3, width // 2
    image[y0 : y0 + 8, x0 : x0 + 8] = (255, 0, 0)  # red: RGB order must survive
    tensor, transform = letterbox(image, SIZE)
    red = (tensor[0, 0] > 0.75) & (tensor[0, 1] < 0.25)
    rows, cols = np.nonzero(red)
    seen_centre = transform.to_image([cols.mean() + 0.5, rows.mean() + 0.5])
    np.testing.assert_allclose(seen_centre, [x0 + 4, y0 + 4], atol=1.0 / transform.scale)


@pytest.mark.parametrize(("height", "width"), SHAPES.values(), ids=SHAPES.keys())
def test_points_round_trip_through_the_letterbox(height: int, width: int) -> None:
    _, transform = letterbox(np.zeros((height, width, 3), dtype=np.uint8), SIZE)
    points = np.array([[0.0, 0.0], [width, height], [width / 3, height / 2], [1.5, height - 2]])
    np.testing.assert_allclose(transform.to_image(transform.to_input(points)), points, atol=1e-9)
    corner = transform.to_input([width, height])
    assert corner[0] <= SIZE - transform.pad_x + 1
    assert corner[1] <= SIZE - transform.pad_y + 1
    np.testing.assert_allclose(transform.to_input([0, 0]), [transform.pad_x, transform.pad_y])


@pytest.mark.parametrize(
    "image",
    [np.zeros((10, 10), np.uint8), np.zeros((10, 10, 4), np.uint8), np.zeros((10, 10, 3))],
    ids=["grey", "rgba", "float"],
)
def test_letterbox_refuses_what_is_not_uint8_rgb(image: np.ndarray) -> None:
    with pytest.raises(PoseInputError):
        letterbox(image, SIZE)


# --- the hand-built Ultralytics output ---------------------------------------------------------


def anchor(
    cx: float,
    cy: float,
    w: float,
    h: float,
    scores: tuple[float, float],
    keypoints: list[tuple[float, float, float]],
) -> np.ndarray:
    return np.array([cx, cy, w, h, *scores, *np.ravel(keypoints)], dtype=np.float32)


CRANE_BEST = anchor(20, 30, 16, 20, (0.9, 0.1), [(20, 25, 0.95), (14, 38, 0.8), (26, 38, 0.2)])
CRANE_DUPLICATE = anchor(21, 31, 16, 20, (0.6, 0.05), [(21, 26, 0.9), (15, 39, 0.9), (27, 39, 0.9)])
# the door's keypoint 0 is padding with junk in it; its edges are keypoints 1 and 2
DOOR_ON_CRANE = anchor(22, 32, 20, 10, (0.2, 0.85), [(5, 5, 0.6), (12, 32, 0.9), (32, 32, 0.7)])
FAINT_CRANE = anchor(50, 50, 10, 10, (0.2, 0.1), [(50, 50, 0.9)] * 3)

# Boxes in input px: crane (12, 20, 28, 40); duplicate (13, 21, 29, 41), IoU 0.80 with it;
# door (12, 27, 32, 37), IoU 160 / 360 = 0.44 with the crane: under a 0.3 threshold it survives
# only because NMS is per class.
EXPECTED_CRANE_BOX = (*image_px(12, 20), *image_px(28, 40))  # (18.75, 21.875, 43.75, 53.125)
EXPECTED_CRANE_KEYPOINTS = [(*image_px(20, 25), 0.95), (*image_px(14, 38), 0.8)]
EXPECTED_CRANE_KEYPOINTS.append((*image_px(26, 38), 0.2))
EXPECTED_DOOR_BOX = (*image_px(12, 27), *image_px(32, 37))
# slots 0, 1 <- model keypoints 1, 2 (the edges); slot 2 empty; the junk keypoint 0 nowhere
EXPECTED_DOOR_KEYPOINTS = [(*image_px(12, 32), 0.9), (*image_px(32, 32), 0.7), (0.0, 0.0, 0.0)]


def ultralytics_output(**at_anchor: np.ndarray) -> np.ndarray:
    """(1, 15, 84), zero everywhere but the named anchors (``a17=...``)."""
    output = np.zeros((1, CHANNELS, ANCHORS), dtype=np.float32)
    for name, column in at_anchor.items():
        output[0, :, int(name[1:])] = column
    return output


SCENE = ultralytics_output(a10=CRANE_DUPLICATE, a40=CRANE_BEST, a70=DOOR_ON_CRANE, a83=FAINT_CRANE)


def decode(
    output: np.ndarray, *, iou_threshold: float = 0.3, max_detections: int = 100
) -> Detections:
    return decode_ultralytics_pose(
        output,
        TRANSFORM,
        class_count=2,
        conf_threshold=0.25,
        iou_threshold=iou_threshold,
        max_detections=max_detections,
    )


def assert_scene(detections: Detections) -> None:
    assert detections.class_ids.tolist() == [CRANE, DOOR]
    np.testing.assert_allclose(detections.scores, [0.9, 0.85], atol=1e-6)
    np.testing.assert_allclose(
        detections.boxes_xyxy, [EXPECTED_CRANE_BOX, EXPECTED_DOOR_BOX], atol=1e-4
    )
    np.testing.assert_allclose(
        detections.keypoints, [EXPECTED_CRANE_KEYPOINTS, EXPECTED_DOOR_KEYPOINTS], atol=1e-4
    )


def test_decoder_keeps_the_best_crane_and_the_door_on_it() -> None:
    detections = decode(SCENE)
    assert_scene(detections)
    np.testing.assert_allclose(detections.boxes_xyxy[0], [18.75, 21.875, 43.75, 53.125])


def test_the_default_mapping_reads_the_doors_edges_from_keypoints_1_and_2() -> None:
    assert DEFAULT_CLASS_KEYPOINTS == {CRANE: (0, 1, 2), DOOR: (1, 2)}
    # reading the door's keypoints 0 and 1 instead puts the junk in slot 0: the scene tells
    # the two apart, so assert_scene fails a decoder that reads the wrong slots
    wrong = decode_ultralytics_pose(
        SCENE,
        TRANSFORM,
        class_count=2,
        conf_threshold=0.25,
        iou_threshold=0.3,
        max_detections=100,
        class_keypoints={CRANE: (0, 1, 2), DOOR: (0, 1)},
    )
    assert wrong.class_ids.tolist() == [CRANE, DOOR]
    junk = (image_px(5, 5)[0], 0.0, 0.6)  # (7.8125, -1.5625) clipped to the frame's top
    np.testing.assert_allclose(wrong.keypoints[1, :2], [junk, (*image_px(12, 32), 0.9)], atol=1e-4)
    assert not np.allclose(wrong.keypoints[1], EXPECTED_DOOR_KEYPOINTS, atol=1e-4)


def test_decoder_nms_is_per_class() -> None:
    # the same scene with the door scored as a crane: now the crane suppresses it
    door_as_crane = DOOR_ON_CRANE.copy()
    door_as_crane[4:6] = (0.85, 0.2)
    detections = decode(ultralytics_output(a40=CRANE_BEST, a70=door_as_crane))
    assert detections.class_ids.tolist() == [CRANE]


def test_decoder_keeps_the_duplicate_under_a_looser_iou_threshold() -> None:
    detections = decode(SCENE, iou_threshold=0.9)
    assert detections.class_ids.tolist() == [CRANE, DOOR, CRANE]
    np.testing.assert_allclose(detections.scores, [0.9, 0.85, 0.6], atol=1e-6)


def test_decoder_stops_at_max_detections() -> None:
    assert decode(SCENE, max_detections=1).class_ids.tolist() == [CRANE]


def test_decoder_clips_boxes_and_keypoints_to_the_frame() -> None:
    # box (52, 25, 68, 35) in input px reaches x = 106.25 px in the 100 px frame
    edge = anchor(60, 30, 16, 10, (0.9, 0.0), [(66, 30, 0.9), (54, 2, 0.9), (60, 30, 0.9)])
    detections = decode(ultralytics_output(a5=edge))
    np.testing.assert_allclose(
        detections.boxes_xyxy, [[52 / SCALE, image_px(0, 25)[1], 100.0, image_px(0, 35)[1]]]
    )
    np.testing.assert_allclose(detections.keypoints[0, :2, :2], [[100.0, 37.5], [84.375, 0.0]])


@pytest.mark.parametrize("anchors", [ANCHORS, 0], ids=["all below threshold", "no anchors"])
def test_decoder_of_an_empty_output_gives_empty_detections(anchors: int) -> None:
    detections = decode(np.zeros((1, CHANNELS, anchors), dtype=np.float32))
    assert len(detections) == 0
    assert detections.keypoints.shape == (0, 3, 3)


def test_decoder_refuses_a_channel_count_that_is_not_4_plus_nc_plus_3k() -> None:
    with pytest.raises(PoseOutputError, match="14 channels"):
        decode(np.zeros((1, 14, ANCHORS), dtype=np.float32))


def test_decoder_drops_anchors_with_non_finite_values() -> None:
    broken = CRANE_BEST.copy()
    broken[6] = np.nan
    assert len(decode(ultralytics_output(a40=broken))) == 0


# --- the nms=True export -----------------------------------------------------------------------


def nms_row(
    box: tuple[float, float, float, float],
    score: float,
    class_id: int,
    keypoints: list[tuple[float, float, float]],
) -> np.ndarray:
    return np.array([*box, score, class_id, *np.ravel(keypoints)], dtype=np.float32)


def test_nms_export_decoder_reads_rows_best_first() -> None:
    output = np.zeros((1, 300, 15), dtype=np.float32)
    output[0, 0] = nms_row(
        (12, 27, 32, 37), 0.85, DOOR, [(5, 5, 0.6), (12, 32, 0.9), (32, 32, 0.7)]
    )
    output[0, 1] = nms_row(
        (12, 20, 28, 40), 0.9, CRANE, [(20, 25, 0.95), (14, 38, 0.8), (26, 38, 0.2)]
    )
    output[0, 2] = nms_row((40, 40, 50, 50), 0.1, CRANE, [(45, 45, 0.9)] * 3)  # below threshold
    output[0, 3] = nms_row((40, 40, 50, 50), 0.9, 7, [(45, 45, 0.9)] * 3)  # not one of ours
    detections = decode_ultralytics_pose_nms(
        output, TRANSFORM, conf_threshold=0.25, max_detections=100
    )
    assert_scene(detections)


def test_nms_export_decoder_of_padding_only_is_empty() -> None:
    output = np.zeros((1, 300, 15), dtype=np.float32)
    detections = decode_ultralytics_pose_nms(
        output, TRANSFORM, conf_threshold=0.25, max_detections=100
    )
    assert len(detections) == 0


# --- NMS against a brute-force reference -------------------------------------------------------


def iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - w * h
    return w * h / union if union > 0 else 0.0


def reference_nms(
    boxes: list[tuple[float, ...]], scores: list[float], classes: list[int], threshold: float
) -> list[int]:
    kept: list[int] = []
    for i in sorted(range(len(boxes)), key=lambda i: -scores[i]):
        if all(classes[j] != classes[i] or iou(boxes[i], boxes[j]) <= threshold for j in kept):
            kept.append(i)
    return kept


box_strategy = st.tuples(
    st.floats(0, 50), st.floats(0, 50), st.floats(0.5, 30), st.floats(0.5, 30)
).map(lambda b: (b[0], b[1], b[0] + b[2], b[1] + b[3]))


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.tuples(box_strategy, st.floats(0, 1), st.integers(0, 1)), max_size=25),
    st.floats(0.05, 0.95),
)
def test_nms_matches_brute_force(
    candidates: list[tuple[tuple[float, ...], float, int]], threshold: float
) -> None:
    boxes = [c[0] for c in candidates]
    scores = [c[1] for c in candidates]
    classes = [c[2] for c in candidates]
    kept = non_max_suppression(np.reshape(boxes, (-1, 4)), scores, classes, threshold)
    assert kept.tolist() == reference_nms(boxes, scores, classes, threshold)
    assert (
        non_max_suppression(np.reshape(boxes, (-1, 4)), scores, classes, threshold, 2).tolist()
        == (reference_nms(boxes, scores, classes, threshold)[:2])
    )


# --- the ONNX estimator ------------------------------------------------------------------------


def save_model(
    path: Path,
    table: np.ndarray,
    *,
    batch: int | str = 1,
    spatial: tuple[int | str, int | str] = (SIZE, SIZE),
    input_name: str = "images",
    metadata: dict[str, str] | None = None,
) -> Path:
    """A tiny graph: output0 = table + 0 * mean(images), so it depends on its input.

    ``spatial`` is the input's (height, width); ``metadata`` goes in the model's metadata_props.
    """
    nodes = [
        helper.make_node("ReduceMean", [input_name], ["mean"], axes=[1, 2, 3], keepdims=1),
        helper.make_node("Reshape", ["mean", "shape"], ["mean3"]),
        helper.make_node("Mul", ["mean3", "zero"], ["nothing"]),
        helper.make_node("Add", ["nothing", "table"], ["output0"]),
    ]
    initializers = [
        numpy_helper.from_array(np.array([-1, 1, 1], dtype=np.int64), "shape"),
        numpy_helper.from_array(np.array(0.0, dtype=np.float32), "zero"),
        numpy_helper.from_array(table.astype(np.float32), "table"),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny_pose",
        [helper.make_tensor_value_info(input_name, TensorProto.FLOAT, [batch, 3, *spatial])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [batch, *table.shape[1:]])],
        initializers,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    helper.set_model_props(model, metadata or {})
    onnx.checker.check_model(model)
    onnx.save(model, path)
    return path


def frame() -> np.ndarray:
    return np.random.default_rng(4).integers(0, 256, (FRAME_HEIGHT, FRAME_WIDTH, 3), np.uint8)


def config(path: Path, **fields: object) -> PoseEstimatorConfig:
    return PoseEstimatorConfig.model_validate({"path": path, **fields})


def iou_03() -> dict[str, object]:
    return {"layout": {"layout": "ultralytics", "iou_threshold": 0.3}}


def test_estimator_loads_warms_up_and_detects(tmp_path: Path) -> None:
    path = save_model(tmp_path / "pose.onnx", SCENE)
    estimator = OnnxPoseEstimator(config(path, **iou_03()))
    assert (estimator.input_size, estimator.dynamic_batch) == (SIZE, False)
    assert_scene(estimator.detect(frame()))
    batch = estimator.detect_batch([frame(), frame()])
    assert len(batch) == 2
    assert_scene(batch[1])


def test_estimator_runs_a_dynamic_batch_in_one_go(tmp_path: Path) -> None:
    path = save_model(tmp_path / "pose.onnx", SCENE, batch="batch")
    estimator = OnnxPoseEstimator(config(path, intra_op_threads=2, **iou_03()))
    assert estimator.dynamic_batch
    for detections in estimator.detect_batch([frame(), frame(), frame()]):
        assert_scene(detections)


def test_estimator_reads_the_nms_export(tmp_path: Path) -> None:
    table = np.zeros((1, 300, 15), dtype=np.float32)
    table[0, 0] = nms_row(
        (12, 20, 28, 40), 0.9, CRANE, [(20, 25, 0.95), (14, 38, 0.8), (26, 38, 0.2)]
    )
    path = save_model(tmp_path / "pose-nms.onnx", table)
    estimator = OnnxPoseEstimator(config(path, layout={"layout": "ultralytics-nms"}))
    assert isinstance(estimator.layout, UltralyticsNmsPoseLayout)
    detections = estimator.detect(frame())
    np.testing.assert_allclose(detections.boxes_xyxy, [EXPECTED_CRANE_BOX], atol=1e-4)


def test_estimator_refuses_the_wrong_channel_count_naming_file_and_expectation(
    tmp_path: Path,
) -> None:
    path = save_model(tmp_path / "fourteen.onnx", np.zeros((1, 14, ANCHORS), np.float32))
    with pytest.raises(PoseModelError, match=r"fourteen\.onnx.*14 channels, expected 15"):
        OnnxPoseEstimator(config(path))


def test_estimator_refuses_the_wrong_anchor_count(tmp_path: Path) -> None:
    path = save_model(tmp_path / "anchors.onnx", np.zeros((1, CHANNELS, 80), np.float32))
    with pytest.raises(PoseModelError, match="80 anchors, expected 84"):
        OnnxPoseEstimator(config(path))


def test_estimator_refuses_a_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "absent.onnx"
    with pytest.raises(PoseModelError, match=r"absent\.onnx: no such file"):
        OnnxPoseEstimator(config(path))


def test_estimator_refuses_a_file_that_is_not_onnx(tmp_path: Path) -> None:
    path = tmp_path / "garbage.onnx"
    path.write_bytes(b"not a model")
    with pytest.raises(PoseModelError, match=r"garbage\.onnx: cannot be loaded"):
        OnnxPoseEstimator(config(path))


def test_estimator_refuses_another_input_name(tmp_path: Path) -> None:
    path = save_model(tmp_path / "pose.onnx", SCENE, input_name="pixels")
    with pytest.raises(PoseModelError, match="expected one input 'images'"):
        OnnxPoseEstimator(config(path))


def test_estimator_needs_input_size_for_a_dynamic_spatial_size(tmp_path: Path) -> None:
    path = save_model(tmp_path / "dynamic.onnx", SCENE, spatial=("size", "size"))
    with pytest.raises(PoseModelError, match=r"dynamic spatial axes.*set input_size.*input_shape"):
        OnnxPoseEstimator(config(path))
    assert_scene(OnnxPoseEstimator(config(path, input_size=SIZE, **iou_03())).detect(frame()))


def test_estimator_refuses_an_input_size_that_contradicts_the_model(tmp_path: Path) -> None:
    path = save_model(tmp_path / "pose.onnx", SCENE)
    with pytest.raises(PoseModelError, match="fixed at 64, config asks for input_size 96"):
        OnnxPoseEstimator(config(path, input_size=96))


def test_config_refuses_keypoints_the_layout_does_not_have(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="reads keypoint 3"):
        config(tmp_path / "pose.onnx", class_keypoints={CRANE: (0, 1, 3)}, **iou_03())
    with pytest.raises(ValueError, match="extra"):
        config(tmp_path / "pose.onnx", thresold=0.5)


def test_the_model_refuses_keypoints_it_does_not_have_when_its_layout_is_not_in_the_config(
    tmp_path: Path,
) -> None:
    path = save_model(tmp_path / "pose.onnx", SCENE)
    unknown_yet = config(path, class_keypoints={CRANE: (0, 1, 3)})  # k comes from the model
    with pytest.raises(PoseModelError, match=r"pose\.onnx: class_keypoints: .*reads keypoint 3"):
        OnnxPoseEstimator(unknown_yet)
    with pytest.raises(ValueError, match="reads keypoint -1"):
        config(path, class_keypoints={CRANE: (0, -1)})


def test_the_ultralytics_layouts_refuse_a_rectangular_input(tmp_path: Path) -> None:
    table = np.zeros((1, CHANNELS, WIDE_ANCHORS), np.float32)
    path = save_model(tmp_path / "wide.onnx", table, spatial=WIDE_INPUT)
    with pytest.raises(PoseModelError, match=r"'images' is 32x64, expected square.*'ultralytics'"):
        OnnxPoseEstimator(config(path))  # no metadata: read as Ultralytics'
    with pytest.raises(PoseModelError, match="is 32x64, expected square"):
        OnnxPoseEstimator(config(path, layout={"layout": "ultralytics-nms"}))
    assert OnnxPoseEstimator(config(path, layout={"layout": "forgetrace"})).input_shape == (32, 64)


# --- the project's own model: a rectangular input, its layout in its metadata -------------------

# what training.pose_train.layout_metadata() writes: the door's edges are keypoints 1 and 2
FORGETRACE_METADATA = {
    "forgetrace_layout": json.dumps(
        {
            "layout": "forgetrace",
            "stride": 8,
            "class_count": 2,
            "keypoints_per_object": 3,
            "class_keypoints": {"0": [0, 1, 2], "1": [1, 2]},
        }
    )
}

# At cells (row 1, column 2) = anchor 10 and (row 2, column 5) = anchor 21, in input px. The
# door's keypoint 0 is padding with something in it, as a model's padding outputs are.
WIDE_CRANE = anchor(20, 12, 16, 16, (0.9, 0.1), [(20, 6, 0.95), (14, 18, 0.8), (26, 18, 0.2)])
WIDE_DOOR = anchor(44, 20, 20, 8, (0.1, 0.8), [(5, 5, 0.6), (34, 20, 0.9), (54, 20, 0.7)])


def wide_output(anchors: int = WIDE_ANCHORS) -> np.ndarray:
    output = np.zeros((1, CHANNELS, anchors), dtype=np.float32)
    output[0, :, 10] = WIDE_CRANE
    output[0, :, 21] = WIDE_DOOR
    return output


def wide_frame() -> np.ndarray:
    rng = np.random.default_rng(5)
    return rng.integers(0, 256, (WIDE_FRAME_HEIGHT, WIDE_FRAME_WIDTH, 3), np.uint8)


def assert_wide_scene(detections: Detections) -> None:
    assert detections.class_ids.tolist() == [CRANE, DOOR]
    np.testing.assert_allclose(detections.scores, [0.9, 0.8], atol=1e-6)
    np.testing.assert_allclose(
        detections.boxes_xyxy,
        [(*wide_image_px(12, 4), *wide_image_px(28, 20)), (68.0, 24.0, 108.0, 40.0)],
        atol=1e-4,
    )
    crane = [(*wide_image_px(20, 6), 0.95), (28.0, 28.0, 0.8), (52.0, 28.0, 0.2)]
    door = [(68.0, 32.0, 0.9), (108.0, 32.0, 0.7), (0.0, 0.0, 0.0)]  # slots 0, 1 <- keypoints 1, 2
    np.testing.assert_allclose(detections.keypoints, [crane, door], atol=1e-4)


def test_the_projects_model_is_read_from_its_path_alone(tmp_path: Path) -> None:
    path = save_model(
        tmp_path / "forgetrace.onnx",
        wide_output(),
        batch="batch",
        spatial=WIDE_INPUT,
        metadata=FORGETRACE_METADATA,
    )
    estimator = OnnxPoseEstimator(PoseEstimatorConfig(path=path))
    assert estimator.layout == ForgetracePoseLayout(stride=8, class_count=2, keypoints_per_object=3)
    assert estimator.layout.iou_threshold == 0.7  # the metadata sets none: the layout's default
    assert estimator.class_keypoints == {CRANE: (0, 1, 2), DOOR: (1, 2)}
    assert (estimator.input_shape, estimator.input_size) == ((32, 64), None)
    assert_wide_scene(estimator.detect(wide_frame()))
    for detections in estimator.detect_batch([wide_frame(), wide_frame()]):
        assert_wide_scene(detections)


def test_class_keypoints_in_the_config_win_over_the_metadata(tmp_path: Path) -> None:
    path = save_model(
        tmp_path / "forgetrace.onnx",
        wide_output(),
        spatial=WIDE_INPUT,
        metadata=FORGETRACE_METADATA,
    )
    estimator = OnnxPoseEstimator(config(path, class_keypoints={DOOR: (0, 1)}))
    assert isinstance(estimator.layout, ForgetracePoseLayout)
    detections = estimator.detect(wide_frame())
    assert detections.class_ids.tolist() == [DOOR]  # the crane is not in the mapping
    np.testing.assert_allclose(detections.keypoints[0, :2], [(10.0, 2.0, 0.6), (68.0, 32.0, 0.9)])
    with pytest.raises(PoseModelError, match=r"forgetrace\.onnx: .*reads keypoint 3"):
        OnnxPoseEstimator(config(path, class_keypoints={DOOR: (1, 3)}))


def test_a_layout_in_the_config_wins_and_the_metadata_is_not_read(tmp_path: Path) -> None:
    path = save_model(tmp_path / "pose.onnx", SCENE, metadata={"forgetrace_layout": "{oops"})
    assert_scene(OnnxPoseEstimator(config(path, **iou_03())).detect(frame()))


def test_a_dynamic_rectangular_input_takes_its_shape_from_the_config(tmp_path: Path) -> None:
    path = save_model(
        tmp_path / "forgetrace.onnx",
        wide_output(),
        spatial=("height", "width"),
        metadata=FORGETRACE_METADATA,
    )
    with pytest.raises(PoseModelError, match="dynamic spatial axes"):
        OnnxPoseEstimator(config(path))
    estimator = OnnxPoseEstimator(config(path, input_shape=WIDE_INPUT))
    assert estimator.input_shape == WIDE_INPUT
    assert_wide_scene(estimator.detect(wide_frame()))
    with pytest.raises(
        PoseModelError, match=r"40x60, expected both sides multiples of the stride 8"
    ):
        OnnxPoseEstimator(config(path, input_shape=(40, 60)))


def test_input_shape_is_checked_against_a_fixed_input(tmp_path: Path) -> None:
    path = save_model(
        tmp_path / "forgetrace.onnx",
        wide_output(),
        spatial=WIDE_INPUT,
        metadata=FORGETRACE_METADATA,
    )
    with pytest.raises(
        PoseModelError, match=r"fixed at 32x64, config asks for input_shape \(64, 32\)"
    ):
        OnnxPoseEstimator(config(path, input_shape=(64, 32)))
    with pytest.raises(ValueError, match="input_size or input_shape, not both"):
        config(path, input_size=64, input_shape=(64, 64))


def test_the_projects_model_refuses_an_anchor_count_that_is_not_its_grid(tmp_path: Path) -> None:
    path = save_model(
        tmp_path / "forgetrace.onnx",
        wide_output(anchors=40),  # (32 / 8) x (64 / 8) = 32
        spatial=WIDE_INPUT,
        metadata=FORGETRACE_METADATA,
    )
    with pytest.raises(
        PoseModelError, match=r"forgetrace\.onnx: output 'output0' has 40 anchors, expected 32 "
    ):
        OnnxPoseEstimator(config(path))


def forgetrace(**fields: object) -> str:
    return json.dumps({"layout": "forgetrace", **fields})


MALFORMED = {
    "not JSON": ("{layout: forgetrace", "is not JSON"),
    "not an object": ("[8]", "is not a JSON object"),
    "unknown layout": (json.dumps({"layout": "centernet"}), "is not a layout: .*'centernet'"),
    "no layout": (json.dumps({"stride": 8}), "is not a layout: .*'layout'"),
    "bad stride": (forgetrace(stride=0), r"is not a layout: forgetrace\.stride: .*greater"),
    "unknown field": (forgetrace(strides=[8]), r"is not a layout: forgetrace\.strides: Extra"),
    "class_keypoints a list": (
        forgetrace(class_keypoints=[0, 1]),
        "has class_keypoints that are not class -> keypoint indices",
    ),
    "class_keypoints out of range": (
        forgetrace(class_keypoints={"1": [1, 3]}),
        "does not fit its layout: class_keypoints: class 1 reads keypoint 3",
    ),
    "a class that is not ours": (
        forgetrace(class_keypoints={"7": [0]}),
        "does not fit its layout: class_keypoints: class 7 is not in 0..1",
    ),
}


@pytest.mark.parametrize(("value", "problem"), MALFORMED.values(), ids=MALFORMED.keys())
def test_malformed_layout_metadata_names_the_file_and_the_problem(
    tmp_path: Path, value: str, problem: str
) -> None:
    path = save_model(
        tmp_path / "broken.onnx",
        wide_output(),
        spatial=WIDE_INPUT,
        metadata={"forgetrace_layout": value},
    )
    with pytest.raises(
        PoseModelError, match=rf"broken\.onnx: metadata 'forgetrace_layout' {problem}"
    ):
        OnnxPoseEstimator(config(path))


def test_a_model_without_layout_metadata_is_read_as_ultralytics(tmp_path: Path) -> None:
    path = save_model(tmp_path / "pose.onnx", SCENE, metadata={"author": "someone"})
    estimator = OnnxPoseEstimator(config(path))
    assert estimator.layout == UltralyticsPoseLayout()
    assert estimator.input_size == SIZE
