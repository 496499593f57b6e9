"""Floor localization: each crane's 3-D position on the floorplan, per time step (paper 3.2.1).

Two floor models, both calibrated from the same survey (``backend.domain.calibration``) and
selected by the site's ``localization`` field (``floor_model``):

- ``HomographyModel``, the paper's: equation 2 puts the representative point p seen by camera c
  at height z on the floor at ``q_c(z) = H_c (p + z zhat_c)``; equation 3 takes the height that
  makes the views agree best, ``z = argmin_z min_(x,y) sum_c ||q_c(z) - (x, y)||^2`` (the inner
  minimum is the mean of the q_c, so this is the spread of the q_c about their mean), over
  [0, site height], and (x, y) = the mean of the q_c at that z. Each q_c(z) is a ratio of
  linear functions of z, so the objective is minimised on a grid and polished by Gauss-Newton
  (``solve_equation3``).
- ``ProjectiveModel``: each camera's full 3x4 matrix P, linear triangulation (DLT by SVD,
  Hartley and Zisserman 12.2) polished by Gauss-Newton on the pixel error
  (``triangulate``). A point at known height projected through known cameras is recovered
  exactly by both triangulation and, at z = 0, by the paper's model; at height the paper's
  constant zhat is biased (``backend.domain.calibration``'s docstring has the figures).

For every model a fix carries ``residual_mm``: the RMS over the views of the distance between
each view's own (x, y) at the fix's height (eq. 2 for the paper's model, P inverted at that z
for the projective one) and the fix's (x, y): how far the cameras disagree, in mm.

``CraneLocalizer`` turns per-camera tracks (``workers.tracking``) into ``CranePosition`` facts,
one per crane and time step, associating tracks with the site's fixed set of cranes (see its
docstring: identities come from the cranes' order along their rails, never from a track id).
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import datetime
from typing import Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.domain.events import CranePosition
from backend.domain.site import Camera, Site
from workers.detections import CRANE
from workers.tracking import Track

FloatArray = NDArray[np.float64]
Role = Literal["longitudinal", "transverse"]
Quality = Literal["multi_view", "single_view", "predicted"]

HEIGHT_GRID_STEP_MM = 250.0
"""Equation 3 is first minimised on this grid of heights, then polished."""


class LocalizationError(ValueError):
    """A site or an input that cannot be localized with (the message names the camera)."""


@dataclass(frozen=True)
class View:
    """One camera's sighting of one object at one instant: its representative point, px.

    A crane's view may also carry its hinge: the tongs' hinge (the gripper centre keypoint)
    hangs ``hinge_above_mm`` (the site's ``tong_length_mm``) straight above the representative
    point, so it is a second sighting of the same vertical line. The projective model's fits of
    two or more views use it as one more ray, and one view's floor point at a held height is
    the mean of where the tips and the hinge put it (the hinge is detected more precisely than
    the arm tips, which are thin and often half hidden; on the twin's held-out days this took
    the median multi-view error from about 250 to 130 mm). The residual stays the
    representative points' disagreement. The paper's model ignores the hinge: its constant
    zhat is biased at height, and the hinge is a tong length higher still.
    """

    camera_id: str
    pixel: tuple[float, float]
    hinge: tuple[float, float] | None = None
    hinge_above_mm: float = 0.0


@dataclass(frozen=True)
class FloorFix:
    """Where a set of views puts the object (mm, floorplan frame), and how well they agree."""

    x_mm: float
    y_mm: float
    z_mm: float
    residual_mm: float
    """RMS over the views of ||view's own (x, y) at z_mm - (x_mm, y_mm)|| (module docstring)."""
    cameras: tuple[str, ...]
    reprojection_px: float | None = None
    """RMS pixel error of the 3-D point in the views (projective model only)."""


# --- the paper's model: equations 2 and 3 ----------------------------------------------------


def equation2(
    homography: ArrayLike, zhat: ArrayLike, pixel: ArrayLike, z_mm: ArrayLike
) -> FloatArray:
    """Eq. 2, ``q(z) = H (p + z zhat)``: (x, y) mm on the floor for one pixel at each z.

    ``pixel`` (2,), ``z_mm`` scalar or (M,) -> (M, 2) (or (1, 2) for a scalar z).
    """
    h = np.asarray(homography, dtype=np.float64)
    p = np.asarray(pixel, dtype=np.float64)
    d = np.asarray(zhat, dtype=np.float64)
    z = np.atleast_1d(np.asarray(z_mm, dtype=np.float64))
    points = np.column_stack([p[0] + z * d[0], p[1] + z * d[1], np.ones_like(z)])
    mapped = points @ h.T
    result: FloatArray = mapped[:, :2] / mapped[:, 2:]
    return result


def _equation2_coefficients(
    homographies: FloatArray, zhats: FloatArray, pixels: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Per view, q(z) = (a + z b) / (c + z d): a, b (n, 2) and c, d (n,)."""
    base = np.column_stack([pixels, np.ones(len(pixels))])  # (n, 3)
    shift = np.column_stack([zhats, np.zeros(len(zhats))])
    num_a = np.einsum("nij,nj->ni", homographies, base)
    num_b = np.einsum("nij,nj->ni", homographies, shift)
    return num_a[:, :2], num_b[:, :2], num_a[:, 2], num_b[:, 2]


def solve_equation3(
    homographies: ArrayLike,
    zhats: ArrayLike,
    pixels: ArrayLike,
    z_range_mm: tuple[float, float],
    *,
    grid_step_mm: float = HEIGHT_GRID_STEP_MM,
    iterations: int = 8,
) -> tuple[float, FloatArray, FloatArray]:
    """Eq. 3 for n >= 2 views: (z, (x, y) = mean of q_c(z), (n, 2) the q_c(z)).

    ``homographies`` (n, 3, 3), ``zhats`` (n, 2), ``pixels`` (n, 2). z is the minimiser over
    ``z_range_mm`` (inclusive) of ``f(z) = sum_c ||q_c(z) - mean_c q_c(z)||^2``: the best point
    of a grid, then Gauss-Newton steps kept inside the range (each q_c is smooth in z and close
    to linear, so a few steps reach the minimum to well under a millimetre).
    """
    hs = np.asarray(homographies, dtype=np.float64).reshape(-1, 3, 3)
    ds = np.asarray(zhats, dtype=np.float64).reshape(-1, 2)
    ps = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if not len(hs) == len(ds) == len(ps) or len(ps) < 2:
        raise LocalizationError("equation 3 needs the same number (two or more) of H, zhat, p")
    low, high = z_range_mm
    a, b, c, d = _equation2_coefficients(hs, ds, ps)
    grid = np.linspace(low, high, max(2, int(np.ceil((high - low) / grid_step_mm)) + 1))
    numerator = a[:, None, :] + grid[None, :, None] * b[:, None, :]
    q = numerator / (c[:, None] + grid[None, :] * d[:, None])[:, :, None]  # (n, M, 2)
    spread = ((q - q.mean(axis=0)) ** 2).sum(axis=(0, 2))
    z = float(grid[int(np.argmin(spread))])
    for _ in range(iterations):
        denominator = c + z * d
        qz = (a + z * b) / denominator[:, None]
        dq = (b * c[:, None] - a * d[:, None]) / (denominator**2)[:, None]
        r = qz - qz.mean(axis=0)
        j = dq - dq.mean(axis=0)
        curvature = float((j * j).sum())
        if curvature <= 0:
            break
        step = -float((r * j).sum()) / curvature
        z_next = min(max(z + step, low), high)
        if abs(z_next - z) < 1e-6:
            z = z_next
            break
        z = z_next
    qz = (a + z * b) / (c + z * d)[:, None]
    return z, qz.mean(axis=0), qz


# --- the projective model: linear triangulation ---------------------------------------------


def triangulate(
    projections: ArrayLike, pixels: ArrayLike, *, iterations: int = 5
) -> tuple[FloatArray, FloatArray]:
    """The 3-D point (3,) mm seen at ``pixels`` (n, 2) through ``projections`` (n, 3, 4).

    Linear triangulation: each view gives ``u P3 - P1`` and ``v P3 - P2`` (rows scaled to unit
    norm), the point is the right singular vector of the smallest singular value; then
    Gauss-Newton on the pixel error (the maximum-likelihood point for equal pixel noise).
    Returns (point, (n,) pixel error per view). Exact for noise-free pixels.
    """
    ps = np.asarray(projections, dtype=np.float64).reshape(-1, 3, 4)
    uv = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if len(ps) != len(uv) or len(uv) < 2:
        raise LocalizationError("triangulation needs the same number (two or more) of P, pixels")
    rows = np.concatenate(
        [uv[:, :1] * ps[:, 2] - ps[:, 0], uv[:, 1:] * ps[:, 2] - ps[:, 1]], axis=0
    )
    rows /= np.linalg.norm(rows, axis=1, keepdims=True)
    _, _, vt = np.linalg.svd(rows)
    homogeneous = vt[-1]
    if abs(homogeneous[3]) < 1e-15:
        raise LocalizationError("the views' rays are parallel: no point to triangulate")
    point = homogeneous[:3] / homogeneous[3]
    for _ in range(iterations):
        projected = ps[:, :, :3] @ point + ps[:, :, 3]  # (n, 3)
        w = projected[:, 2:]
        residual = (projected[:, :2] / w - uv).ravel()
        jac = (ps[:, :2, :3] * w[:, :, None] - projected[:, :2, None] * ps[:, 2:3, :3]) / (
            w[:, :, None] ** 2
        )
        jac = jac.reshape(-1, 3)
        try:
            step = np.linalg.solve(jac.T @ jac, -jac.T @ residual)
        except np.linalg.LinAlgError:
            break
        point = point + step
        if float(np.linalg.norm(step)) < 1e-6:
            break
    projected = ps[:, :, :3] @ point + ps[:, :, 3]
    errors = np.linalg.norm(projected[:, :2] / projected[:, 2:] - uv, axis=1)
    return point, errors


def floor_at_height_projective(projection: ArrayLike, pixel: ArrayLike, z_mm: float) -> FloatArray:
    """(x, y) mm of the point at height ``z_mm`` seen at ``pixel`` through P (exact)."""
    p = np.asarray(projection, dtype=np.float64)
    plane = np.column_stack([p[:, 0], p[:, 1], p[:, 2] * z_mm + p[:, 3]])
    u, v = np.asarray(pixel, dtype=np.float64)
    mapped = np.linalg.solve(plane, np.array([u, v, 1.0]))
    result: FloatArray = mapped[:2] / mapped[2]
    return result


# --- the models behind one interface --------------------------------------------------------


class FloorModel(Protocol):
    """A calibrated way from pixels of several cameras to the floorplan (module docstring)."""

    name: str
    exact_at_height: bool
    """Whether ``floor_at_height`` inverts the camera exactly at any height."""

    def locate(self, views: Sequence[View], z_range_mm: tuple[float, float]) -> FloorFix:
        """The 3-D position two or more views agree on, height kept inside ``z_range_mm``."""
        ...

    def floor_at_height(self, view: View, z_mm: float) -> tuple[float, float]:
        """Where one view puts the object if it is at height ``z_mm`` (no height estimated)."""
        ...


class HomographyModel:
    """The paper's model: eq. 2 per view, eq. 3 for the height, the mean of the q_c for xy."""

    name = "homography"
    exact_at_height = False

    def __init__(self, cameras: Sequence[Camera]) -> None:
        self._h = {c.id: c.homography_matrix for c in cameras}
        self._zhat = {c.id: np.asarray(c.vertical_displacement, dtype=np.float64) for c in cameras}

    def locate(self, views: Sequence[View], z_range_mm: tuple[float, float]) -> FloorFix:
        ids = [v.camera_id for v in views]
        # no hinges (View): eq. 2's constant zhat is biased at height (module docstring)
        z, xy, q = solve_equation3(
            np.array([self._h[i] for i in ids]),
            np.array([self._zhat[i] for i in ids]),
            np.array([v.pixel for v in views]),
            z_range_mm,
        )
        residual = float(np.sqrt(np.mean(np.sum((q - xy) ** 2, axis=1))))
        return FloorFix(float(xy[0]), float(xy[1]), z, residual, tuple(ids))

    def floor_at_height(self, view: View, z_mm: float) -> tuple[float, float]:
        x, y = equation2(self._h[view.camera_id], self._zhat[view.camera_id], view.pixel, z_mm)[0]
        return float(x), float(y)


class ProjectiveModel:
    """Each camera's 3x4 P: linear triangulation, exact inversion at a known height."""

    name = "projective"
    exact_at_height = True

    def __init__(self, cameras: Sequence[Camera]) -> None:
        missing = [c.id for c in cameras if c.projection is None]
        if missing:
            raise LocalizationError(
                f"the projective model needs every camera's 3x4 projection; "
                f"camera {', '.join(missing)} has none (calibrate with points of known height)"
            )
        self._p = {c.id: np.asarray(c.projection, dtype=np.float64) for c in cameras}

    def locate(self, views: Sequence[View], z_range_mm: tuple[float, float]) -> FloorFix:
        ids = [v.camera_id for v in views]
        pixels = [v.pixel for v in views]
        projections = [self._p[i] for i in ids]
        sighted = list(pixels)
        for view in views:
            if view.hinge is not None:
                # the hinge is the point (x, y, z + L): P's last column gains L times its third
                raised = self._p[view.camera_id].copy()
                raised[:, 3] += view.hinge_above_mm * raised[:, 2]
                projections.append(raised)
                sighted.append(view.hinge)
        point, errors = triangulate(np.array(projections), np.array(sighted))
        low, high = z_range_mm
        z = float(point[2])
        held = min(max(z, low), high)
        per_view = np.array(
            [
                floor_at_height_projective(self._p[i], p, held)
                for i, p in zip(ids, pixels, strict=True)
            ]
        )
        if low <= z <= high:
            xy = point[:2]
        else:  # physically impossible height: hold it at the limit, xy from the views there
            z = min(max(z, low), high)
            xy = per_view.mean(axis=0)
        residual = float(np.sqrt(np.mean(np.sum((per_view - xy) ** 2, axis=1))))
        return FloorFix(
            float(xy[0]),
            float(xy[1]),
            z,
            residual,
            tuple(ids),
            reprojection_px=float(np.sqrt(np.mean(errors**2))),
        )

    def floor_at_height(self, view: View, z_mm: float) -> tuple[float, float]:
        projection = self._p[view.camera_id]
        x, y = floor_at_height_projective(projection, view.pixel, z_mm)
        if view.hinge is not None:
            hx, hy = floor_at_height_projective(projection, view.hinge, z_mm + view.hinge_above_mm)
            x, y = (x + hx) / 2, (y + hy) / 2
        return float(x), float(y)


def floor_model(
    site: Site, kind: Literal["homography", "projective"] | None = None
) -> HomographyModel | ProjectiveModel:
    """The site's floor model (``Site.floor_model_name``), or the one named by ``kind``."""
    chosen = site.floor_model_name if kind is None else kind
    if chosen == "projective":
        return ProjectiveModel(site.cameras)
    return HomographyModel(site.cameras)


# --- association of tracks to the site's cranes, and telemetry ------------------------------


@dataclass(frozen=True)
class AssociationSettings:
    """How tracks are matched to cranes (``CraneLocalizer``). Distances in mm, times in s."""

    max_speed_mm_s: float = 1500.0
    """The fastest a crane's representative point moves over the floor (bridge and trolley)."""
    gate_slack_mm: float = 3000.0
    """Added to max_speed x elapsed time: what localization noise may add to a step."""
    max_residual_mm: float = 2500.0
    """Views disagreeing more than this (at their best-fitting height) cannot be one crane."""
    consistent_residual_mm: float = 1200.0
    """Below this a crane's kept track bindings are accepted without a new search."""
    single_view_cost_mm: float = 1000.0
    """What a crane seen by views of one role costs (its disagreement is unknown)."""
    unassigned_cost_mm: float = 3000.0
    """What leaving a crane track unexplained costs (a false detection, or another object),
    times its detection's score: the pose model's false cranes are mostly weak ones, so a weak
    track that only fits a crane by a long jump is left out rather than believed."""
    rebinding_cost_mm: float = 500.0
    """What moving a track off what it was bound to costs, a crane or none (identities are
    sticky: a far ghost the pose model sees where a crane parks, once judged no crane while
    that crane was fixed elsewhere, is not taken for it the moment the crane goes out of sight)."""
    motion_cost_mm: float = 1000.0
    """What a crane's move since its last reported position costs per unit of ``moved / (noise
    of that position + typical_speed_mm_s * elapsed)``: a jump costs much right after a good
    sighting, little after a long absence or from a one-view guess."""
    motion_noise_mm: float = 500.0
    """How far a multi-view position may be off, for the motion cost."""
    pixel_noise_px: float | None = 3.0
    """A keypoint's typical error: with it, a one-view position's noise is worked out from its
    view's geometry (``CraneLocalizer._spreads``); None: the fixed noises below. (At 2 px a far
    view was too sure of itself for a near view of the same crane to outweigh it, and demo-1001
    swapped identities: ``forgetrace sim localize`` prints its identity errors.)"""
    travel_height_noise_mm: float = 1000.0
    """How far the gripper may be from the site's travel height while the crane works."""
    held_height_noise_mm: float = 3000.0
    """How far a one-view position at the last multi-view height (or the site's travel height
    for the crane) may be off."""
    assumed_height_noise_mm: float | None = None
    """How far a one-view position at ``initial_height_mm`` (no fix yet) may be off; None: the
    floorplan's length (a ray at an assumed height can end anywhere along the yard)."""
    across_sight_noise_mm: float | None = 500.0
    """How far a one-view position may be off across its view's line of sight, at least; None:
    a one-view position is as uncertain across its line of sight as along it. A view places a
    crane along its line of sight only as well as it knows its height, but across it within
    its pixel noise: the far camera c2 of the twin's paper shop, looking down the rails from
    62 m, puts a crane anywhere along metres of x and within half a metre in y. With one noise
    for both, a jump across the line of sight cost as little as one along it: on the twin's
    paper-1003 day, the pose model's ghost of crane-2 where it parks (an empty spot, 7 m across
    c2's line of sight from where c2 had just seen the crane) took the crane's name the one
    frame c2 missed it, and the crane's furnace release was lost (``CraneLocalizer._sight``)."""
    typical_speed_mm_s: float = 1000.0
    unseen_motion_s: float = 30.0
    """The most of a crane's absence that counts towards how far it may have moved unseen (the
    motion cost's ``time since``). The cameras watch the yard the cranes travel through; a crane
    stays unseen for long where it parks under a camera, or inside a furnace, and after minutes
    unseen it is still most likely where it vanished. Without the cap, a crane unseen for
    minutes was free to be anywhere: on the twin's paper-1002 day crane-1 stood parked under c2
    while crane-2 left its parking place under c1, and c1's first sightings of crane-2 went to
    crane-1, whose name then stuck to it for most of nine minutes and six handlings. Identity
    errors that day (sim localize's count, in ad hoc replays of its recorded detections): 573
    of 9,871 observations uncapped, 457 at 40 s, 174 at 30 s, 204 at 20 s, 510 at 10 s (too
    short a memory breaks real reappearances); the held-out seed-1001 days stay at 0."""
    height_noise_mm: float = 300.0
    """How far a multi-view height may be off, for the height's share of the motion cost."""
    hoist_speed_mm_s: float = 150.0
    """A typical hoist speed: the height changes slowly (the paper shop's hoists: 150 mm/s)."""
    first_sighting_cost_mm: float = 500.0
    """What giving observations to a crane never seen before costs (instead of its motion)..."""
    rail_prior_cost_mm: float = 1000.0
    """... plus this times the distance in x from its share of the rails, over the yard's
    length: before a crane is first seen, the k-th of n cranes on a rail is expected near
    x = length * (k + 1/2) / n."""
    height_tolerance_mm: float = 1500.0
    """Without pixel noise: views of one role are one crane only if their fit lies this close
    to its last height."""
    max_disagreement_sigmas: float = 3.0
    """With pixel noise: views of one role are one crane only if their floor points at the held
    height lie within this many of their noises (``CraneLocalizer._spreads``) of their
    noise-weighted mean."""
    disagreement_cost_mm: float = 1000.0
    """What views of one role cost per noise of disagreement (the sigmas above)."""
    initial_height_mm: float = 0.0
    """The height a crane seen by one view only is assumed at before any multi-view fix."""
    predict_for_s: float = 5.0
    """How long an unseen crane is still reported (at its last position, 'predicted')."""
    binding_memory_s: float = 30.0
    """How long a track's binding to a crane is remembered after the track was last seen."""
    drive_window_s: float = 5.0
    drive_min_mm: float = 2000.0
    """A crane whose reported x moved at least ``drive_min_mm`` along its rail over its last
    ``drive_window_s`` of reports was driving that way when last seen: unseen, it may make way
    for a neighbour in that direction only (``CraneLocalizer._make_way``)."""
    coast_s: float | None = 10.0
    """How long a crane that was driving along its rails when last seen may have driven on
    unseen at the speed it drove, for the motion cost: anywhere between where it was last
    reported and where that would have taken it costs as little as standing still (None: the
    motion cost is from where it was last reported only). Without it, a position pinned across
    its line of sight (``across_sight_noise_mm``) also pins a crane that drives on out of
    sight: on the twin's paper-1004 day c1's sighting of crane-2 8 m further down the lane
    after 7 s unseen was left out (06:20:34). The change of that day's figures is in
    ``models/activity.md`` (``CraneLocalizer._coasted``)."""
    braking_mm_s2: float | None = 500.0
    """The hardest a bridge brakes (None: it may stop dead): a crane seen driving along its
    rails and then unseen has gone on at least as far as it takes to stop from the speed it
    drove (``v t - b t^2 / 2``, at most ``v^2 / 2b``), so a neighbour cannot be placed in that
    stretch (``CraneLocalizer._make_way``). Without it, a crane seen driving at 1.2 m/s could
    stop on the spot the moment it was lost: on the twin's paper-1004 day c3 lost crane-2
    driving towards the press, and the far view's sightings of it, 3.4 m further on a few
    seconds later, went to crane-1, parked unseen beyond the press for two minutes, which the
    rail order then let stand right in front of it. The twin's bridges brake at 300 mm/s^2."""
    crossing_heights: bool = True
    """Whether views of one role that face each other may place a crane at the height their
    rays cross, where the hoist has moved far from the held height
    (``CraneLocalizer._crossing_height``)."""
    separation_share: float = 0.5
    """Neighbours on a rail are placed at least this share of the site's ``rail_separation_mm``
    apart (the rest is room for one-view noise). Without it the rail order is all that keeps
    two cranes apart: on the twin's paper-1003 day c1 and c2 saw crane-2 carry a workpiece
    past where crane-1, unseen for two minutes, could have come back, and gave those views to
    crane-1, 55 mm ahead of crane-2 as c3 placed it: 75 identity errors in 80 s
    (``forgetrace sim localize``). With half the twin's 6 m that episode is gone; 7 errors
    remain that day, from a shorter one."""


@dataclass(frozen=True)
class Observation:
    """A crane track of one camera at this time step, with its representative point."""

    camera_id: str
    track_id: int
    pixel: tuple[float, float]
    hinge: tuple[float, float] | None = None
    """The gripper centre, px, when the pose model saw it (``View``)."""
    score: float = 1.0
    """The detection's score this frame (what leaving it unexplained costs scales with it)."""


@dataclass(frozen=True)
class _Position:
    x_mm: float
    y_mm: float
    z_mm: float
    time: datetime
    noise_mm: float
    """How far from the truth this position may be (multi-view: little; one view: more)."""
    sight: _Sight | None = None
    """One view's or views' of one role: less noise across their line of sight."""


@dataclass(frozen=True)
class _Sight:
    """How a one-view position's noise differs with direction (``across_sight_noise_mm``)."""

    axis: tuple[float, float]
    """The unit floor direction along which its noise is ``_Position.noise_mm``: its views'
    line of sight, where the crane's height, unknown, moves it."""
    across_mm: float
    """Its noise at right angles to ``axis``."""

    def sigmas(self, along_mm: float, dx: float, dy: float, extra_mm: float) -> float:
        """How many noises (``along_mm`` along the axis, ``across_mm`` across), each plus
        ``extra_mm``, a move of (dx, dy) is."""
        ax, ay = self.axis
        along = dx * ax + dy * ay
        across = dy * ax - dx * ay
        return math.hypot(along / (along_mm + extra_mm), across / (self.across_mm + extra_mm))


@dataclass(frozen=True)
class _ViewNoise:
    """How one view's floor point at a held height may be off (``CraneLocalizer._spreads``)."""

    spread_mm: float
    """By its pixel noise and the doubt about the height, together."""
    line: NDArray[np.float64] | None
    """The unit floor direction the height moves the point along (its line of sight); None
    for a view looking straight down."""
    pixel_moves: tuple[NDArray[np.float64], NDArray[np.float64]]
    """Where its pixel noise moves the point, across the image and down it (floor mm)."""


@dataclass(frozen=True)
class _Candidate:
    """A set of observations (at most one per camera) explained as one crane."""

    cost: float
    x_mm: float
    y_mm: float
    z_mm: float
    residual_mm: float | None
    quality: Quality
    cameras: tuple[str, ...]
    spread_mm: float | None = None
    """One view: how far its floor point moves for the pixel noise and the height's doubt."""
    sight: _Sight | None = None
    """One view: how much less it may be off across its line of sight."""


@dataclass
class _Binding:
    crane: str | None
    seen: datetime


@dataclass(frozen=True)
class StepAssignment:
    """Which observations the last step gave each crane (for inspection and tests)."""

    observations: Mapping[str, tuple[Observation, ...]]
    unassigned: tuple[Observation, ...]
    searched: bool
    """True if the step searched all assignments; False if the kept bindings were accepted."""


@dataclass
class CraneLocalizer:
    """Per time step: per-camera crane tracks in, one ``CranePosition`` per crane out.

    Identities. The site's cranes are a fixed set, and cranes on one set of rails can never pass
    each other, so their order along x is their identity: ``x_order`` lists, per rail, the crane
    ids from low x to high x (default: the site's ``rail_order``, ``Site.cranes_along_x``).
    Each step searches the assignment of the observations (each camera's matched crane tracks
    with both arm tips seen) to the cranes, at most one observation per camera and crane, that
    minimises

        sum over cranes of  number of views * their disagreement at the best-fitting height
                              (views of one role: disagreement_cost_mm * sigmas apart)
                            + single_view_cost_mm if the views are not of both roles
                            + motion_cost_mm * distance from its last reported position
                              / (that position's noise + typical_speed_mm_s * time since,
                                 at most unseen_motion_s)
                              (a one-view position's noise is less across its line of sight,
                               across_sight_noise_mm; and a crane last seen driving along its
                               rails may have driven on unseen, coast_s)
                            + motion_cost_mm * height change since its last multi-view fix
                              / (height_noise_mm + hoist_speed_mm_s * time since)
                            (a crane never reported: first_sighting_cost_mm plus
                             rail_prior_cost_mm * |x - its share of the rails| / length)
        + unassigned_cost_mm * its detection score per observation left out
        + rebinding_cost_mm per observation moved off what its track was bound to (a crane
          or none)
        + motion_cost_mm * how far an unseen crane must have moved to make way
          / (its last position's noise + typical_speed_mm_s * time since, at most
             unseen_motion_s)

    subject to: the x order of every rail holds, neighbours at least ``separation_share`` of the
    site's ``rail_separation_mm`` apart (an unseen crane at its last reported position, or as
    far from it as ``max_speed_mm_s`` could have taken it since, where a neighbour needs the
    room: ``_make_way``); no crane moves further from its last multi-view fix than
    ``max_speed_mm_s`` times the time since then plus ``gate_slack_mm``; no set of views
    disagrees by more than ``max_residual_mm``. Views of one role only (two longitudinal cameras
    facing each other, whose rays can almost meet by accident) give no height: each puts the
    crane where its ray reaches the crane's held height, with a noise from its geometry
    (``_spreads``), and they count together only if those points agree within
    ``max_disagreement_sigmas`` of their noises; their place is the noise-weighted mean, so a
    near view outweighs a far one, and their disagreement costs ``disagreement_cost_mm`` per
    sigma. Once they count as one crane, and their rays cross at a height far from the held
    one, they are placed where they cross (``_crossing_height``; the height reported is still
    the held one). (Without pixel noise, or with the paper's model: only if their best fit lies
    within ``height_tolerance_mm`` of the held height, at ``len(views)`` times its residual.) A
    per-camera track that swaps objects is thus outvoted by the other views, or by continuity
    and the rail order when a camera sees a crane alone. When every observation's track is
    already bound and the bound assignment is feasible and consistent (residuals under
    ``consistent_residual_mm``), it is kept without the search. The search enumerates
    (observations per camera + 1) ** cranes choices per camera: fine for the two cranes of a
    rail, not for ten.

    Telemetry, per crane and step (``CranePosition``):

    - ``multi_view``: at least one longitudinal and one transverse camera saw the crane; x, y,
      z are the floor model's fix (eq. 3, or triangulation), ``residual_mm`` the views'
      disagreement, ``cameras`` those views.
    - ``single_view``: the views that saw it are of one role only (usually one camera). No
      height is estimated: z is the crane's last multi-view height (before the first, the
      site's ``travel_height_mm`` for the crane, else ``initial_height_mm``), and x, y are
      where the views put a point at that height (their mean; for the paper's model eq. 2 at
      z). ``residual_mm`` is their disagreement when two views
      of one role saw it, else absent. x and y are then only as good as that assumed height, and
      are clamped to the floorplan (at a wrong height a far view can put it outside). Where two
      views of one role face each other and their rays cross far from the held height (the
      tongs lowered), x and y are where they cross (``_crossing_height``); z is still the held
      height.
    - ``predicted``: no camera saw it this step; x, y, z are its last reported position (x
      moved on where it made way for a neighbour), for up to ``predict_for_s`` after it was
      last seen; ``cameras`` is empty. Later: nothing.
    """

    site: Site
    model: FloorModel | None = None
    x_order: Mapping[str, Sequence[str]] | None = None
    settings: AssociationSettings = field(default_factory=AssociationSettings)

    def __post_init__(self) -> None:
        if self.model is None:
            self.model = floor_model(self.site)
        self._roles: dict[str, Role] = {c.id: c.role for c in self.site.cameras}
        self._cranes: tuple[str, ...] = self.site.crane_ids
        orders: dict[str, tuple[str, ...]] = {}
        for rail, members in self.site.cranes_along_x().items():
            given = None if self.x_order is None else self.x_order.get(rail)
            if given is not None and sorted(given) != sorted(members):
                raise LocalizationError(
                    f"x_order of rail {rail!r} must list its cranes {sorted(members)}, "
                    f"got {list(given)}"
                )
            orders[rail] = tuple(members if given is None else given)
        self._orders = tuple(o for o in orders.values() if len(o) > 1)
        separation = self.site.rail_separation_mm or 0.0
        self._min_gap_mm = self.settings.separation_share * separation
        width = self.site.floorplan.width_mm
        self._prior_x = {
            crane: width * (k + 0.5) / len(order)
            for order in orders.values()
            for k, crane in enumerate(order)
        }
        self._floor_length = max(width, self.site.floorplan.depth_mm)
        self._state: dict[str, _Position] = {}
        """Each crane's last reported position (predictions, the rail order of unseen cranes)."""
        self._fixes: dict[str, _Position] = {}
        """Each crane's last multi-view fix: the height held for one view, continuity gates."""
        self._bindings: dict[tuple[str, int], _Binding] = {}
        self._recent_x: dict[str, deque[tuple[datetime, float]]] = {}
        """Each crane's reported x over its last ``drive_window_s`` seen (where it drove)."""
        building = float(self.site.floorplan.height_mm)
        self._z_ranges = {
            c.id: (0.0, min(building, c.max_height_mm or building)) for c in self.site.cranes
        }
        """Per crane, the heights its gripper can be at (a fit outside is not this crane)."""
        self._travel_heights = {
            c.id: c.travel_height_mm for c in self.site.cranes if c.travel_height_mm is not None
        }
        self._tong_lengths = {
            c.id: c.tong_length_mm for c in self.site.cranes if c.tong_length_mm is not None
        }
        self.last_assignment: StepAssignment | None = None

    # ----------------------------------------------------------------------------------------

    def step(self, time: datetime, tracks: Mapping[str, Sequence[Track]]) -> list[CranePosition]:
        """One synchronised time step: every camera's tracks reported for its frame at ``time``.

        Cameras without a frame at ``time`` are simply absent from ``tracks``. Returns the
        cranes' positions, in the site's crane order (a crane not seen for longer than
        ``predict_for_s``, or never seen, is left out).
        """
        observations = observations_from_tracks(tracks)
        unknown = sorted({o.camera_id for o in observations} - set(self._roles))
        if unknown:
            raise LocalizationError(f"tracks from camera(s) not in the site: {', '.join(unknown)}")
        chosen, searched = self._associate(time, observations)
        assigned = {o for group in chosen.values() for o in group[0]}
        self.last_assignment = StepAssignment(
            {crane: group[0] for crane, group in chosen.items()},
            tuple(o for o in observations if o not in assigned),
            searched,
        )
        for o in observations:
            crane = next((c for c, (group, _) in chosen.items() if o in group), None)
            self._bindings[(o.camera_id, o.track_id)] = _Binding(crane, time)
        # unseen cranes that made way for this step's placements are where they drove to
        way = self._make_way(time, {crane: group[1].x_mm for crane, group in chosen.items()})
        for crane, x in ({} if way is None else way.moved).items():
            self._state[crane] = replace(self._state[crane], x_mm=x)
        memory = self.settings.binding_memory_s
        self._bindings = {
            key: b for key, b in self._bindings.items() if (time - b.seen).total_seconds() <= memory
        }
        facts: list[CranePosition] = []
        for crane in self._cranes:
            group = chosen.get(crane)
            if group is not None and group[0]:
                candidate = group[1]
                sight: _Sight | None = None
                if candidate.quality == "multi_view":
                    noise = self.settings.motion_noise_mm
                elif candidate.spread_mm is not None:
                    noise = candidate.spread_mm
                    if self._followed(crane, time):
                        sight = candidate.sight
                elif crane in self._fixes:
                    noise = self.settings.held_height_noise_mm
                else:
                    noise = self.settings.assumed_height_noise_mm or self._floor_length
                position = _Position(
                    candidate.x_mm, candidate.y_mm, candidate.z_mm, time, noise, sight
                )
                self._state[crane] = position
                recent = self._recent_x.setdefault(crane, deque())
                recent.append((time, candidate.x_mm))
                while (time - recent[0][0]).total_seconds() > self.settings.drive_window_s:
                    recent.popleft()
                if candidate.quality == "multi_view":
                    self._fixes[crane] = position
                facts.append(
                    CranePosition(
                        time=time,
                        crane=crane,
                        x=candidate.x_mm,
                        y=candidate.y_mm,
                        z=candidate.z_mm,
                        region=self._region(candidate.x_mm, candidate.y_mm),
                        cameras=candidate.cameras,
                        residual_mm=candidate.residual_mm,
                        quality=candidate.quality,
                    )
                )
                continue
            state = self._state.get(crane)
            if state is None or (time - state.time).total_seconds() > self.settings.predict_for_s:
                continue
            facts.append(
                CranePosition(
                    time=time,
                    crane=crane,
                    x=state.x_mm,
                    y=state.y_mm,
                    z=state.z_mm,
                    region=self._region(state.x_mm, state.y_mm),
                    cameras=(),
                    quality="predicted",
                )
            )
        return facts

    def _region(self, x: float, y: float) -> str | None:
        region = self.site.region_at(x, y)
        return None if region is None else region.name

    # ----------------------------------------------------------------------------------------

    def _associate(
        self, time: datetime, observations: Sequence[Observation]
    ) -> tuple[dict[str, tuple[tuple[Observation, ...], _Candidate]], bool]:
        cache: dict[tuple[str, tuple[Observation, ...]], _Candidate | None] = {}

        def candidate(crane: str, group: tuple[Observation, ...]) -> _Candidate | None:
            key = (crane, group)
            if key not in cache:
                cache[key] = self._candidate(time, crane, group)
            return cache[key]

        kept = self._kept_assignment(observations)
        if kept is not None:
            groups, _ = kept
            result = self._evaluate(time, groups, candidate)
            if result is not None and all(
                c.residual_mm is None or c.residual_mm <= self.settings.consistent_residual_mm
                for _, c in result.values()
            ):
                return result, False
        return self._search(time, observations, candidate), True

    def _kept_assignment(
        self, observations: Sequence[Observation]
    ) -> tuple[dict[str, tuple[Observation, ...]], list[Observation]] | None:
        """The assignment the tracks' bindings give, if every track is bound and it is valid."""
        groups: dict[str, list[Observation]] = {c: [] for c in self._cranes}
        unassigned: list[Observation] = []
        for o in observations:
            binding = self._bindings.get((o.camera_id, o.track_id))
            if binding is None:
                return None
            if binding.crane is None:
                unassigned.append(o)
                continue
            if any(g.camera_id == o.camera_id for g in groups[binding.crane]):
                return None
            groups[binding.crane].append(o)
        return {c: tuple(g) for c, g in groups.items()}, unassigned

    def _evaluate(
        self,
        time: datetime,
        groups: Mapping[str, tuple[Observation, ...]],
        candidate: _CandidateFn,
    ) -> dict[str, tuple[tuple[Observation, ...], _Candidate]] | None:
        result: dict[str, tuple[tuple[Observation, ...], _Candidate]] = {}
        for crane, group in groups.items():
            if not group:
                continue
            found = candidate(crane, group)
            if found is None:
                return None
            result[crane] = (group, found)
        if self._make_way(time, {c: r[1].x_mm for c, r in result.items()}) is None:
            return None
        return result

    def _search(
        self, time: datetime, observations: Sequence[Observation], candidate: _CandidateFn
    ) -> dict[str, tuple[tuple[Observation, ...], _Candidate]]:
        """The least-cost feasible assignment (class docstring), by enumeration."""
        cranes = self._cranes
        by_camera: dict[str, list[Observation]] = {}
        for o in observations:
            by_camera.setdefault(o.camera_id, []).append(o)
        options_per_camera: list[list[tuple[Observation | None, ...]]] = []
        for seen in by_camera.values():
            slots: list[Observation | None] = [*seen, None]
            options_per_camera.append(
                [
                    combo
                    for combo in itertools.product(slots, repeat=len(cranes))
                    if len([o for o in combo if o is not None])
                    == len({id(o) for o in combo if o is not None})
                ]
            )
        settings = self.settings
        best_cost = float("inf")
        best: dict[str, tuple[tuple[Observation, ...], _Candidate]] = {}
        for joint in itertools.product(*options_per_camera):
            cost = 0.0
            result: dict[str, tuple[tuple[Observation, ...], _Candidate]] = {}
            feasible = True
            for k, crane in enumerate(cranes):
                members = tuple(o for combo in joint for o in (combo[k],) if o is not None)
                if not members:
                    continue
                found = candidate(crane, members)
                if found is None:
                    feasible = False
                    break
                cost += found.cost
                result[crane] = (members, found)
                if cost >= best_cost:
                    feasible = False
                    break
            if not feasible:
                continue
            # observations left out, or moved off what their track was bound to (a crane, or
            # none: a track already judged no crane is as sticky as one judged a crane)
            owner = {o: crane for crane, (members, _) in result.items() for o in members}
            for o in observations:
                crane_of = owner.get(o)
                if crane_of is None:
                    cost += settings.unassigned_cost_mm * o.score
                binding = self._bindings.get((o.camera_id, o.track_id))
                if binding is not None and binding.crane != crane_of:
                    cost += settings.rebinding_cost_mm
            if cost >= best_cost:
                continue
            way = self._make_way(time, {c: r[1].x_mm for c, r in result.items()})
            if way is None or cost + way.cost >= best_cost:
                continue
            best_cost, best = cost + way.cost, result
        return best

    def _candidate(
        self, time: datetime, crane: str, group: tuple[Observation, ...]
    ) -> _Candidate | None:
        """Where ``group`` puts ``crane`` and what that costs; None if infeasible."""
        assert self.model is not None
        settings = self.settings
        tongs = self._tong_lengths.get(crane)
        views = [
            View(o.camera_id, o.pixel, o.hinge if tongs else None, tongs or 0.0) for o in group
        ]
        roles = {self._roles[o.camera_id] for o in group}
        last_fix = self._fixes.get(crane)  # continuity is measured from trusted positions
        width, depth = self.site.floorplan.width_mm, self.site.floorplan.depth_mm
        cost = 0.0
        fix: FloorFix | None = None
        # No height from views of one role: the last one (or the assumed one) holds.
        held_z = (
            last_fix.z_mm
            if last_fix is not None
            else self._travel_heights.get(crane, settings.initial_height_mm)
        )
        view_noises = (
            self._spreads(views, held_z, crane, last_fix, time) if len(roles) == 1 else None
        )
        spreads = None if view_noises is None else np.array([n.spread_mm for n in view_noises])
        if len(views) > 1 and spreads is None:
            # Do the views see one point? The model's best fit says.
            try:
                fix = self.model.locate(views, self._z_ranges[crane])
            except (LocalizationError, np.linalg.LinAlgError):
                return None
            if fix.residual_mm > settings.max_residual_mm:
                return None
            # Views of one role can be nearly collinear (two longitudinal cameras facing each
            # other along the yard): any two of their rays then almost meet. Their fit counts
            # only at the height the crane is known to be at.
            # (Before any fix, the site's travel height for the crane is that height.)
            known = last_fix.z_mm if last_fix is not None else self._travel_heights.get(crane)
            if len(roles) == 1 and (
                known is None or abs(fix.z_mm - known) > settings.height_tolerance_mm
            ):
                return None
            cost += len(views) * fix.residual_mm
        residual: float | None
        spread: float | None = None
        sight: _Sight | None = None
        if fix is not None and len(roles) == 2:
            x, y, z, residual = fix.x_mm, fix.y_mm, fix.z_mm, fix.residual_mm
            quality: Quality = "multi_view"
            margin = settings.gate_slack_mm
            if not (-margin <= x <= width + margin and -margin <= y <= depth + margin):
                return None
        else:
            z = held_z
            try:
                per_view = np.array([self.model.floor_at_height(v, z) for v in views])
            except np.linalg.LinAlgError:
                return None
            if spreads is None:
                x, y = (float(v) for v in per_view.mean(axis=0))
            else:
                # Each view's point weighs by its geometry: a near view places the crane within
                # centimetres, a far one anywhere along metres of yard. Whether they agree, and
                # the place's noise, allow for the floor model's own error too (the floor).
                weights = 1.0 / np.square(spreads)
                x, y = (float(v) for v in weights @ per_view / weights.sum())
                floor = settings.held_height_noise_mm
                spread = max(float(1.0 / np.sqrt(weights.sum())), floor)
                assert view_noises is not None
                sight = self._sight(view_noises, spread)
                if len(views) > 1:
                    noises = np.maximum(spreads, floor)
                    squared = np.sum((per_view - (x, y)) ** 2, axis=1) / np.square(noises)
                    apart = float(np.sqrt(np.sum(squared)))
                    if apart > settings.max_disagreement_sigmas:
                        return None
                    cost += settings.disagreement_cost_mm * apart
                    crossing = self._crossing_height(views, per_view, z, crane, last_fix, time)
                    if crossing is not None:
                        try:
                            per_view = np.array(
                                [self.model.floor_at_height(v, crossing) for v in views]
                            )
                        except np.linalg.LinAlgError:
                            return None
                        x, y = (float(v) for v in weights @ per_view / weights.sum())
            residual = (
                float(np.sqrt(np.mean(np.sum((per_view - (x, y)) ** 2, axis=1))))
                if len(views) > 1
                else None
            )
            # at a wrong height one view may put the crane outside the building: it is inside
            x, y = min(max(x, 0.0), width), min(max(y, 0.0), depth)
            quality = "single_view"
            cost += settings.single_view_cost_mm
        if last_fix is not None:  # a hard gate, from the last trusted position
            moved = float(np.hypot(x - last_fix.x_mm, y - last_fix.y_mm))
            elapsed = (time - last_fix.time).total_seconds()
            if moved > settings.max_speed_mm_s * elapsed + settings.gate_slack_mm:
                return None
            # hoists are slow: a height far from the last one is more likely a ghost crossing
            # of two cranes' rays than a crane
            climbed = abs(z - last_fix.z_mm)
            scale = settings.height_noise_mm + settings.hoist_speed_mm_s * elapsed
            cost += settings.motion_cost_mm * climbed / scale
        last = self._state.get(crane)
        if last is not None:  # a soft cost, from the last reported position, by its noise
            elapsed = (time - last.time).total_seconds()
            unseen = min(elapsed, settings.unseen_motion_s)
            extra = settings.typical_speed_mm_s * unseen
            dx = _outside(x - last.x_mm, self._coasted(crane, elapsed))
            dy = y - last.y_mm
            if last.sight is None:
                sigmas = math.hypot(dx, dy) / (last.noise_mm + extra)
            else:
                sigmas = last.sight.sigmas(last.noise_mm, dx, dy, extra)
            cost += settings.motion_cost_mm * sigmas
        else:
            prior = settings.rail_prior_cost_mm * abs(x - self._prior_x[crane]) / width
            cost += settings.first_sighting_cost_mm + prior
        cameras = tuple(sorted(o.camera_id for o in group))
        return _Candidate(cost, x, y, z, residual, quality, cameras, spread, sight)

    def _crossing_height(
        self,
        views: Sequence[View],
        held: NDArray[np.float64],
        held_z: float,
        crane: str,
        last_fix: _Position | None,
        time: datetime,
    ) -> float | None:
        """The height at which views of one role put the crane at one place, where it differs
        from the held height ``held_z`` (their floor points there: ``held``) by more than its
        own uncertainty and the hoist could
        be there; None otherwise (the held height reads on).

        Two longitudinal cameras at the two ends of the yard look at a crane between them from
        opposite sides: their rays cross in the vertical plane along the rails, steeply enough
        to tell where the tongs hang once the hoist has lowered them far from the held height
        (read at that height, each view puts the crane metres off, in opposite directions, and
        their mean is still a metre or more off). The height they meet at is uncertain by the
        views' pixel noise over how differently their floor points move with height; it is
        used only where it lies more than twice that, and more than ``height_noise_mm``, from
        the held height (a crane standing at the travel height keeps the held reading, which
        is better then), and within the hoist's reach of the last multi-view fix
        (``hoist_speed_mm_s``). Reported z stays the held one (a ``single_view`` position),
        only x and y come from the crossing. Each view's floor point is a straight line in
        the height, so the height of least pixel-weighed disagreement has a closed form."""
        assert self.model is not None
        settings = self.settings
        if not settings.crossing_heights or settings.pixel_noise_px is None:
            return None
        low, high = self._z_ranges[crane]
        try:
            bottom = np.array([self.model.floor_at_height(v, low) for v in views])
            top = np.array([self.model.floor_at_height(v, high) for v in views])
            pixel_mm = np.array(
                [self._pixel_spread(v, held_z, point) for v, point in zip(views, held, strict=True)]
            )
        except np.linalg.LinAlgError:
            return None
        weights = 1.0 / np.square(np.maximum(pixel_mm, 1.0))
        slope = (top - bottom) / (high - low)
        mean_bottom = weights @ bottom / weights.sum()
        mean_slope = weights @ slope / weights.sum()
        apart, spread = bottom - mean_bottom, slope - mean_slope
        steepness = float(weights @ np.sum(spread * spread, axis=1))
        if steepness <= 0.0:
            return None
        z = low - float(weights @ np.sum(apart * spread, axis=1)) / steepness
        uncertainty = 1.0 / math.sqrt(steepness)
        if not low <= z <= high:
            return None
        if abs(z - held_z) <= max(2.0 * uncertainty, settings.height_noise_mm):
            return None
        if last_fix is not None:
            elapsed = (time - last_fix.time).total_seconds()
            reach = settings.height_noise_mm + settings.hoist_speed_mm_s * elapsed
            if abs(z - last_fix.z_mm) > reach:
                return None
        return z

    def _spreads(
        self,
        views: Sequence[View],
        z: float,
        crane: str,
        last_fix: _Position | None,
        time: datetime,
    ) -> list[_ViewNoise] | None:
        """How far each view's floor point at height ``z`` may be off by its geometry: the floor
        distance its pixel noise and the doubt about its height move it (a far longitudinal
        view puts a crane anywhere along a few metres of the yard; a near one within
        centimetres), and along which direction. The floor model's own error at height is not
        in it: ``_candidate`` weighs the views by these, but never lets a position's noise, nor
        the noises their agreement is judged by, fall below ``held_height_noise_mm``. None where
        the settings give no pixel noise, or a view's geometry fails (the fixed noises then
        hold)."""
        settings = self.settings
        assert self.model is not None
        if settings.pixel_noise_px is None or not self.model.exact_at_height:
            # the paper's eq. 2 is biased above the floor by more than a pixel's spread: its
            # one-view positions keep the fixed noise
            return None
        if last_fix is not None:
            elapsed = (time - last_fix.time).total_seconds()
            doubt = settings.height_noise_mm + settings.hoist_speed_mm_s * elapsed
        elif crane in self._travel_heights:
            doubt = settings.travel_height_noise_mm
        else:
            return None
        low, high = self._z_ranges[crane]
        found = []
        for view in views:
            try:
                base = np.array(self.model.floor_at_height(view, z))
                moves = self._pixel_moves(view, z, base)
                lowest, highest = (
                    np.array(self.model.floor_at_height(view, h)) - base
                    for h in (max(low, z - doubt), min(high, z + doubt))
                )
            except np.linalg.LinAlgError:
                return None
            pixel_term = _longest(moves)
            height_term = max(float(np.hypot(*lowest)), float(np.hypot(*highest)))
            # the floor point moves with the height along a straight line: its line of sight
            line = highest - lowest
            length = float(np.hypot(*line))
            found.append(
                _ViewNoise(
                    math.hypot(pixel_term, height_term),
                    line / length if length >= 1.0 else None,
                    moves,
                )
            )
        return found

    def _sight(self, view_noises: Sequence[_ViewNoise], along_mm: float) -> _Sight | None:
        """How much less than ``along_mm`` a position of one-role views may be off across their
        line of sight (``AssociationSettings.across_sight_noise_mm``); None where the settings
        ask for no such thing or it is no less.

        Each view's floor point moves with the height along its line of sight; across it, only
        its pixel noise moves it. Each view's noise is its spread along that line and its
        pixel noise's reach across, and the views' information adds up; the position's axis is
        the direction of its largest noise."""
        floor = self.settings.across_sight_noise_mm
        if floor is None:
            return None
        information = np.zeros((2, 2))
        for noise in view_noises:
            spread = max(noise.spread_mm, 1.0)
            if noise.line is None:  # looking straight down: no line of sight on the floor
                information += np.eye(2) / spread**2
                continue
            normal = np.array([-noise.line[1], noise.line[0]])
            across = max(max(abs(float(moved @ normal)) for moved in noise.pixel_moves), 1.0)
            information += np.outer(noise.line, noise.line) / spread**2
            information += np.outer(normal, normal) / across**2
        try:
            variances, directions = np.linalg.eigh(np.linalg.inv(information))
        except np.linalg.LinAlgError:
            return None
        across_mm = max(math.sqrt(max(float(variances[0]), 0.0)), floor)
        if across_mm >= along_mm:
            return None
        major = directions[:, 1]
        return _Sight((float(major[0]), float(major[1])), across_mm)

    def _pixel_spread(self, view: View, z: float, base: NDArray[np.float64]) -> float:
        """How far ``pixel_noise_px`` moves ``view``'s floor point at height ``z`` (``base``),
        across the image or down it, whichever is further."""
        return _longest(self._pixel_moves(view, z, base))

    def _pixel_moves(
        self, view: View, z: float, base: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Where ``view``'s floor point at height ``z`` (``base``) moves when its pixel moves
        ``pixel_noise_px`` across the image and down it (floor mm)."""
        assert self.model is not None
        assert self.settings.pixel_noise_px is not None
        noise = self.settings.pixel_noise_px
        u, v = view.pixel
        across = np.array(self.model.floor_at_height(replace(view, pixel=(u + noise, v)), z))
        down = np.array(self.model.floor_at_height(replace(view, pixel=(u, v + noise)), z))
        return across - base, down - base

    def _make_way(self, time: datetime, placed_x: Mapping[str, float]) -> _Way | None:
        """Whether every rail's cranes can be in their x order, neighbours at least
        ``_min_gap_mm`` apart, with the cranes placed this step at ``placed_x``; None if not.

        A crane not placed this step is at its last reported position, or, if it was driving
        when last seen (``_heading``), anywhere further on that it could have driven since,
        unseen (``max_speed_mm_s`` times the time since, on the floorplan), but not short of
        where braking would have stopped it (``braking_mm_s2``, ``_braked_to``). Where a placed
        neighbour needs the room, the unseen crane is taken to have moved out of its way, as
        little as the order needs, at the motion cost of that move.

        Without this, a crane that drove out of sight at speed blocks the rail where it
        vanished: on the twin's paper-1004 day crane-1 was last seen at x 58 m driving east to
        park out of sight, and for three minutes every sighting of crane-2 beyond 55 m could
        only be crane-1's, so crane-2's release at the press became crane-1's (an ad hoc
        replay of the front end; ``models/pose.md`` has what it changed). Not back the way it
        came: on the same day a sighting of crane-2 given to crane-1 by mistake then pushed the
        unseen crane-2 ahead of it, and the mistake, which the rail order had ended, lasted
        half a minute longer.
        """
        settings = self.settings
        width = self.site.floorplan.width_mm
        cost = 0.0
        moved: dict[str, float] = {}
        for order in self._orders:
            # each crane's room: fixed where placed; an unseen one's reach; none if never seen
            rooms: list[tuple[str, float, float, float]] = []
            for crane in order:
                if crane in placed_x:
                    rooms.append((crane, placed_x[crane], placed_x[crane], placed_x[crane]))
                elif crane in self._state:
                    last = self._state[crane]
                    reach = settings.max_speed_mm_s * (time - last.time).total_seconds()
                    heading = self._heading(crane)
                    low = min(last.x_mm, max(0.0, last.x_mm - reach)) if heading < 0 else last.x_mm
                    high = (
                        max(last.x_mm, min(width, last.x_mm + reach)) if heading > 0 else last.x_mm
                    )
                    # it has not stopped dead: not placed, it is at least its braking on
                    x = last.x_mm
                    if heading > 0:
                        low = x = min(max(low, self._braked_to(crane, time)), high)
                    elif heading < 0:
                        high = x = max(min(high, self._braked_to(crane, time)), low)
                    rooms.append((crane, x, low, high))
            gap = self._min_gap_mm
            # the lowest x each can take with its left neighbours in order, the highest with
            # its right ones; a crane at x never sits exactly on its neighbour (gap 0)
            lows = [r[2] for r in rooms]
            for k in range(1, len(rooms)):
                lows[k] = max(lows[k], lows[k - 1] + gap)
            highs = [r[3] for r in rooms]
            for k in range(len(rooms) - 2, -1, -1):
                highs[k] = min(highs[k], highs[k + 1] - gap)
            xs = []
            for (crane, x, _, _), low, high in zip(rooms, lows, highs, strict=True):
                if low > high:
                    return None
                where = min(max(x, low), high)
                xs.append(where)
                if where != x:
                    last = self._state[crane]
                    unseen = min((time - last.time).total_seconds(), settings.unseen_motion_s)
                    scale = last.noise_mm + settings.typical_speed_mm_s * unseen
                    cost += settings.motion_cost_mm * abs(where - x) / scale
                    moved[crane] = where
            if any(b <= a for a, b in itertools.pairwise(xs)):
                return None
        return _Way(cost, moved)

    def _followed(self, crane: str, time: datetime) -> bool:
        """Whether the crane was reported within ``predict_for_s`` before ``time``: a one-view
        position pins it across its line of sight (``across_sight_noise_mm``) only then. After a
        longer absence the sighting may be a ghost the association could not yet tell from the
        crane: on the twin's paper-1004 day c1 saw crane-1's ghost where it parks, 40 s after
        the crane went into the press, and the crane's true sighting at the press a second
        later, 7 m across c1's line of sight from the ghost, was left out."""
        last = self._state.get(crane)
        if last is None:
            return False
        return (time - last.time).total_seconds() <= self.settings.predict_for_s

    def _coasted(self, crane: str, elapsed: float) -> float:
        """How far along x the crane may have driven on unseen over ``elapsed`` seconds since
        it was last reported, at the speed it drove then (``coast_s``); 0 if it was standing or
        the settings ask for none."""
        coast = self.settings.coast_s
        if coast is None:
            return 0.0
        return self._drive_speed(crane) * min(elapsed, coast)

    def _braked_to(self, crane: str, time: datetime) -> float:
        """The x the crane has at least reached by ``time`` if it drove on from its last
        reported position at the speed it drove then, braking as hard as ``braking_mm_s2``
        allows; its last reported x if it was standing or the settings ask for no braking."""
        braking = self.settings.braking_mm_s2
        speed = self._drive_speed(crane)
        recent = self._recent_x.get(crane)
        if braking is None or speed == 0.0 or not recent:
            return self._state[crane].x_mm
        last, x = recent[-1]
        t = min(max((time - last).total_seconds(), 0.0), abs(speed) / braking)
        return x + math.copysign(abs(speed) * t - braking * t * t / 2.0, speed)

    def _drive_speed(self, crane: str) -> float:
        """The crane's speed along x over its last ``drive_window_s`` of reports (mm/s, signed);
        0 if it was standing (``_heading``)."""
        recent = self._recent_x.get(crane)
        if not recent or self._heading(crane) == 0:
            return 0.0
        (first, x0), (last, x1) = recent[0], recent[-1]
        span = (last - first).total_seconds()
        return (x1 - x0) / span if span > 0.0 else 0.0

    def _heading(self, crane: str) -> int:
        """+1 or -1 if the crane was driving up or down x when last seen, 0 if standing."""
        recent = self._recent_x.get(crane)
        if not recent:
            return 0
        moved = recent[-1][1] - recent[0][1]
        return 0 if abs(moved) < self.settings.drive_min_mm else (1 if moved > 0 else -1)


def _longest(moves: Sequence[NDArray[np.float64]]) -> float:
    """The length of the longest of the floor moves (mm)."""
    return max(float(np.hypot(*moved)) for moved in moves)


def _outside(offset: float, reach: float) -> float:
    """How far ``offset`` lies outside the interval from 0 to ``reach`` (either sign)."""
    low, high = min(0.0, reach), max(0.0, reach)
    return offset - min(max(offset, low), high)


@dataclass(frozen=True)
class _Way:
    """What making way on the rails costs, and where it moves the unseen cranes (x, mm)."""

    cost: float
    moved: Mapping[str, float]


class _CandidateFn(Protocol):
    def __call__(self, crane: str, group: tuple[Observation, ...]) -> _Candidate | None: ...


def observations_from_tracks(tracks: Mapping[str, Sequence[Track]]) -> list[Observation]:
    """Each camera's crane tracks matched this frame with a representative point."""
    found = []
    for camera_id, camera_tracks in tracks.items():
        for track in camera_tracks:
            if track.class_id != CRANE or not track.matched:
                continue
            point = track.representative_point
            if point is None:
                continue
            hinge = track.hinge_point
            found.append(
                Observation(
                    camera_id,
                    track.track_id,
                    (float(point[0]), float(point[1])),
                    None if hinge is None else (float(hinge[0]), float(hinge[1])),
                    float(track.score),
                )
            )
    return found
