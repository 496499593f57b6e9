"""The twin's shop operations (sim.operations): a seeded day of real crane jobs.

Specifications from issue 3 and the paper (section 4.1, Table 4, tables 8 and 9): the same seed
gives the same day; cranes carry one workpiece at a time and never meet on their shared rails;
every arrival is dispatched in a long enough shift; the drives keep their limits; about a third
of stationary intervals are "none"; one crane does most of the work.
"""

from __future__ import annotations

import hashlib
import itertools
import statistics
from collections import Counter, defaultdict

import pytest

from backend.domain.site import Site
from backend.sites import default_site
from sim.operations import Simulation, simulate
from sim.rails import RailSet
from sim.scenario import Scenario, load_scenario

PAPER_SHIFT_S = 8 * 3600
"""Long enough for every workpiece of a paper period to finish its route (they do by ~6 h)."""


@pytest.fixture(scope="module")
def site() -> Site:
    return default_site()


@pytest.fixture(scope="module")
def paper() -> Scenario:
    return load_scenario("paper")


@pytest.fixture(scope="module")
def paper_shift(paper: Scenario, site: Site) -> Simulation:
    return simulate(paper, site, seed=7, duration_s=PAPER_SHIFT_S)


@pytest.fixture(scope="module")
def demo_day(site: Site) -> Simulation:
    return simulate(load_scenario("demo"), site, seed=3)


def snapshots_digest(simulation: Simulation) -> str:
    sha = hashlib.sha256()
    for snapshot in simulation.snapshots:
        sha.update(repr(snapshot).encode())
    return sha.hexdigest()


def test_the_same_seed_gives_the_same_day_and_another_seed_another(site: Site) -> None:
    demo = load_scenario("demo")
    first, again, other = (simulate(demo, site, seed) for seed in (11, 11, 12))
    assert snapshots_digest(first) == snapshots_digest(again)
    assert first.truth.digest() == again.truth.digest()
    assert snapshots_digest(first) != snapshots_digest(other)
    assert first.truth.digest() != other.truth.digest()


def test_a_shorter_run_is_the_beginning_of_a_longer_one(paper: Scenario, site: Site) -> None:
    hour = simulate(paper, site, seed=4, duration_s=3600)
    two_hours = simulate(paper, site, seed=4, duration_s=7200)
    assert hour.snapshots == two_hours.snapshots[:3600]
    assert hour.truth.handlings == two_hours.truth.handlings[: len(hour.truth.handlings)]


def test_a_two_hour_paper_run_has_a_snapshot_every_second(paper: Scenario, site: Site) -> None:
    # How fast it runs is for bench/sim.py to print (its "simulate" stage), not for a test to
    # time: a timed test fails on a machine busy with something else.
    simulation = simulate(paper, site, seed=1, duration_s=7200)
    assert len(simulation.snapshots) == 7200


@pytest.mark.parametrize("run", ["paper_shift", "demo_day"])
def test_every_grasp_has_its_release_by_the_same_crane(
    run: str, request: pytest.FixtureRequest
) -> None:
    simulation: Simulation = request.getfixturevalue(run)
    by_piece: dict[str, list[tuple[str, str | None]]] = defaultdict(list)
    for event in simulation.truth.events:
        if event.type in ("Grasp", "Release") and event.workpiece is not None:
            by_piece[event.workpiece].append((event.type, event.crane))
    assert by_piece
    last_frame_holdings = {c.holding for c in simulation.snapshots[-1].cranes} - {None}
    for piece, handlings in by_piece.items():
        kinds = [kind for kind, _ in handlings]
        pairs = len(kinds) // 2
        assert kinds[: 2 * pairs] == ["Grasp", "Release"] * pairs, piece
        for index in range(pairs):
            assert handlings[2 * index][1] == handlings[2 * index + 1][1], piece
        if len(kinds) % 2:  # the run ended while it was carried
            assert piece in last_frame_holdings


