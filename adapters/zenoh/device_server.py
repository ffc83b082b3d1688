"""Serving a cell's devices over Zenoh (``foldcell device-server``; README "Devices over
Zenoh"). The simulated cell is served this way so the Zenoh adapters meet a real peer in
another process; a driver for a real arm answers the same keys with the same payloads.

Every request is checked before anything moves:
- a payload that is not msgpack, not of the schema, or over the size cap gets an error
  reply (``bad_payload``) and the server goes on;
- a request past its deadline gets ``deadline_passed`` and is not executed (a motion must
  never start late);
- a command id seen before is executed once: a repeat waits for the first one's reply and
  gets the same reply.
Motions, captures and planning run one at a time, in arrival order (the simulator is one
world); ``stop`` and state reads have lanes of their own, so they never wait behind a
motion. Each command is logged with its id, outcome and time.

A motion's sender is watched: when the liveliness token of the controller that sent a
running motion disappears (its process died, or the network to it is cut: Zenoh drops it
after the lease), the arms of that motion are stopped. A motion from a controller already
gone is refused (``controller_gone``). An arm is never left moving for a controller that
can no longer stop it.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import zenoh

from adapters.zenoh import codec
from adapters.zenoh.codec import Body, PayloadError
from adapters.zenoh.keys import STATE_HZ, CellKeys
from domain.cell import Cell
from domain.errors import FoldcellError
from domain.jobs import Scenario
from domain.ports import Arm, ArmGroup, Camera, Planner, Workspace

_log = logging.getLogger(__name__)

RECENT_COMMANDS = 1024
STOP_RETRY_S = 5.0
"""How long the arms of a controller that left are stopped again while still moving."""
Handler = Callable[[Body], Body]


class ControllerGone(FoldcellError):
    """A motion whose sender has left the network: it would run with no one to stop it."""

    code = "controller_gone"


@dataclass(frozen=True)
class Route:
    """A queryable: its key, the lane it runs in, what it does, and what it is for the log."""

    key: str
    lane: str
    handle: Handler
    device: str
    moves: tuple[str, ...] = ()
    """The arms it moves: stopped if its sender goes during it."""


class RecentCommands:
    """The replies of the last ``size`` command ids, so a repeated id runs once."""

    def __init__(self, size: int = RECENT_COMMANDS) -> None:
        self._size = size
        self._lock = threading.Lock()
        self._replies: OrderedDict[str, Future[bytes]] = OrderedDict()

    def claim(self, command_id: str) -> tuple[Future[bytes], bool]:
        """The future of ``command_id``'s reply, and whether this call is the first (and so
        must run the command and set the future)."""
        with self._lock:
            known = self._replies.get(command_id)
            if known is not None:
                self._replies.move_to_end(command_id)
                return known, False
            future: Future[bytes] = Future()
            self._replies[command_id] = future
            while len(self._replies) > self._size:
                self._replies.popitem(last=False)
            return future, True


@dataclass
class DeviceServer:
    """Serves ``cell``'s devices on ``session`` under ``keys``; ``extra`` adds queryables
    (the simulated cell's ground truth, for evaluation), by key suffix under the cell."""

    session: zenoh.Session
    keys: CellKeys
    cell: Cell
    extra: Mapping[str, Handler] = field(default_factory=dict)
    commands: RecentCommands = field(default_factory=RecentCommands)
    served: int = 0

    def __post_init__(self) -> None:
        self._lanes: dict[str, ThreadPoolExecutor] = {}
        self._queryables: list[Any] = []
        self._tokens: list[Any] = []
        self._publishers: dict[str, Any] = {}
        self._stopping = threading.Event()
        self._state_thread: threading.Thread | None = None
        self._count_lock = threading.Lock()
        self._watch_lock = threading.Lock()
        self._gone: set[str] = set()
        self._motions: dict[str, str] = {}  # arm -> the controller whose motion it runs
        self._controller_sub: Any = None

    # -- lifetime ---------------------------------------------------------------------------

    def start(self) -> None:
        """Declare every queryable, then the liveliness tokens (a device is announced only
        once it can answer), then start publishing the arms' states."""
        self._controller_sub = self.session.liveliness().declare_subscriber(
            self.keys.controllers_all, self._on_controller, history=True)
        for route in self.routes():
            self._queryables.append(self.session.declare_queryable(
                route.key, partial(self._accept, route)))
        for role, name in self.devices():
            self._tokens.append(self.session.liveliness().declare_token(
                self.keys.alive(role, name)))
        for name in self.cell.arms:
            self._publishers[name] = self.session.declare_publisher(
                self.keys.arm(name, "state"))
        self._state_thread = threading.Thread(target=self._publish_states,
                                              name="arm-states", daemon=True)
        self._state_thread.start()
        _log.info("serving cell %s under %s: %s", self.cell.name, self.keys.root,
                  ", ".join(f"{r} {n}" for r, n in self.devices()))

    def close(self) -> None:
        """Withdraw the tokens first, so clients see the devices go before they stop
        answering; stop the arms; then drop everything else."""
        self._stopping.set()
        for token in self._tokens:
            token.undeclare()
        self.cell.stop_all()
        for queryable in self._queryables:
            queryable.undeclare()
        for publisher in self._publishers.values():
            publisher.undeclare()
        if self._controller_sub is not None:
            self._controller_sub.undeclare()
        if self._state_thread is not None:
            self._state_thread.join(2.0)
        for lane in self._lanes.values():
            lane.shutdown(wait=False, cancel_futures=True)

    def devices(self) -> list[tuple[str, str]]:
        """``(role, name)`` of every device served (their liveliness tokens)."""
        out = [("camera", n) for n in self.cell.cameras]
        out += [("arm", n) for n in self.cell.arms]
        if self.cell.planner is not None:
            out.append(("planner", "planner"))
        if self.cell.together is not None:
            out.append(("arms", "together"))
        if self.cell.workspace is not None:
            out.append(("workspace", "workspace"))
        if self.extra:
            out.append(("truth", "truth"))
        return out

    # -- what is served ---------------------------------------------------------------------

    def routes(self) -> list[Route]:
        k, cell = self.keys, self.cell
        routes: list[Route] = []
        for name, camera in cell.cameras.items():
            routes.append(Route(k.camera_capture(name), "main", partial(_capture, camera),
                                f"camera {name}"))
        for name, arm in cell.arms.items():
            device = f"arm {name}"
            routes += [
                Route(k.arm(name, "execute"), "main", partial(_execute, arm), device, (name,)),
                Route(k.arm(name, "gripper"), "main", partial(_gripper, arm), device, (name,)),
                Route(k.arm(name, "stop"), f"stop {name}", partial(_stop, arm), device),
                Route(k.arm(name, "state/get"), "read", partial(_state, arm), device),
            ]
        if cell.together is not None:
            routes.append(Route(k.execute_together, "main", partial(_together, cell.together),
                                "arms together", tuple(cell.arms)))
        if cell.planner is not None:
            planner = cell.planner
            routes += [
                Route(k.planner("plan"), "main", partial(_plan, planner), "planner"),
                Route(k.planner("cartesian"), "main", partial(_cartesian, planner), "planner"),
                Route(k.planner("check_together"), "main", partial(_check, planner),
                      "planner"),
            ]
        if cell.workspace is not None:
            routes += [
                Route(k.workspace("prepare"), "main", partial(_prepare, cell.workspace),
                      "workspace"),
                Route(k.workspace("reset"), "main", partial(_reset, cell.workspace),
                      "workspace"),
            ]
        for suffix, handle in self.extra.items():
            routes.append(Route(k.truth(suffix), "main", handle, "truth"))
        return routes

    # -- serving ----------------------------------------------------------------------------

    def _lane(self, name: str) -> ThreadPoolExecutor:
        if name not in self._lanes:
            self._lanes[name] = ThreadPoolExecutor(1, thread_name_prefix=f"lane-{name}")
        return self._lanes[name]

    def _accept(self, route: Route, query: zenoh.Query) -> None:
        """Runs on Zenoh's thread: check the envelope, then hand the work to its lane."""
        received = time.monotonic()
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            command_id, deadline, body, sender = codec.parse_request(payload)
        except PayloadError as exc:
            _log.warning("%s: refused a bad request (%d bytes): %s", route.key, len(payload),
                         exc.message)
            query.reply(query.key_expr, codec.error_reply(None, exc.code, exc.message))
            return
        if time.time() > deadline:
            _log.warning("%s id=%s: refused, its deadline passed", route.key, command_id)
            query.reply(query.key_expr, codec.error_reply(
                command_id, "deadline_passed", "the request arrived after its deadline"))
            return
        future, first = self.commands.claim(command_id)
        if not first:
            _log.info("%s id=%s: a repeat, answered with the first one's reply", route.key,
                      command_id)
            future.add_done_callback(lambda f: query.reply(query.key_expr, f.result()))
            return
        try:
            self._lane(route.lane).submit(self._run, route, query, command_id, body, sender,
                                          future, received)
        except RuntimeError:  # shutting down
            future.set_result(codec.error_reply(command_id, "device_closing",
                                                "the device server is shutting down"))
            query.reply(query.key_expr, future.result())

    def _run(self, route: Route, query: zenoh.Query, command_id: str, body: Body,
             sender: str | None, future: Future[bytes], received: float) -> None:
        outcome = "ok"
        try:
            with self._watched(route, sender):
                reply = codec.ok_reply(command_id, route.handle(body))
        except FoldcellError as exc:
            outcome = exc.code
            reply = codec.error_reply(command_id, exc.code, exc.message)
        except Exception as exc:
            outcome = "device_error"
            _log.exception("%s id=%s failed", route.key, command_id)
            reply = codec.error_reply(command_id, "device_error", f"{type(exc).__name__}: {exc}")
        future.set_result(reply)
        query.reply(query.key_expr, reply)
        with self._count_lock:
            self.served += 1
        _log.info("%s id=%s %s: %s in %.3f s", route.device, command_id,
                  route.key.rsplit("/", 1)[-1], outcome, time.monotonic() - received)

    # -- the senders of motions -------------------------------------------------------------

    @contextlib.contextmanager
    def _watched(self, route: Route, sender: str | None) -> Iterator[None]:
        """Run a motion of ``sender``'s as watched: its arms are stopped if ``sender``'s
        token goes before it ends."""
        if not route.moves or sender is None:
            yield
            return
        with self._watch_lock:
            if sender in self._gone:
                raise ControllerGone(f"the controller {sender} that sent this motion has left")
            for arm in route.moves:
                self._motions[arm] = sender
        try:
            yield
        finally:
            with self._watch_lock:
                for arm in route.moves:
                    if self._motions.get(arm) == sender:
                        del self._motions[arm]

    def _on_controller(self, sample: zenoh.Sample) -> None:
        controller = self.keys.parse_controller(str(sample.key_expr))
        if controller is None or sample.kind == zenoh.SampleKind.PUT:
            return
        with self._watch_lock:
            self._gone.add(controller)
        _log.info("controller %s left", controller)
        threading.Thread(target=self._stop_motions_of, args=(controller,),
                         name="controller-left", daemon=True).start()

    def _stop_motions_of(self, controller: str) -> None:
        """Stop every arm whose motion ``controller`` sent, until none is left running.

        A motion that started a moment before its stop (it clears the arm's stop flag as it
        begins) is stopped again on the next round."""
        stopped: set[str] = set()
        end = time.monotonic() + STOP_RETRY_S
        while True:
            with self._watch_lock:
                arms = [a for a, c in self._motions.items() if c == controller]
            if not arms or time.monotonic() > end:
                break
            for name in arms:
                self.cell.arms[name].stop()
                if name not in stopped:
                    stopped.add(name)
                    _log.warning("arm %s stopped: the controller %s of its motion left", name,
                                 controller)
            time.sleep(0.02)
        if arms:
            _log.error("arms %s still run the motion of controller %s after %.0f s of stops",
                       ", ".join(arms), controller, STOP_RETRY_S)

    def _publish_states(self) -> None:
        period = 1.0 / STATE_HZ
        while not self._stopping.wait(period):
            for name, arm in self.cell.arms.items():
                try:
                    state = codec.arm_state_to(arm.state())
                    self._publishers[name].put(codec.pack(state))
                except Exception as exc:  # a closing simulator: the next round says again
                    _log.debug("arm %s state not published: %s", name, exc)


def _capture(camera: Camera, body: Body) -> Body:
    return codec.frame_to(camera.capture())


def _execute(arm: Arm, body: Body) -> Body:
    trajectory = codec.trajectory_from(codec.field(body, "trajectory", dict))
    return codec.execution_to(arm.execute(trajectory))


def _gripper(arm: Arm, body: Body) -> Body:
    action = codec.field(body, "action", str)
    if action == "open":
        arm.open_gripper()
        return {}
    if action == "close":
        return codec.grasp_to(arm.close_gripper())
    raise PayloadError(f"gripper action must be 'open' or 'close', not {action!r}")


def _stop(arm: Arm, body: Body) -> Body:
    arm.stop()
    return {}


def _state(arm: Arm, body: Body) -> Body:
    return codec.arm_state_to(arm.state())


def _together(group: ArmGroup, body: Body) -> Body:
    done = group.execute_together(_trajectories(body))
    return {"executions": {n: codec.execution_to(e) for n, e in done.items()}}


def _plan(planner: Planner, body: Body) -> Body:
    goal = codec.pose_from(codec.field(body, "goal", dict))
    return codec.trajectory_to(planner.plan(codec.field(body, "arm", str), goal))


def _cartesian(planner: Planner, body: Body) -> Body:
    return codec.trajectory_to(
        planner.cartesian(codec.field(body, "arm", str), _waypoints(body), _start(body),
                          free=_free(body)))


def _check(planner: Planner, body: Body) -> Body:
    planner.check_together(_trajectories(body))
    return {}


def _prepare(workspace: Workspace, body: Body) -> Body:
    workspace.prepare(_scenario(body), _strings(body, "garments"), _seed(body))
    return {}


def _reset(workspace: Workspace, body: Body) -> Body:
    workspace.reset()
    return {}


def _trajectories(body: Body) -> dict[str, Any]:
    out = codec.field(body, "trajectories", dict)
    return {str(n): codec.trajectory_from(t) if isinstance(t, dict) else _bad(n)
            for n, t in out.items()}


def _bad(name: object) -> Any:
    raise PayloadError(f"trajectory of {name!r} must be a map")


def _waypoints(body: Body) -> list[Any]:
    return [codec.pose_from(p) if isinstance(p, dict) else _bad("waypoint")
            for p in codec.field(body, "waypoints", list)]


def _start(body: Body) -> list[float] | None:
    if body.get("start") is None:
        return None
    values = codec.field(body, "start", list)
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        raise PayloadError("start must be joint radians")
    return [float(v) for v in values]


def _free(body: Body) -> bool:
    """``free`` is optional: a client from before it was added times every path as a carry."""
    if body.get("free") is None:
        return False
    return bool(codec.field(body, "free", bool))


def _scenario(body: Body) -> Scenario:
    value = codec.field(body, "scenario", str)
    try:
        return Scenario(value)
    except ValueError:
        raise PayloadError(f"unknown scenario {value!r}") from None


def _strings(body: Body, key: str) -> list[str]:
    values = codec.field(body, key, list)
    if not all(isinstance(v, str) for v in values):
        raise PayloadError(f"{key} must be strings")
    return [str(v) for v in values]


def _seed(body: Body) -> int | None:
    if body.get("seed") is None:
        return None
    value = codec.field(body, "seed", int)
    if not 0 <= value < 2**31:
        raise PayloadError("seed must be 0 to 2**31 - 1")
    return int(value)
