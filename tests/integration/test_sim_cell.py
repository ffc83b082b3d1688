"""The simulated cell end to end: seeded scenes, honest sensors, ground truth, grasps."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from adapters.sim.camera import XTION_640, XTION_HEIGHT, XTION_WIDTH
from adapters.sim.cell import WRIST_FORCE_NM, WRIST_JOINT, WRIST_SPEED_RAD_S, SimCell
from adapters.sim.config import SimConfig
from adapters.sim.grip_torsion import patch_turn
from adapters.sim.ground_truth import project
from adapters.sim.world import GRIPPER_DOWN, PANDA_HAND_LINK
from domain.errors import InvalidInput
from domain.garments import GarmentCategory
from domain.geometry import Pose
from domain.jobs import Scenario
from domain.perception.projection import world_to_pixels
from domain.planning.look_down import look_at_garment


@pytest.fixture
def sim() -> Iterator[SimCell]:
    with SimCell(SimConfig(seed=7)) as cell:
        yield cell


@pytest.fixture
def hanging_sim() -> Iterator[SimCell]:
    """The cell with the hanging data set's coarser cloth (``--mesh-vertices 300``): a step
    costs a fifth of the default's, and hanging a garment is most of such a test."""
    with SimCell(SimConfig(seed=7), mesh_vertices=300) as cell:
        yield cell


def test_the_same_seed_gives_identical_rgb_and_depth():
    frames = []
    for _ in range(2):
        with SimCell(SimConfig(seed=3)) as cell:
            cell.workspace.prepare(Scenario.SPREAD, ["tshirt"], 11)
            frames.append(cell.cameras["top"].capture())
    a, b = frames
    assert np.array_equal(a.rgb, b.rgb)
    assert np.array_equal(a.depth, b.depth, equal_nan=True)


@pytest.mark.parametrize("category", ["towel", "shorts", "pants", "tshirt", "shirt"])
def test_every_landmark_projects_inside_the_garment_mask(sim, category):
    sim.workspace.prepare(Scenario.SPREAD, [category], 5)
    frame, mask = sim.truth.capture_with_mask("top")
    assert mask.sum() > 1000
    for name, (x, y) in sim.truth.landmarks_image(frame).items():
        col, row = round(x), round(y)
        assert 0 <= row < mask.shape[0]
        assert 0 <= col < mask.shape[1], name
        # A landmark sits on the outline: within two pixels of a garment pixel.
        window = mask[max(0, row - 2):row + 3, max(0, col - 2):col + 3]
        assert window.any(), f"{category} {name} at ({x:.1f}, {y:.1f}) is off the garment"


def test_a_gripper_closed_on_a_towel_corner_lifts_it(sim):
    sim.workspace.prepare(Scenario.SPREAD, ["towel"], 2)
    corners = sim.truth.landmarks_world()
    reachable = min(corners.values(), key=lambda c: abs(c[0] - 0.25) + abs(c[1] - 0.0))
    name = next(n for n, c in corners.items() if c is reachable)
    arm, planner = sim.arms["right"], sim.planner
    x, y = float(reachable[0]), float(reachable[1])
    assert arm.execute(planner.plan("right", Pose((x, y, 0.08), GRIPPER_DOWN))).completed
    assert arm.execute(planner.cartesian("right", [Pose((x, y, 0.01), GRIPPER_DOWN)])).completed
    assert arm.close_gripper().holding
    assert arm.execute(planner.cartesian("right", [Pose((x, y, 0.25), GRIPPER_DOWN)])).completed
    sim.world.step(120)
    tcp = np.array(arm.state().tcp.position)
    corner = sim.truth.landmarks_world()[name]
    assert np.linalg.norm(corner - tcp) < 0.02
    arm.open_gripper()
    sim.world.step(240)
    assert sim.truth.landmarks_world()[name][2] < 0.05  # released, it falls back