@pytest.mark.parametrize("run", ["paper_shift", "demo_day"])
def test_a_crane_holds_at_most_one_workpiece_and_carries_it_with_its_tongs(
    run: str, request: pytest.FixtureRequest
) -> None:
    simulation: Simulation = request.getfixturevalue(run)
    for snapshot in simulation.snapshots:
        held = [c.holding for c in snapshot.cranes if c.holding is not None]
        assert len(held) == len(set(held))
        pieces = {p.workpiece_id: p for p in snapshot.workpieces}
        for crane in snapshot.cranes:
            if crane.holding is None:
                continue
            piece = pieces[crane.holding]
            assert piece.where == "carried"
            centre = (piece.x_mm, piece.y_mm, piece.z_mm + piece.diameter_mm / 2)
            assert centre == pytest.approx(crane.representative_point)
        carried = {p.workpiece_id for p in snapshot.workpieces if p.where == "carried"}
        assert carried == set(held)


@pytest.mark.parametrize("run", ["paper_shift", "demo_day"])
def test_cranes_on_shared_rails_never_come_closer_than_the_separation(
    run: str, request: pytest.FixtureRequest
) -> None:
    simulation: Simulation = request.getfixturevalue(run)
    separation = simulation.scenario.cranes.min_separation_mm
    for snapshot in simulation.snapshots:
        x = {c.crane_id: c.bridge_x_mm for c in snapshot.cranes}
        assert x["crane-1"] - x["crane-2"] >= separation - 1e-6  # crane-2 stays on the far side


def test_cranes_never_cross_even_when_they_share_the_work_evenly(
    paper: Scenario, site: Site
) -> None:
    contested = paper.model_copy(
        update={
            "cranes": paper.cranes.model_copy(
                update={"work_split": {"crane-1": 0.5, "crane-2": 0.5}, "reassign_after_s": 60}
            )
        }
    )
    for seed in range(3):
        simulation = simulate(contested, site, seed, duration_s=3 * 3600)
        gaps = [
            c1.bridge_x_mm - c2.bridge_x_mm
            for c1, c2 in (snapshot.cranes for snapshot in simulation.snapshots)
        ]
        assert min(gaps) >= contested.cranes.min_separation_mm - 1e-6
        grasps = Counter(e.crane for e in simulation.truth.events if e.type == "Grasp")
        assert grasps["crane-2"] > 0.25 * sum(grasps.values())  # both really worked


def test_the_rails_refuse_a_span_a_busy_crane_holds_and_push_an_idle_one_aside() -> None:
    rail = RailSet(("crane-2", "crane-1"), 1000, 66000, 6000)
    assert rail.reach("crane-2") == (1000, 60000)
    assert rail.reach("crane-1") == (7000, 66000)
    positions = {"crane-2": 20_000.0, "crane-1": 50_000.0}
    rail.reserve("crane-2", (15_000, 30_000))
    assert not rail.request("crane-1", (33_000, 50_000), positions).granted
    assert rail.request("crane-1", (36_000, 50_000), positions).granted
    rail.free("crane-2")
    clearance = rail.request("crane-1", (18_000, 50_000), positions)
    assert clearance.granted
    assert clearance.yields == (("crane-2", 12_000),)


def test_a_paper_shift_dispatches_every_workpiece_that_arrives(paper_shift: Simulation) -> None:
    events = paper_shift.truth.events
    arrived = [str(e.workpiece) for e in events if e.type == "Incoming"]
    dispatched = [str(e.workpiece) for e in events if e.type == "Outgoing"]
    assert len(arrived) == 8
    assert sorted(dispatched) == sorted(arrived)
    grasps = Counter(e.workpiece for e in events if e.type == "Grasp")
    assert all(6 <= grasps[piece] <= 9 for piece in arrived)  # Table 9: 5-10 a workpiece
    assert not paper_shift.snapshots[-1].workpieces


def test_every_dispatch_is_a_release_in_the_exit_then_outgoing_at_the_same_instant(
    paper_shift: Simulation, site: Site
) -> None:
    events = paper_shift.truth.events
    for index, event in enumerate(events):
        if event.type != "Outgoing":
            continue
        release = events[index - 1]
        assert (release.type, release.workpiece, release.time) == (
            "Release",
            event.workpiece,
            event.time,
        )
        assert release.x is not None
        assert release.y is not None
        region = site.region_at(release.x, release.y)
        assert region is not None
        assert region.kind == "exit"


