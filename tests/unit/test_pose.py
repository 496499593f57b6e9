"""Pose inference (issue 4 item 1): letterbox, the Ultralytics decoders, NMS, the ONNX estimator.

The decoders are specified on tensors built by hand: a 64 x 64 input (A = 64 + 16 + 4 = 84
anchors), two classes (crane 0, door 1) and three keypoints, so 4 + 2 + 3 x 3 = 15 channels. The
frame is 100 px wide and 80 px high: the letterbox scales it by 0.64 to 64 x 51 and pads 6 px
above, so an input pixel (x, y) is the image pixel (x / 0.64, (y - 6) / 0.64).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from onnx import TensorProto, helper, numpy_helper

from workers.detections import CRANE, DOOR, Detections
from workers.pose import (
    LetterboxTransform,
    OnnxPoseEstimator,
    PoseEstimatorConfig,
    PoseInputError,
    PoseModelError,
    PoseOutputError,
    UltralyticsNmsPoseLayout,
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


# --- letterbox ---------------------------------------------------------------------------------

SHAPES = {
    "landscape": (80, 100),
    "portrait": (120, 50),
    "square": (64, 64),
    "small square (upscaled)": (30, 30),
}


@pytest.mark.parametrize(("height", "width"), SHAPES.values(), ids=SHAPES.keys())
def test_letterbox_keeps_the_aspect_ratio_centred_on_grey(height: int, width: int) -> None:
    image = np.zeros((height, width, 3), dtype=np.uint8)
    tensor, transform = letterbox(image, SIZE)
    assert tensor.shape == (1, 3, SIZE, SIZE)
    assert tensor.dtype == np.float32
    assert transform.scale == pytest.approx(min(SIZE / height, SIZE / width))
    content = tensor[0, 0] == 0.0  # the black image; the padding is grey
    rows, cols = np.flatnonzero(content.any(axis=1)), np.flatnonzero(content.any(axis=0))
    assert (cols[0], rows[0]) == (transform.pad_x, transform.pad_y)
    right_pad, bottom_pad = SIZE - 1 - cols[-1], SIZE - 1 - rows[-1]
    assert right_pad - transform.pad_x in (0, 1)  # centred, the odd pixel right / below
    assert bottom_pad - transform.pad_y in (0, 1)
    assert min(transform.pad_x, transform.pad_y) == 0
    np.testing.assert_allclose(tensor[0][:, ~content], 114 / 255, rtol=1e-6)


def test_letterbox_of_the_test_frame_matches_the_constants_used_below() -> None:
    _, transform = letterbox(np.zeros((FRAME_HEIGHT, FRAME_WIDTH, 3), np.uint8), SIZE)
    assert transform == TRANSFORM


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
DOOR_ON_CRANE = anchor(22, 32, 20, 10, (0.2, 0.85), [(12, 32, 0.9), (32, 32, 0.7), (5, 5, 0.6)])
FAINT_CRANE = anchor(50, 50, 10, 10, (0.2, 0.1), [(50, 50, 0.9)] * 3)

# Boxes in input px: crane (12, 20, 28, 40); duplicate (13, 21, 29, 41), IoU 0.80 with it;
# door (12, 27, 32, 37), IoU 160 / 360 = 0.44 with the crane: under a 0.3 threshold it survives
# only because NMS is per class.
EXPECTED_CRANE_BOX = (*image_px(12, 20), *image_px(28, 40))  # (18.75, 21.875, 43.75, 53.125)
EXPECTED_CRANE_KEYPOINTS = [(*image_px(20, 25), 0.95), (*image_px(14, 38), 0.8)]
EXPECTED_CRANE_KEYPOINTS.append((*image_px(26, 38), 0.2))
EXPECTED_DOOR_BOX = (*image_px(12, 27), *image_px(32, 37))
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
        (12, 27, 32, 37), 0.85, DOOR, [(12, 32, 0.9), (32, 32, 0.7), (5, 5, 0.6)]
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
    size: int | str = SIZE,
    input_name: str = "images",
) -> Path:
    """A tiny graph: output0 = table + 0 * mean(images), so it depends on its input."""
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
        [helper.make_tensor_value_info(input_name, TensorProto.FLOAT, [batch, 3, size, size])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [batch, *table.shape[1:]])],
        initializers,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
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
    assert isinstance(estimator.config.layout, UltralyticsNmsPoseLayout)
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
    path = save_model(tmp_path / "dynamic.onnx", SCENE, size="size")
    with pytest.raises(PoseModelError, match=r"dynamic spatial axes.*set input_size"):
        OnnxPoseEstimator(config(path))
    assert_scene(OnnxPoseEstimator(config(path, input_size=SIZE, **iou_03())).detect(frame()))


def test_estimator_refuses_an_input_size_that_contradicts_the_model(tmp_path: Path) -> None:
    path = save_model(tmp_path / "pose.onnx", SCENE)
    with pytest.raises(PoseModelError, match="fixed at 64, config asks for input_size 96"):
        OnnxPoseEstimator(config(path, input_size=96))


def test_config_refuses_keypoints_the_model_does_not_have(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="reads keypoint 3"):
        config(tmp_path / "pose.onnx", class_keypoints={CRANE: (0, 1, 3)})
    with pytest.raises(ValueError, match="extra"):
        config(tmp_path / "pose.onnx", thresold=0.5)
