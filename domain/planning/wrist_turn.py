"""Turning a hanging garment in front of the stationary camera with the holding wrist, and
the regrasp of its lowest point by the free arm (thesis §6.1, §4.3).

The views are tool poses turned about the vertical through the tool centre point, from
``-limit`` to ``+limit`` in ``step`` increments relative to where the tool points now: the
planner turns them into joints (with the tool pointing down, the last joint alone). The thesis
turned the garment in 10° steps through a full circle (36 views); a Panda's last joint turns
±166°, which leaves 34.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput
from domain.frames import Transform
from domain.geometry import Pose, Quaternion, Vector3, yawed
from domain.motion import Trajectory

REGRASP_ABOVE_M = 0.015
"""The free gripper closes this far above the lowest point: on the fabric, not under it."""
REGRASP_STANDOFF_M = 0.12
"""The free gripper comes in horizontally from this far out, level with where it closes."""


def view_yaws(step_deg: float, limit_deg: float,
              reach: tuple[float, float] = (-math.inf, math.inf)) -> list[float]:
    """The turns (rad) relative to the tool's present yaw at which the camera looks, every
    ``step_deg`` over at most 2 ``limit_deg`` (thesis §6.1: 10° steps): from ``-limit_deg``
    to ``+limit_deg`` where the wrist can turn that far each way, else shifted into
    ``reach`` (rad, how far the wrist turns each way from where it is), as near the
    present yaw as it allows."""
    if not 0.0 < step_deg <= 180.0 or not 0.0 <= limit_deg < 180.0:
        raise InvalidInput("the wrist turns in steps of (0, 180]° within ±[0, 180)°")
    lo, hi = reach
    if not lo <= 0.0 <= hi:
        raise InvalidInput("the wrist's reach must hold where it is now")
    step, limit = math.radians(step_deg), math.radians(limit_deg)
    span = min(2.0 * limit, hi - lo)
    centre = min(max(0.0, lo + span / 2), hi - span / 2)
    n = math.floor(span / step + 1e-9)
    start = centre - n * step / 2 if span == 2.0 * limit else centre - span / 2
    return [start + k * step for k in range(n + 1)]


def turned(pose: Pose, yaw: float) -> Pose:
    """``pose`` turned by ``yaw`` (rad) about the vertical through its own position: one view
    of thesis §6.1's rotation in front of the stationary sensor."""
    return Pose(pose.position, yawed(pose.orientation, yaw))


def turn_path(pose: Pose, start_yaw: float, end_yaw: float, step_rad: float) -> list[Pose]:
    """The poses from ``pose`` turned by ``start_yaw`` to it turned by ``end_yaw``, no two
    neighbours more than ``step_rad`` apart (a planner interpolates a turn the short way):
    the wrist's way between two of thesis §6.1's views."""
    n = max(1, math.ceil(abs(end_yaw - start_yaw) / step_rad - 1e-9))
    return [turned(pose, start_yaw + (end_yaw - start_yaw) * k / n) for k in range(1, n + 1)]


def paced(trajectory: Trajectory, turn_rad: float, max_rate_rad_s: float,
          dwell_s: float) -> Trajectory:
    """``trajectory`` slowed so that the tool turns ``turn_rad`` no faster than
    ``max_rate_rad_s``, then held where it ends for ``dwell_s``: a garment turned fast swings
    and keeps swinging (thesis §6.1 rotates the garment slowly; the simulated Panda's 1 rad/s
    and 0.25 s settle gave 2 cm RMS in the hand's frame)."""
    if max_rate_rad_s <= 0.0 or dwell_s < 0.0:
        raise InvalidInput("the wrist's rate must be positive and its dwell not negative")
    times = np.asarray(trajectory.times, dtype=np.float64)
    positions = np.asarray(trajectory.positions, dtype=np.float64)
    duration = float(times[-1] - times[0])
    wanted = abs(turn_rad) / max_rate_rad_s
    if len(times) == 1:
        # A single waypoint is reached from where the arm stands: give it the time to turn.
        times = np.array([times[0] + max(wanted, 1e-3)])
    elif duration < wanted:
        times = times[0] + (times - times[0]) * (wanted / max(duration, 1e-9))
    if dwell_s > 0.0:
        times = np.append(times, times[-1] + dwell_s)
        positions = np.vstack([positions, positions[-1]])
    return Trajectory(trajectory.arm, trajectory.joint_names, positions, times)


def yaw_between(reference: Pose, pose: Pose) -> float:
    """How far (rad, in (-π, π]) ``pose``'s orientation is turned about the vertical from
    ``reference``'s: the wrist angle of thesis §6.1, read from the tool's pose."""
    turn = pose_matrix(pose)[:3, :3] @ pose_matrix(reference)[:3, :3].T
    return math.atan2(float(turn[1, 0]), float(turn[0, 0]))