@pytest.mark.parametrize("run", ["paper_shift", "demo_day"])
def test_the_drives_keep_their_speed_and_acceleration_limits(
    run: str, request: pytest.FixtureRequest
) -> None:
    simulation: Simulation = request.getfixturevalue(run)
    drives = simulation.scenario.cranes.kinematics
    dt = simulation.step_s
    for j in range(2):
        track = [
            (s.cranes[j].bridge_x_mm, s.cranes[j].trolley_y_mm, s.cranes[j].tip_z_mm)
            for s in simulation.snapshots
        ]
        for axis, drive in enumerate((drives.bridge, drives.trolley, drives.hoist)):
            values = [point[axis] for point in track]
            for before, now, after in zip(values, values[1:], values[2:], strict=False):
                assert abs(now - before) <= drive.max_speed_mm_s * dt + 1e-6
                assert abs(after - 2 * now + before) <= drive.max_accel_mm_s2 * dt * dt + 1e-6


def test_about_a_third_of_stationary_intervals_are_none_with_table_4_durations(
    paper_shift: Simulation,
) -> None:
    intervals = [i for i in paper_shift.truth.intervals if i.closed and i.cause != "parked"]
    labels = Counter(i.label for i in intervals)
    assert 0.25 <= labels["none"] / len(intervals) <= 0.45
    mean = {
        label: statistics.mean(i.duration_s for i in intervals if i.label == label)
        for label in ("grasp", "release", "none")
    }
    assert 45 <= mean["grasp"] <= 72  # Table 4: 59 s
    assert 32 <= mean["release"] <= 52  # 42 s
    assert 28 <= mean["none"] <= 50  # 38 s
    assert mean["grasp"] > mean["release"]


def test_one_crane_does_most_of_the_work_as_in_the_paper(paper_shift: Simulation) -> None:
    grasps = Counter(e.crane for e in paper_shift.truth.events if e.type == "Grasp")
    assert grasps["crane-1"] >= 3 * grasps["crane-2"] > 0  # Table 8: about nine times


def test_a_crane_reaches_into_a_furnace_only_through_a_fully_open_door(
    paper_shift: Simulation, site: Site
) -> None:
    door_of = {door.furnace: door for door in site.furnace_doors}
    reached_in = 0
    for snapshot in paper_shift.snapshots:
        opening = {d.door_id: d.open_fraction for d in snapshot.doors}
        for crane in snapshot.cranes:
            region = site.region_at(crane.bridge_x_mm, crane.trolley_y_mm)
            if region is None or region.kind != "furnace":
                continue
            door = door_of[region.name]
            assert door.left[0] <= crane.bridge_x_mm <= door.right[0]
            assert crane.tip_z_mm < door.height_mm
            assert opening[door.id] == 1.0
            reached_in += 1
    assert reached_in > 0
    assert all(d.open_fraction == 0.0 for d in paper_shift.snapshots[-1].doors)


def test_workpieces_leave_the_furnace_hot_and_cool_in_the_air(
    paper_shift: Simulation, site: Site
) -> None:
    hot_grasps = 0
    for event in paper_shift.truth.events:
        if event.type != "Grasp" or event.x is None or event.y is None:
            continue
        region = site.region_at(event.x, event.y)
        if region is None or region.kind != "furnace":
            continue
        hot_grasps += 1
        during = [
            w.temperature_c
            for w in paper_shift.truth.workpieces
            if w.workpiece == event.workpiece and w.time == event.time
        ]
        assert during
        assert 1100 <= during[0] <= 1280
    assert hot_grasps > 0
    history = defaultdict(list)
    for sample in paper_shift.truth.workpieces:
        history[sample.workpiece].append(sample)
    cooling_steps = 0
    for samples in history.values():
        for earlier, later in itertools.pairwise(samples):
            if earlier.state == later.state == "carried":  # out in the shop air
                assert later.temperature_c <= earlier.temperature_c
                cooling_steps += 1
    assert cooling_steps > 0