def test_a_gripper_closing_beside_the_cloths_vertex_holds_it_on_the_fingers_line(sim):
    # The mesh's vertices are 3.5 cm apart; fingers closing 1.2 cm in from a corner pinch
    # the cloth there, and carry it there, not 1.2 cm off (which a fold would turn into a
    # layer landing 2.4 cm short of its mirror image).
    sim.workspace.prepare(Scenario.SPREAD, ["towel"], 2)
    corners = sim.truth.landmarks_world()
    reachable = min(corners.values(), key=lambda c: abs(c[0] - 0.25) + abs(c[1] - 0.0))
    name = next(n for n, c in corners.items() if c is reachable)
    centre = np.mean(list(corners.values()), axis=0)
    inward = (centre - reachable)[:2] / np.linalg.norm((centre - reachable)[:2])
    x, y = (reachable[:2] + 0.012 * inward).tolist()
    arm, planner = sim.arms["right"], sim.planner
    assert arm.execute(planner.plan("right", Pose((x, y, 0.08), GRIPPER_DOWN))).completed
    assert arm.execute(planner.cartesian("right", [Pose((x, y, 0.01), GRIPPER_DOWN)])).completed
    assert np.linalg.norm(sim.truth.landmarks_world()[name][:2] - (x, y)) > 0.01
    assert arm.close_gripper().holding
    assert np.linalg.norm(sim.truth.landmarks_world()[name][:2] - (x, y)) < 0.003
    assert arm.execute(planner.cartesian("right", [Pose((x, y, 0.2), GRIPPER_DOWN),
                                                   Pose((x - 0.2, y, 0.2), GRIPPER_DOWN)])
                       ).completed
    sim.world.step(120)
    tcp = np.array(arm.state().tcp.position)
    assert np.linalg.norm(sim.truth.landmarks_world()[name][:2] - tcp[:2]) < 0.006
    arm.open_gripper()


def test_a_hanging_garment_hangs_from_the_gripper_in_view_of_the_hanging_camera(sim):
    sim.workspace.prepare(Scenario.HANGING, ["tshirt"], 4)
    held = sim.truth.grasped_point()
    assert held is not None
    arm, point = held
    tcp = np.array(sim.arms[arm].state().tcp.position)
    assert np.linalg.norm(point - tcp) < 0.03
    verts = sim.workspace.garments[0].vertices(sim.world)
    assert verts[:, 2].max() - verts[:, 2].min() > 0.3  # it hangs, not lies
    frame, mask = sim.truth.capture_with_mask("hanging")
    assert mask.sum() > 2000
    x, y = project(frame, point)
    assert 0 <= x < 640
    assert 0 <= y < 480


def test_a_garment_hung_by_its_lowest_point_is_held_where_it_hung_lowest(hanging_sim):
    sim = hanging_sim
    rng_state = np.random.default_rng(13).bit_generator.state
    sim.workspace.hang(GarmentCategory.SHORTS, np.random.default_rng(13), by_lowest=False)
    verts = sim.workspace.garments[0].vertices(sim.world)
    # The lowest few, lowest first: the very lowest may lie where no gripper reaches it
    # laid flat (here it does not), and the next is taken.
    lowest = [int(v) for v in np.argsort(verts[:, 2])[:5]]
    again = np.random.default_rng()
    again.bit_generator.state = rng_state
    sim.workspace.hang(GarmentCategory.SHORTS, again, by_lowest=True)
    assert sim.truth.held_by_lowest_point()
    arm, vertex = sim.workspace.grasped
    assert vertex in lowest
    held = sim.truth.grasped_point()
    assert held is not None
    assert np.linalg.norm(held[1] - np.array(sim.arms[arm].state().tcp.position)) < 0.03
    hanging = sim.workspace.garments[0].vertices(sim.world)
    assert hanging[:, 2].min() > 0.05  # a pair of shorts clears the table


def test_a_pile_is_laid_out_pinned_and_a_pile_of_one_is_refused(sim):
    sim.workspace.prepare(Scenario.PILE, ["towel", "shorts"], 1)
    assert [g.category.value for g in sim.workspace.garments] == ["towel", "shorts"]
    assert sim.workspace.pile is not None
    assert sim.workspace.pile.pinned
    with pytest.raises(InvalidInput, match="2 to 5"):
        sim.workspace.prepare(Scenario.PILE, ["towel"], 1)
    assert sim.workspace.pile is None  # the earlier heap was cleared first


def test_the_cell_offers_its_ports_and_they_are_alive(sim):
    cell = sim.cell()
    assert set(cell.cameras) == {"top", "hanging", "left-wrist", "right-wrist"}
    assert set(cell.arms) == {"left", "right"}
    assert all(d.alive for d in cell.devices())
    frame = cell.camera("left-wrist").capture()
    assert frame.rgb.shape == (480, 640, 3)


SHARED_TSHIRT = (Path(__file__).resolve().parents[3] / "shared" / "data" / "meshes"
                 / "softgym_T-shirt_onelayer.obj")


@pytest.mark.skipif(not SHARED_TSHIRT.is_file(),
                    reason=f"the real T-shirt mesh is not at {SHARED_TSHIRT}")
