"""The realism knobs: reproducible from the seed, measurable in the image, and faults recorded."""

from __future__ import annotations

import hashlib
from dataclasses import replace
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest

from backend.domain.site import parse_site
from sim.effects import CameraEffects, Realism, frame_rng
from sim.examples import START, moving_snapshots, typical_snapshot
from sim.layout import default_cameras
from sim.render import Renderer

SITE_FILE = Path(__file__).resolve().parents[3] / "backend" / "sites" / "paper-shop.yaml"
SITE = parse_site(SITE_FILE.read_text(), str(SITE_FILE))


def grey(level: int) -> np.ndarray:
    return np.full((480, 640, 3), level, np.uint8)


def frame_hashes(seed: int, count: int = 4) -> list[str]:
    renderer = Renderer(SITE, default_cameras(), Realism(), seed=seed)
    hashes = []
    for snapshot in moving_snapshots(count):
        for frame in renderer.render(snapshot).values():
            hashes.append(hashlib.sha256(frame.image.tobytes()).hexdigest())
    return hashes


def test_the_same_seed_gives_identical_frames_and_another_seed_different_ones() -> None:
    first = frame_hashes(seed=11)
    assert first == frame_hashes(seed=11)
    other = frame_hashes(seed=12)
    assert all(a != b for a, b in zip(first, other, strict=True))


def test_a_frame_depends_on_its_instant_not_on_what_was_rendered_before() -> None:
    late = typical_snapshot(START + timedelta(seconds=30), 0.25)
    straight = Renderer(SITE, default_cameras(), Realism(), seed=4, start=START)
    after_others = Renderer(SITE, default_cameras(), Realism(), seed=4, start=START)
    for snapshot in moving_snapshots(3):
        after_others.render(snapshot)
    a, b = straight.render(late), after_others.render(late)
    assert all(np.array_equal(a[c].image, b[c].image) for c in a)


def test_clean_realism_leaves_the_image_alone() -> None:
    effects = CameraEffects(Realism.clean(), 640, 480, seed=1, camera_index=0)
    image = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    rng = frame_rng(1, 0, 0.0)
    out = effects.apply(image, 0.0, rng, effects.vibration(rng))
    assert np.array_equal(out, image)
    assert out is not image


@pytest.mark.parametrize("level", [20, 120, 220])
def test_sensor_noise_has_read_and_shot_components(level: int) -> None:
    realism = replace(Realism.clean(), sensor_noise_sigma=3.0, shot_noise=0.1)
    effects = CameraEffects(realism, 640, 480, seed=1, camera_index=0)
    rng = frame_rng(1, 0, 0.0)
    out = effects.apply(grey(level), 0.0, rng, (0.0, 0.0))
    measured = (out.astype(float) - level).std()
    assert measured == pytest.approx(np.sqrt(3.0**2 + 0.1 * level), rel=0.1)


def test_lighting_drifts_slowly_and_flickers_a_little() -> None:
    realism = replace(Realism.clean(), drift=0.1, drift_period_s=1000.0, flicker=0.01)
    effects = CameraEffects(realism, 640, 480, seed=2, camera_index=0)
    means = []
    for t in np.arange(0.0, 1000.0, 50.0):
        rng = frame_rng(2, 0, float(t))
        means.append(effects.apply(grey(128), float(t), rng, (0.0, 0.0)).mean())
    assert max(means) - min(means) > 0.15 * 128  # the drift's swing over a period
    assert max(means) < 128 * 1.14
    assert min(means) > 128 * 0.86
    neighbours = [
        effects.apply(grey(128), t, frame_rng(2, 0, t), (0.0, 0.0)).mean() for t in (0.0, 1.0)
    ]
    assert abs(neighbours[0] - neighbours[1]) < 0.05 * 128  # a second later: only flicker


def test_smoke_is_densest_near_the_hot_spots_and_moves() -> None:
    realism = replace(Realism.clean(), smoke_density=0.6)
    effects = CameraEffects(realism, 640, 480, seed=3, camera_index=0, hot_spots_px=[(100, 400)])
    dark = np.zeros((480, 640, 3), np.uint8)
    veiled = [effects.apply(dark, t, frame_rng(3, 0, t), (0.0, 0.0)) for t in (0.0, 60.0)]
    near, far = veiled[0][300:480, 0:200].mean(), veiled[0][0:180, 440:640].mean()
    assert near > far
    assert veiled[0].max() > 20
    assert not np.array_equal(veiled[0], veiled[1])


def test_glare_spreads_light_around_hot_metal() -> None:
    realism = replace(Realism.clean(), glare=1.0)
    effects = CameraEffects(realism, 640, 480, seed=4, camera_index=0)
    image = grey(30)
    image[230:250, 310:330] = (200, 240, 255)  # a white-hot billet
    out = effects.apply(image, 0.0, frame_rng(4, 0, 0.0), (0.0, 0.0))
    assert out[240, 300].mean() > image[240, 300].mean() + 5  # halo next to it
    assert np.array_equal(out[0:100, 0:100], image[0:100, 0:100])  # nothing far away


def test_jpeg_compression_changes_pixels_a_little() -> None:
    realism = replace(Realism.clean(), jpeg_quality=30)
    effects = CameraEffects(realism, 640, 480, seed=5, camera_index=0)
    image = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    out = effects.apply(image, 0.0, frame_rng(5, 0, 0.0), (0.0, 0.0))
    error = np.abs(out.astype(int) - image).mean()
    assert 1 < error < 60


def test_vibration_is_small_and_random() -> None:
    effects = CameraEffects(replace(Realism.clean(), vibration_px=0.5), 640, 480, 6, 0)
    shifts = np.array([effects.vibration(frame_rng(6, 0, float(t))) for t in range(200)])
    assert np.abs(shifts).max() <= 1.5
    assert shifts.std(axis=0) == pytest.approx([0.5, 0.5], rel=0.25)


@pytest.mark.parametrize(
    ("elapsed_s", "status"),
    [(0.0, "ok"), (10.0, "dropped"), (19.9, "dropped"), (20.0, "frozen"), (25.0, "dropped"),
     (31.0, "frozen"), (40.0, "ok")],
)  # fmt: skip
def test_fault_windows_say_what_the_camera_sends(elapsed_s: float, status: str) -> None:
    realism = Realism(dropouts=[(10.0, 20.0), (24.0, 26.0)], frozen=[(20.0, 40.0)])
    assert realism.status(elapsed_s) == status


def test_hanging_chains_change_the_view_with_occlusion() -> None:
    snapshot = typical_snapshot()
    camera = default_cameras()[:1]
    bare = Renderer(SITE, camera, Realism.clean()).render(snapshot)["c1"].image
    chains = replace(Realism.clean(), occlusion=1.0)
    hung = Renderer(SITE, camera, chains).render(snapshot)["c1"].image
    changed = np.abs(hung.astype(int) - bare).sum(axis=2) > 30
    assert 0.005 < changed.mean() < 0.3
