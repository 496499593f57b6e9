"""The activity classifier: network, loss, augmentation, scoring, export (training.activity_*)."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
import torch

from training.activity_data import LABELS, ClipRecord, ClipSet
from training.activity_eval import evaluate_onnx
from training.activity_model import (
    ActivityNet,
    ActivityNetConfig,
    heatmap_at,
    ssim,
    ssim_loss,
)
from training.activity_train import (
    ActivityTrainConfig,
    activity_loss,
    augment_clip,
    clip_tensor,
    evaluate,
    export_activity_onnx,
    reverse_clip,
    score,
    train_activity,
)
from workers.activity import ActivityModelError, OnnxActivityClassifier
from workers.clip_symmetries import DEFAULT_SYMMETRIES
from workers.clips import CLIP_FRAMES, CLIP_SIZE, STORED_SIZE


def test_every_variant_maps_a_clip_batch_to_three_logits() -> None:
    clips = torch.rand(2, 3, CLIP_FRAMES, CLIP_SIZE, CLIP_SIZE)
    for variant in ("plain", "nst", "kpga"):
        with torch.no_grad():
            out = ActivityNet(ActivityNetConfig(variant=variant)).eval()(clips)
        assert out.logits.shape == (2, 3)
        if variant == "plain":
            assert out.spatial is None
            assert out.temporal is None
        else:
            side = CLIP_SIZE // 4
            assert out.spatial is not None
            assert out.spatial.shape == (2, CLIP_FRAMES, side, side)
            assert out.temporal is not None
            assert out.temporal.shape == (2, CLIP_FRAMES)
            assert float(out.spatial.min()) >= 0.0
            assert float(out.spatial.max()) <= 1.0


def test_an_unknown_variant_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="unknown variant 'lstm'"):
        ActivityNet(ActivityNetConfig(variant="lstm"))  # type: ignore[arg-type]


def test_ssim_is_1_for_identical_maps_and_lower_for_different_ones() -> None:
    a = torch.rand(4, 16, 16)
    assert float(ssim(a, a)) == pytest.approx(1.0, abs=1e-5)
    assert float(ssim(a, torch.rand(4, 16, 16))) < 0.5
    assert float(ssim_loss(a[None], a[None])) == pytest.approx(0.0, abs=1e-5)


def test_the_keypoint_heat_map_is_pooled_to_the_attention_size_with_peak_1() -> None:
    heat = torch.zeros(1, CLIP_FRAMES, CLIP_SIZE, CLIP_SIZE)
    heat[0, :, 30:34, 10:14] = 0.5
    pooled = heatmap_at(heat, CLIP_FRAMES, 16)
    assert pooled.shape == (1, CLIP_FRAMES, 16, 16)
    assert float(pooled[0, 0, 7, 2]) == pytest.approx(1.0)  # the 4 x 4 patch is one cell
    assert float(pooled[0, 0, 0, 0]) == 0.0


def test_only_kpga_adds_the_ssim_term_weighted_by_lambda() -> None:
    clips = torch.rand(2, 3, CLIP_FRAMES, CLIP_SIZE, CLIP_SIZE)
    labels = torch.tensor([0, 2])
    heat = torch.rand(2, CLIP_FRAMES, CLIP_SIZE, CLIP_SIZE)
    torch.manual_seed(0)
    net = ActivityNet(ActivityNetConfig(variant="kpga")).eval()
    with torch.no_grad():
        parts = activity_loss(net, clips, labels, heat, ssim_weight=5.0)
        nst = activity_loss(
            ActivityNet(ActivityNetConfig(variant="nst")).eval(), clips, labels, heat, 5.0
        )
    expected = parts["cross_entropy"] + 5.0 * parts["ssim"]
    assert float(parts["total"]) == pytest.approx(float(expected), rel=1e-5)
    assert "ssim" not in nst
    assert float(nst["total"]) == float(nst["cross_entropy"])


def stored_clip(value: int = 100) -> tuple[np.ndarray, np.ndarray]:
    crops = np.full((CLIP_FRAMES, STORED_SIZE, STORED_SIZE, 3), value, dtype=np.uint8)
    keypoints = np.zeros((CLIP_FRAMES, 3, 3), dtype=np.float32)
    keypoints[:, 0] = (40.0, 30.0, 2)  # gripper centre
    keypoints[:, 1] = (30.0, 50.0, 2)  # left arm tip
    keypoints[:, 2] = (50.0, 50.0, 2)  # right arm tip
    return crops, keypoints


def test_augmentation_moves_the_keypoints_with_the_pixels() -> None:
    crops, keypoints = stored_clip(0)
    crops[:, 29:32, 39:42] = 255  # a bright dot on the gripper centre
    for seed in range(6):
        clip, points = augment_clip(crops, keypoints, random.Random(seed))
        assert clip.shape == (CLIP_FRAMES, CLIP_SIZE, CLIP_SIZE, 3)
        x, y = points[0, 0, :2]
        brightest = np.unravel_index(np.argmax(clip[0, :, :, 0]), clip.shape[1:3])
        assert abs(brightest[1] + 0.5 - x) <= 2.5
        assert abs(brightest[0] + 0.5 - y) <= 2.5
        left, right = points[0, 1, 0], points[0, 2, 0]
        assert left < right  # a flip also swaps which tip is left


def records(labels: list[str], crane: str = "crane-1") -> tuple[ClipRecord, ...]:
    return tuple(
        ClipRecord("run", crane, f"c{k % 3}", label, f"T{k // 3}", f"E{k // 3}", None, 16, ())
        for k, label in enumerate(labels)
    )


def test_scores_count_views_and_fused_intervals_per_class() -> None:
    # two intervals seen by three views each: one grasp (two views right), one none (all wrong)
    labels = ["grasp"] * 3 + ["none"] * 3
    probabilities = np.array(
        [
            [0.9, 0.05, 0.05],
            [0.2, 0.1, 0.7],
            [0.6, 0.2, 0.2],
            [0.1, 0.8, 0.1],
            [0.1, 0.8, 0.1],
            [0.5, 0.2, 0.3],
        ]
    )
    evaluation = score(probabilities, records(labels))
    assert evaluation.views.overall == pytest.approx(2 / 6)
    assert evaluation.views.of("grasp") == pytest.approx(2 / 3)
    assert evaluation.intervals.overall == pytest.approx(0.5)
    assert evaluation.intervals.of("grasp") == 1.0
    assert evaluation.intervals.of("none") == 0.0
    assert evaluation.intervals.of("release") is None


def learnable_clips(count: int) -> ClipSet:
    """Clips whose class is their brightness: dark grasp, mid release, bright none."""
    crops, keypoints, labels = [], [], []
    for k in range(count):
        label = k % 3
        clip, points = stored_clip(40 + 80 * label)
        crops.append(clip)
        keypoints.append(points)
        labels.append(label)
    names = [LABELS[label] for label in labels]
    recs = tuple(
        ClipRecord("run", "crane-1", "c1", name, f"T{k}", f"E{k}", None, 16, ())
        for k, name in enumerate(names)
    )
    return ClipSet(np.stack(crops), np.stack(keypoints), np.array(labels), recs)


def test_a_short_training_learns_an_easy_task_and_the_onnx_file_agrees(tmp_path: Path) -> None:
    clips = learnable_clips(24)
    small = ActivityNetConfig(variant="kpga", widths=(8, 8, 16, 16), stem=8)
    # brightness has no direction in time: played backwards it would swap two labels
    config = ActivityTrainConfig(
        variant="kpga", epochs=12, batch=6, warmup_steps=2, reverse_time=0.0
    )
    net = train_activity(clips, config, net_config=small, log=lambda _: None)
    assert evaluate(net, clips).views.overall == 1.0
    model = tmp_path / "activity.onnx"
    export_activity_onnx(net, model)
    assert evaluate_onnx(model, clips).views.overall == 1.0
    classifier = OnnxActivityClassifier(model, symmetries=())
    with torch.no_grad():
        reference = torch.softmax(net(clip_tensor([clips.crops[0][:, 8:72, 8:72]])).logits, 1)
    ours, attention = classifier.probabilities([clips.crops[0][:, 8:72, 8:72]])
    np.testing.assert_allclose(ours, reference.numpy(), atol=1e-4)
    assert attention.shape == (1, CLIP_FRAMES, CLIP_SIZE // 4, CLIP_SIZE // 4)


def test_a_clip_of_the_wrong_shape_and_a_file_without_metadata_are_named(tmp_path: Path) -> None:
    net = ActivityNet(ActivityNetConfig(variant="plain", widths=(8, 8, 8, 8), stem=8)).eval()
    model = tmp_path / "activity.onnx"
    export_activity_onnx(net, model)
    classifier = OnnxActivityClassifier(model)
    with pytest.raises(ValueError, match=r"view 0: clip of shape \(8, 64, 64, 3\)"):
        classifier.probabilities([np.zeros((8, 64, 64, 3), dtype=np.uint8)])
    with pytest.raises(ActivityModelError, match="no such activity model"):
        OnnxActivityClassifier(tmp_path / "missing.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ActivityModelError, match=r"junk\.onnx: not a usable ONNX model"):
        OnnxActivityClassifier(junk)


def test_the_symmetries_average_a_clip_with_its_mirror_image_and_its_playback(
    tmp_path: Path,
) -> None:
    torch.manual_seed(3)
    net = ActivityNet(ActivityNetConfig(variant="plain", widths=(8, 8, 8, 8), stem=8)).eval()
    model = tmp_path / "activity.onnx"
    export_activity_onnx(net, model)
    rng = np.random.default_rng(5)
    clip = rng.integers(0, 256, (CLIP_FRAMES, CLIP_SIZE, CLIP_SIZE, 3), dtype=np.uint8)
    plain = OnnxActivityClassifier(model, symmetries=())
    (p,), (m,), (r,) = (
        plain.probabilities([c])[0] for c in (clip, clip[:, :, ::-1].copy(), clip[::-1].copy())
    )
    grasp, release, none = 0, 1, 2
    backwards = r[[release, grasp, none]]  # a grasp played backwards is a release
    mirrored = OnnxActivityClassifier(model, symmetries=["mirror"])
    np.testing.assert_allclose(mirrored.probabilities([clip])[0][0], (p + m) / 2, atol=1e-6)
    reversed_ = OnnxActivityClassifier(model, symmetries=["reverse"])
    (q,) = reversed_.probabilities([clip])[0]
    np.testing.assert_allclose(q, (p + backwards) / 2, atol=1e-6)
    both = OnnxActivityClassifier(model, symmetries=["reverse", "mirror"])
    assert both.symmetries == ("mirror", "reverse")
    # unless told, the classifier turns clips as the pipeline's default says
    assert OnnxActivityClassifier(model).symmetries == DEFAULT_SYMMETRIES
    assert both.probabilities([clip])[0][0].sum() == pytest.approx(1.0)
    # a clip that looks the same played backwards is as much a grasp as a release
    palindrome = np.concatenate([clip[: CLIP_FRAMES // 2], clip[: CLIP_FRAMES // 2][::-1]])
    (q,) = reversed_.probabilities([palindrome])[0]
    assert q[grasp] == pytest.approx(q[release], abs=1e-6)
    # the attention drawn over the crops is that of the clip as given
    np.testing.assert_array_equal(both.probabilities([clip])[1], plain.probabilities([clip])[1])
    with pytest.raises(ValueError, match=r"unknown symmetry \['upside-down'\]"):
        OnnxActivityClassifier(model, symmetries=["upside-down"])


def test_a_clip_played_backwards_shows_the_opposite_handling() -> None:
    crops, keypoints = stored_clip(0)
    for t in range(CLIP_FRAMES):
        crops[t] = t  # each frame its own brightness
    keypoints[:, 0, 0] = np.arange(CLIP_FRAMES)
    grasp, release, none = (LABELS.index(name) for name in ("grasp", "release", "none"))
    clip, points, label = reverse_clip(crops, keypoints.astype(np.float64), grasp)
    assert label == release
    assert [int(frame[0, 0, 0]) for frame in clip] == list(range(CLIP_FRAMES - 1, -1, -1))
    assert points[0, 0, 0] == CLIP_FRAMES - 1  # the keypoints go with their frames
    assert reverse_clip(crops, keypoints.astype(np.float64), release)[2] == grasp
    assert reverse_clip(crops, keypoints.astype(np.float64), none)[2] == none