def test_the_real_tshirt_mesh_can_stand_in_for_sampled_tshirts():
    with SimCell(SimConfig(seed=1), tshirt_mesh=SHARED_TSHIRT) as cell:
        cell.workspace.prepare(Scenario.SPREAD, ["tshirt"], 3)
        garment = cell.workspace.garments[0]
        assert 450 < len(garment.mesh.vertices) < 560  # decimated from 3729
        frame, mask = cell.truth.capture_with_mask("top")
        assert mask.sum() > 5000
        landmarks = cell.truth.landmarks_image(frame)
        assert len(landmarks) == 10


def test_a_hanging_garment_turns_with_the_wrist_and_keeps_its_shape_in_the_hands_frame(
        hanging_sim):
    """What the views of thesis §6.1 rest on: turned by the wrist, the held garment turns
    with the hand (a point anchor alone lets it spin), so that its views agree once put in
    the hand's frame."""
    sim = hanging_sim
    sim.workspace.hang(GarmentCategory.TOWEL, np.random.default_rng(3), by_lowest=False)
    held = sim.truth.grasped_point()
    assert held is not None
    cid, body = sim.world.cid, sim.world.arms[held[0]]
    cloth = sim.world.cloths[0]

    def hand() -> tuple[np.ndarray, np.ndarray]:
        state = p.getLinkState(body, PANDA_HAND_LINK, computeForwardKinematics=True,
                               physicsClientId=cid)
        return np.array(state[4]), np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)

    sim.world.step(480)
    position, start_rotation = hand()
    assert start_rotation[2, 2] < -0.99  # pointing down: the last joint turns about the vertical
    before_world = sim.world.cloth_vertices(cloth) - position
    before_hand = before_world @ start_rotation
    start = p.getJointState(body, WRIST_JOINT, physicsClientId=cid)[0]
    quarter = -math.pi / 2 if start > 0 else math.pi / 2  # away from the joint's limit
    p.setJointMotorControl2(body, WRIST_JOINT, p.POSITION_CONTROL,
                            targetPosition=start + quarter, force=WRIST_FORCE_NM,
                            maxVelocity=WRIST_SPEED_RAD_S, physicsClientId=cid)
    sim.world.step(480)
    turns, moved = [], []
    for _ in range(8):  # the towel still twists to and fro about the grip: look at it a while
        sim.world.step(120)
        position, rotation = hand()
        after_world = sim.world.cloth_vertices(cloth) - position
        turns.append(math.degrees(patch_turn(before_world[:, :2], after_world[:, :2])))
        moved.append(np.sqrt((((after_world @ rotation) - before_hand) ** 2).sum(axis=1).mean()))
    turn = rotation @ start_rotation.T
    hand_turn = math.degrees(math.atan2(turn[1, 0], turn[0, 0]))
    assert abs(abs(hand_turn) - 90.0) < 5.0
    # Seen from above, the garment turned as the hand did (a quarter turn), and in the hand's
    # frame it hangs within a few centimetres of where it did.
    assert abs(float(np.mean(turns)) - hand_turn) < 15.0
    assert float(np.median(moved)) < 0.04


def test_a_wrist_camera_looks_straight_down_at_the_garment_past_its_fingers(sim):
    sim.workspace.prepare(Scenario.SPREAD, ["shorts"], 2017)
    xy = sim.workspace.garments[0].vertices(sim.world)[:, :2]
    view = look_at_garment(xy, XTION_640, (XTION_WIDTH, XTION_HEIGHT))
    camera = sim.look_down("right", view)
    assert camera == "right-wrist"
    frame, seg = sim.cameras[camera].capture_with_segmentation()
    pose = frame.camera_to_world
    np.testing.assert_allclose(pose, view.camera_to_world(), atol=0.01)
    assert pose[2, 2] == pytest.approx(-1.0, abs=1e-3)  # the optical axis points down
    assert pose[2, 3] == pytest.approx(0.8, abs=0.01)
    # The whole garment is in view, with table around it.
    on_table = world_to_pixels(np.column_stack([xy, np.zeros(len(xy))]), frame.intrinsics,
                               pose)
    assert (on_table.min(axis=0) > 10).all()
    assert (on_table.max(axis=0) < [630, 470]).all()
    assert not np.isin(seg.body, list(sim.world.arms.values())).any()  # no gripper in view
    garment = np.isin(seg.body, sim.world.cloths)
    assert garment.mean() > 0.1
    depth = frame.depth[garment]
    assert np.nanmedian(depth) == pytest.approx(0.8, abs=0.02)