def pose_matrix(pose: Pose) -> Transform:
    """``pose`` as a (4, 4) transform of its frame into the world's (the tool's pose that
    places a view's camera in the garment's frame, thesis §6.1)."""
    x, y, z, w = pose.orientation
    out: Transform = np.eye(4)
    out[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                   [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                   [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    out[:3, 3] = pose.position
    return out


def matrix_quaternion(rotation: npt.ArrayLike) -> Quaternion:
    """The unit quaternion (x, y, z, w) of a (3, 3) rotation matrix (Shepperd's method), for
    the grasp orientations of thesis §4.3's regrasp."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = float(np.trace(m))
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4)
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        v = [0.0, 0.0, 0.0]
        v[i] = s / 4
        v[j] = (m[j, i] + m[i, j]) / s
        v[k] = (m[k, i] + m[i, k]) / s
        q = (v[0], v[1], v[2], (m[k, j] - m[j, k]) / s)
    norm = math.sqrt(sum(c * c for c in q))
    return (float(q[0] / norm), float(q[1] / norm), float(q[2] / norm), float(q[3] / norm))


def grasp_orientation(approach: npt.ArrayLike, closing: npt.ArrayLike) -> Quaternion:
    """The tool pointing along ``approach`` (its z axis) with its fingers closing along
    ``closing`` (its y axis; made perpendicular to ``approach``): one approach direction of
    thesis §3.9, for the regrasp of §4.3."""
    z = np.asarray(approach, dtype=np.float64)
    y = np.asarray(closing, dtype=np.float64)
    if np.linalg.norm(z) < 1e-9:
        raise InvalidInput("a grasp needs a direction to come in along")
    z = z / np.linalg.norm(z)
    y = y - z * float(y @ z)
    if np.linalg.norm(y) < 1e-9:
        raise InvalidInput("the fingers cannot close along the direction they come in")
    y = y / np.linalg.norm(y)
    return matrix_quaternion(np.column_stack([np.cross(y, z), y, z]))


def regrasp_poses(lowest: Vector3, from_side: float) -> list[tuple[Pose, Pose]]:
    """The free arm's (approach, grasp) poses on the ``lowest`` point (world m) of a hanging
    garment, best first (thesis §3.9: several approach directions make planning succeed
    more often): from the robot (+y) leaning 45° down, then level from the arm's own side
    (x's sign ``from_side``), then leaning down from there, then level from the robot. The
    fingers close across the approach, horizontally where it leans and vertically where it
    is level from the side: they close on the tip of the lowest point whatever way the
    fabric there faces (thesis §4.3, Fig. 4.2 b)."""
    if from_side == 0.0:
        raise InvalidInput("the free arm comes in from one side: x > 0 or x < 0")
    inward = -math.copysign(1.0, from_side)
    ways = [((0.0, 1.0, -1.0), (1.0, 0.0, 0.0)), ((inward, 0.0, 0.0), (0.0, 0.0, 1.0)),
            ((inward, 0.0, -1.0), (0.0, 1.0, 0.0)), ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0))]
    grasp = np.array([lowest[0], lowest[1], lowest[2] + REGRASP_ABOVE_M])
    out = []
    for approach, closing in ways:
        q = grasp_orientation(approach, closing)
        d = np.asarray(approach) / np.linalg.norm(approach)
        start = grasp - d * REGRASP_STANDOFF_M
        out.append((Pose((float(start[0]), float(start[1]), float(start[2])), q),
                    Pose((float(grasp[0]), float(grasp[1]), float(grasp[2])), q)))
    return out


LIFT_BELOW_M = 0.10
LIFT_ASIDE_M = 0.20
"""After the regrasp the new holder lifts the point it holds to this far under the first
holder's tool and this far to its own side, before the first one lets go."""


def lifted(held: Pose, reference: Pose, side: float) -> Pose:
    """Where the new holder takes the garment's lowest point before the first holder lets go
    (thesis §4.3, Fig. 4.2 b): up near the height it hangs from, beside the first holder's
    tool on the new holder's side (x's sign ``side``). Let go of from there, the rest of the
    garment falls a little way and hangs clear of the table (measured in the simulator:
    let go of with the lowest point held half a metre up, the cloth struck the table, sank
    through it and dragged the new holder's hand under it)."""
    x, _, z = reference.position
    return Pose((x + math.copysign(LIFT_ASIDE_M, side if side else 1.0), held.position[1],
                 max(held.position[2], z - LIFT_BELOW_M)), held.orientation)


def parked(rest: Pose) -> Pose:
    """Where an arm waits out of the way of a garment the other arm holds after the regrasp
    of thesis §4.3: the other arm's rest pose ``rest`` mirrored across the plane x = 0, its
    orientation kept. That is the other arm's own rest pose on a cell like CloPeMa's and the
    simulated one: two alike arms facing the same way, their bases symmetric about x = 0,
    each resting straight above its base. (A cell built otherwise needs its own pose.)"""
    x, y, z = rest.position
    return Pose((-x, y, z), rest.orientation)
