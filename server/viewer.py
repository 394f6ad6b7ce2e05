"""The browser viewer (Viser): robot, scene, the selected plan with play/pause and a time slider,
the end-effector path, joint plots, and the optimizer's iterates live while a plan is solved."""

from __future__ import annotations

import hashlib
import hmac
import http
import http.cookies
import logging
import secrets
import threading
import time
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import numpy as np
import trimesh
import viser
import viser.uplot as uplot
import yourdfpy
from armopt_server.registry import RobotRegistry
from armopt_server.store import PlanStore, open_store
from viser.extras import ViserUrdf

import armopt
from armopt.timing import TimedTrajectory

logger = logging.getLogger("armopt.server.viewer")

_COLORS = ["#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4", "#f032e6", "#bfef45", "#469990"]
_OBSTACLE_RGB = (120, 140, 170)
_ATTACHED_RGB = (230, 140, 40)  # objects held by the robot


#: Planning groups other than the registered one (a plan request's ``joint_names``/``fixed_joints``)
#: the viewer keeps loaded, the most recently shown; older ones are loaded again when shown.
VIEWER_GROUPS = 8
#: The cookie that carries the viewer's proof of the token once a browser opened ``/?token=...``.
TOKEN_COOKIE = "armopt_viewer"


def _cookie_value(token: str) -> str:
    """What the cookie holds: an HMAC of the token (the token itself never sits in a cookie)."""
    return hmac.new(token.encode(), b"armopt-viewer", hashlib.sha256).hexdigest()


def authorized(path: str, headers, token: str) -> tuple[bool, bool]:
    """Whether a viewer request (its ``path`` with query, its headers) carries the token: as
    ``?token=``, as ``Authorization: Bearer``, or as the cookie set after a ``?token=`` visit.
    Returns (authorized, by the query parameter)."""
    offered = parse_qs(urlsplit(path).query).get("token", [None])[-1]
    if offered is not None and secrets.compare_digest(offered.encode("utf-8", "surrogateescape"), token.encode()):
        return True, True
    bearer = headers.get("Authorization")
    if bearer is not None and secrets.compare_digest(bearer.encode("utf-8", "surrogateescape"), f"Bearer {token}".encode()):
        return True, False
    cookies = http.cookies.SimpleCookie()
    try:
        cookies.load(headers.get("Cookie", ""))
    except http.cookies.CookieError:
        return False, False
    morsel = cookies.get(TOKEN_COOKIE)
    return morsel is not None and secrets.compare_digest(morsel.value.encode(), _cookie_value(token).encode()), False


def gate_viser(token: str) -> None:
    """Make every Viser server this process starts refuse, with a 401, each HTTP request and
    websocket handshake that does not carry ``token`` (see :func:`authorized`).

    Viser has no authentication hook; it serves its page and its websocket from one
    ``websockets.asyncio.server.serve`` call, whose ``process_request`` sees every request before
    anything is sent. This wraps that function (the viewer runs in a process of its own, so nothing
    else is affected): the page opened as ``/?token=<ARMOPT_TOKEN>`` gets an HttpOnly cookie, which
    the browser then sends with the page's files and its websocket handshake.
    """
    import websockets.asyncio.server as ws_server

    original = getattr(ws_server.serve, "_armopt_original", ws_server.serve)
    cookie = f"{TOKEN_COOKIE}={_cookie_value(token)}; HttpOnly; SameSite=Strict; Path=/"

    def serve(handler, *args, process_request=None, **kwargs):
        def gate(connection, request):
            ok, by_query = authorized(request.path, request.headers, token)
            if not ok:
                return connection.respond(
                    http.HTTPStatus.UNAUTHORIZED, "the armopt viewer needs the service's token: open it as /?token=<ARMOPT_TOKEN>\n"
                )
            response = process_request(connection, request) if process_request is not None else None
            if by_query and response is not None:
                response.headers["Set-Cookie"] = cookie
            return response

        return original(handler, *args, process_request=gate, **kwargs)

    serve._armopt_original = original  # type: ignore[attr-defined]  # marks the wrapper: a second call wraps the original
    ws_server.serve = serve  # type: ignore[misc, assignment]  # websockets' serve is a class; the wrapper forwards to it


class Viewer:
    """A Viser server showing plans from ``store`` for robots from ``registry``; with ``token``,
    only to clients that carry it (:func:`gate_viser`)."""

    def __init__(self, host: str, port: int, registry: RobotRegistry, store: PlanStore, token: str | None = None):
        self.registry, self.store = registry, store
        if token:
            gate_viser(token)
        self.server = viser.ViserServer(host=host, port=port, label="armopt", verbose=False)
        self.port = self.server.get_port()  # Viser takes the next free port if this one is in use
        if self.port != port:
            logger.warning("viewer port %d is in use; the viewer is on port %d", port, self.port)
        self._lock = threading.RLock()
        self._urdfs: dict[str, tuple[ViserUrdf, armopt.Robot, list[str]]] = {}
        self._nodes: dict[str, viser.SceneNodeHandle] = {}
        self._plots: list = []
        self._traj: TimedTrajectory | None = None
        self._robot_id: str | None = None
        self._group: tuple[str, armopt.Robot] | None = None  # the shown plan's robot id and planning group
        self._groups: dict[tuple, armopt.Robot] = {}
        self.plan_id: str | None = None
        self.live_iteration: int | None = None
        self.progress_messages = 0
        self._stop = threading.Event()
        cam = self.server.initial_camera
        cam.position, cam.look_at = (1.55, -1.35, 1.05), (0.35, 0.0, 0.35)
        self.server.scene.add_grid("/grid", width=3.0, height=3.0, cell_size=0.1, plane="xy")
        gui = self.server.gui
        gui.add_markdown("**armopt** — trajectory optimization")
        self.plan_dropdown = gui.add_dropdown("plan", ["(none)"], initial_value="(none)")
        self.follow = gui.add_checkbox("follow latest", True)
        self.play = gui.add_checkbox("play", True)
        self.speed = gui.add_slider("speed", 0.1, 2.0, 0.1, 1.0)
        self.time_slider = gui.add_slider("time [s]", 0.0, 1.0, 0.01, 0.0)
        self.status = gui.add_markdown("no plan yet")
        self.live = gui.add_markdown("")
        self.plan_dropdown.on_update(lambda _: self._select_from_dropdown())
        self.time_slider.on_update(lambda _: self._set_time(self.time_slider.value))
        self.refresh_list()
        self._thread = threading.Thread(target=self._animate, name="armopt-viewer", daemon=True)
        self._thread.start()

    # ----------------------------------------------------------------- plans
    def refresh_list(self) -> None:
        items, _ = self.store.list(50, 0)
        ids = [i["id"] for i in items] or ["(none)"]
        with self._lock:
            self.plan_dropdown.options = ids

    def new_plan(self, plan_id: str) -> None:
        self.refresh_list()
        if self.follow.value or self.plan_id is None:
            self.show(plan_id)

    def show(self, plan_id: str) -> bool:
        record = self.store.get(plan_id)
        if record is None:
            return False
        with self._lock:
            robot = self._group_for(record["robot"], record["request"])
            self._group = (record["robot"], robot)
            self._scene(record["request"].get("obstacles", []))
            self._attached(robot, record["request"].get("attached", []))
            self.plan_id = plan_id
            if plan_id in self.plan_dropdown.options:
                self.plan_dropdown.value = plan_id  # type: ignore[misc]  # viser defines value's setter apart from its getter: mypy sees it read-only
            result = armopt.schema.load(armopt.PlanResult, record)
            self._traj = result.trajectory
            if result.waypoints is not None:
                self._path(robot, result.trajectory, result.waypoints)
            if self._traj is not None:
                self.time_slider.max = max(self._traj.duration, 0.01)
                self._plots_for(self._traj, robot, record["request"].get("options") or {})
            self._clock = 0.0
            self.time_slider.value = 0.0  # type: ignore[misc]  # viser: setter apart from getter (see show)
            self._set_time(0.0)
            dur = f"{result.duration:.2f} s" if result.trajectory is not None else "–"
            plan_time = result.diagnostics.times.get("total", float("nan")) * 1000
            self.status.content = f"**{plan_id}** · {record['robot']} · {'success' if result.success else 'FAILED: ' + result.status.value} · duration {dur} · planned in {plan_time:.0f} ms"
        return True

    def _select_from_dropdown(self) -> None:
        value = self.plan_dropdown.value
        if value != self.plan_id and value != "(none)":
            self.show(value)

    # ----------------------------------------------------------------- live progress
    def progress(self, msg: dict) -> None:
        """An SCO iterate from a solver process: draw its end-effector path."""
        self.progress_messages += 1
        if msg.get("done"):
            with self._lock:
                self.live.content = ""
                self.live_iteration = None
                node = self._nodes.pop("live", None)
                if node is not None:
                    node.remove()
            return
        with self._lock:
            robot = self._group_for(msg["robot"], msg, show=self._robot_id in (None, msg["robot"]))
            Q = np.asarray(msg["waypoints"])
            P = robot.fk(Q)[:, :3, 3]
            old = self._nodes.pop("live", None)
            if old is not None:
                old.remove()
            self._nodes["live"] = self.server.scene.add_line_segments(
                "/live/iterate", np.stack([P[:-1], P[1:]], axis=1), (255, 140, 0), thickness=0.006
            )
            self.live_iteration = int(msg["iteration"])
            self.live.content = f"optimizing **{msg['plan_id']}**: QP {msg['iteration']}, merit {msg['merit']:.3g}"

    # ----------------------------------------------------------------- scene pieces
    def _robot(self, robot_id: str, show: bool = True) -> armopt.Robot:
        entry = self._urdfs.get(robot_id)
        if entry is None:
            spec = self.registry.get(robot_id)
            robot = spec.load()

            def handler(fname: str) -> str:
                return str(robot.mesh_resolver.resolve(fname))

            urdf = yourdfpy.URDF.load(
                spec.urdf, filename_handler=handler, load_meshes=True, build_collision_scene_graph=False, load_collision_meshes=False
            )
            vis = ViserUrdf(self.server, urdf_or_path=urdf, root_node_name=f"/robots/{robot_id}")
            entry = (vis, robot, list(vis.get_actuated_joint_names()))
            self._urdfs[robot_id] = entry
        if show and self._robot_id != robot_id:
            for other, (vis, _, _) in self._urdfs.items():
                vis.show_visual = other == robot_id
            self._robot_id = robot_id
        return entry[1]

    def _group_for(self, robot_id: str, request: dict, show: bool = True) -> armopt.Robot:
        """The robot as a plan request planned it: its ``joint_names`` (another group than the
        registered one) with ``fixed_joints`` held, as the solver built it (``worker._group_robot``)."""
        robot = self._robot(robot_id, show=show)
        names, fixed = request.get("joint_names"), request.get("fixed_joints") or {}
        if not fixed and (names is None or sorted(names) == sorted(robot.joint_names)):
            return robot
        key = (robot_id, tuple(names or ()), tuple(sorted(fixed.items())))
        group = self._groups.pop(key, None)  # re-inserted: the dict's order is the use order
        if group is None:
            group = self.registry.get(robot_id).load(joints=names, fixed_joints=fixed)
            while len(self._groups) >= VIEWER_GROUPS:  # requests choose groups: keep a few, not all
                self._groups.pop(next(iter(self._groups)))
        self._groups[key] = group
        return group

    def _scene(self, obstacles: list[dict]) -> None:
        for key in [k for k in self._nodes if k.startswith("obstacle:")]:
            self._nodes.pop(key).remove()
        scene = armopt.Scene.from_obstacles(obstacles)
        for ob in scene:
            self._nodes[f"obstacle:{ob.name}"] = self._shape(f"/scene/{ob.name}", ob, _OBSTACLE_RGB)

    def _shape(self, name: str, ob, color) -> viser.SceneNodeHandle:
        """A viser node drawing ``ob`` (an :class:`armopt.Obstacle`) at its pose."""
        T = ob.T_world_obstacle
        pos, wxyz = T[:3, 3], armopt.matrix_to_pose(T)[1]
        if ob.shape is armopt.Shape.BOX:
            return self.server.scene.add_box(name, color, tuple(ob.size), wxyz=wxyz, position=pos)
        if ob.shape is armopt.Shape.SPHERE:
            return self.server.scene.add_icosphere(name, ob.radius, color, position=pos)
        if ob.shape is armopt.Shape.CYLINDER:
            mesh = trimesh.creation.cylinder(radius=ob.radius, height=ob.length, sections=32)
        elif ob.shape is armopt.Shape.CAPSULE:
            mesh = trimesh.creation.capsule(height=ob.length, radius=ob.radius)
        else:
            mesh = trimesh.Trimesh(ob.vertices, ob.faces)
        return self.server.scene.add_mesh_simple(
            name, np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.uint32), color=color, wxyz=wxyz, position=pos
        )

    def _attached(self, robot: armopt.Robot, attached: list[dict]) -> None:
        """The plan's attached objects: drawn in their link's frame, moved with it by :meth:`_set_time`."""
        for key in [k for k in self._nodes if k.startswith("attached:")]:
            self._nodes.pop(key).remove()
        self._held = []
        for a in attached:
            d = {k: v for k, v in a.items() if k not in ("link", "touch_links")}
            ob = armopt.Scene.from_obstacles([{**d, "position": [0, 0, 0], "quaternion_wxyz": [1, 0, 0, 0]}])[a["name"]]
            T_link_obj = armopt.pose_to_matrix(a.get("position", (0, 0, 0)), a.get("quaternion_wxyz", (1, 0, 0, 0)))
            h = self._shape(f"/attached/{a['name']}", ob, _ATTACHED_RGB)
            self._nodes[f"attached:{a['name']}"] = h
            self._held.append((h, a["link"], T_link_obj))

    def _path(self, robot: armopt.Robot, traj: TimedTrajectory | None, waypoints: np.ndarray) -> None:
        old = self._nodes.pop("path", None)
        if old is not None:
            old.remove()
        Q = traj.resample(max(traj.duration / 200, 1e-3))[1] if traj is not None else waypoints
        P = robot.fk(Q)[:, :3, 3]
        self._nodes["path"] = self.server.scene.add_line_segments(
            "/plan/ee_path", np.stack([P[:-1], P[1:]], axis=1), (30, 120, 255), thickness=0.005
        )

    def _plots_for(self, traj: TimedTrajectory, robot: armopt.Robot, options: dict | None = None) -> None:
        for p in self._plots:
            p.remove()
        t, q, qd, qdd = traj.resample(max(traj.duration / 300, 1e-3))
        names = robot.joint_names
        series = (
            uplot.Series(label="t [s]"),
            *(uplot.Series(label=n, stroke=_COLORS[i % len(_COLORS)], width=1.5) for i, n in enumerate(names)),
        )
        gui = self.server.gui
        scales = {"x": uplot.Scale(time=False)}  # seconds from the start, not wall-clock dates
        self._plots = [
            gui.add_uplot((t, *q.T), series, title="joint positions [rad]", aspect=1.6, scales=scales),
            gui.add_uplot((t, *qd.T), series, title="joint velocities [rad/s]", aspect=1.6, scales=scales),
        ]
        # Acceleration, jerk and torque as fractions of their limits, the limits ±1 drawn dashed.
        options = options or {}
        amax = robot.acceleration_limits * float(options.get("acceleration_scaling", 1.0))
        jmax = options.get("jerk_limits")
        jmax = armopt.timing.default_jerk_limits(amax, robot.n) if jmax is None else np.broadcast_to(np.asarray(jmax, float), (robot.n,))
        ratios = [("accelerations / limit", qdd / amax), ("jerk / limit", traj.sample_jerk(t) / jmax)]
        try:
            payload = options.get("payload")
            payload = armopt.Payload(**payload) if payload else None
            tau = armopt.timing.inverse_dynamics(robot, traj, t, payload)
            ratios.append(("torques / effort (RNEA)", tau / armopt.timing.effort_limits(robot)))
        except armopt.ArmoptError:
            pass  # no inertias or efforts in this robot's URDF: no torque plot
        bounds = (
            uplot.Series(label="+limit", stroke="#888", width=1, dash=(4.0, 4.0)),
            uplot.Series(label="−limit", stroke="#888", width=1, dash=(4.0, 4.0)),
        )
        one = np.ones_like(t)
        for title, r in ratios:
            self._plots.append(gui.add_uplot((t, *r.T, one, -one), series + bounds, title=title, aspect=1.6, scales=scales))

    def _set_time(self, t: float) -> None:
        with self._lock:
            if self._traj is None or self._robot_id is None:
                return
            vis, robot, names = self._urdfs[self._robot_id]
            if self._group is not None and self._group[0] == self._robot_id:
                robot = self._group[1]
            q = self._traj.sample(t)[0]
            index = {n: i for i, n in enumerate(robot.joint_names)}
            held = robot.fixed_joints
            vis.update_cfg(np.array([q[index[n]] if n in index else held.get(n, 0.0) for n in names]))
            for h, link, T_link_obj in getattr(self, "_held", ()):
                T = robot.fk(q, link) @ T_link_obj
                h.position, h.wxyz = T[:3, 3], armopt.matrix_to_pose(T)[1]

    def _animate(self) -> None:
        """Play the selected plan while a browser is connected: the robot moves at 20 Hz; the slider
        (a display) follows at 5 Hz."""
        last = time.monotonic()
        frame = 0
        while not self._stop.wait(1 / 20):
            now = time.monotonic()
            dt, last = now - last, now
            traj = self._traj
            if traj is None or not self.play.value or traj.duration <= 0 or not self.server.get_clients():
                continue  # (with no browser connected, there is no one to draw for)
            self._clock = getattr(self, "_clock", 0.0) + dt * self.speed.value
            if self._clock > traj.duration + 0.5:  # rest half a second at the goal, then again
                self._clock = 0.0
            t = min(self._clock, traj.duration)
            self._set_time(t)
            frame += 1
            if frame % 4 == 0:
                self.time_slider.value = t  # type: ignore[misc]  # viser: setter apart from getter (see show)

    def state(self) -> dict:
        with self._lock:
            return {
                "port": self.port,
                "plan_id": self.plan_id,
                "robot": self._robot_id,
                "nodes": sorted(["robot:" + k for k in self._urdfs] + list(self._nodes)),
                "playing": bool(self.play.value),
                "live_iteration": self.live_iteration,
                "progress_messages": self.progress_messages,
            }

    def close(self) -> None:
        self._stop.set()
        self.server.stop()


class ViewerProcess:
    """The :class:`Viewer` in a process of its own, so that drawing plans and the 20 Hz animation
    never hold the API process's GIL or event loop (in-process, they added ~15 ms to back-to-back
    plan requests).

    Everything for the viewer goes through one queue, in order: plans to show (from the service),
    the optimizer's iterates (straight from the solver processes) and ``state``/``show`` requests,
    which are answered on a pipe. Create it in the service's process; ``queue`` is handed to the
    solver processes when they start.
    """

    def __init__(self, host: str, port: int, data_dir: Path, ctx, parent_pid: int, token: str | None = None, store_url: str | None = None):
        self.port = port
        self.queue = ctx.Queue()
        self._conn, child = ctx.Pipe(duplex=False)
        self._lock = threading.Lock()
        self._seq = 0
        self.process = ctx.Process(
            target=_viewer_main,
            args=(host, port, str(data_dir), self.queue, child, parent_pid, token, store_url),
            daemon=True,
            name="armopt-viewer",
        )
        self.process.start()
        child.close()

    def wait_ready(self, timeout: float = 120.0) -> None:
        """Block until the viewer serves its page. Raises RuntimeError if it could not start."""
        kind, detail = self._reply(timeout, expect=0)
        if kind != "ready":
            raise RuntimeError(f"the viewer could not start on port {self.port}: {detail}")
        self.port = detail  # where it listens (Viser moves on when the port is in use)

    @property
    def alive(self) -> bool:
        """False once the viewer process has ended (then nothing is sent to it: no one would read it)."""
        return self.process.is_alive()

    def new_plan(self, plan_id: str) -> None:
        if self.alive:
            self.queue.put(("new_plan", plan_id))

    def state(self, timeout: float = 10.0) -> dict:
        """What the viewer shows, and its process id."""
        return {**self._call("state", None, timeout), "pid": self.process.pid}

    def show(self, plan_id: str, timeout: float = 10.0) -> dict | None:
        """Show a stored plan; its state, or None if there is no such plan."""
        state = self._call("show", plan_id, timeout)
        return None if state is None else {**state, "pid": self.process.pid}

    def _call(self, kind: str, arg, timeout: float):
        if not self.alive:
            raise RuntimeError(f"the viewer process has ended (exit code {self.process.exitcode}); restart the service")
        with self._lock:
            self._seq += 1
            self.queue.put((kind, (self._seq, arg)))
            kind, value = self._reply(timeout, expect=self._seq)
        if kind == "error":
            raise RuntimeError(f"the viewer failed: {value}")
        return value

    def _reply(self, timeout: float, expect: int):
        deadline = time.monotonic() + timeout
        while True:  # a reply to an earlier call that timed out is skipped
            left = deadline - time.monotonic()
            if left <= 0 or not self._conn.poll(left):
                raise TimeoutError(f"the viewer did not answer within {timeout:.0f} s")
            try:
                seq, kind, value = self._conn.recv()
            except (EOFError, OSError):
                raise RuntimeError("the viewer process has ended") from None
            if seq == expect:
                return kind, value

    def close(self) -> None:
        try:
            self.queue.put(None)
        except (OSError, ValueError):
            pass
        self.process.join(5.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(1.0)
        self.queue.close()
        self._conn.close()


def _viewer_main(
    host: str, port: int, data_dir: str, queue, conn, parent_pid: int, token: str | None, store_url: str | None = None
) -> None:
    """The viewer process: serve the page, then handle the queue until told to stop."""
    from armopt_server.worker import exit_with_parent

    exit_with_parent(parent_pid)
    try:
        store = open_store(Path(data_dir), store_url)
        registry = RobotRegistry(Path(data_dir), shared=store if getattr(store, "shares_robots", False) else None)
        viewer = Viewer(host, port, registry, store, token=token)
    except Exception as exc:  # e.g. the host cannot be bound
        conn.send((0, "error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send((0, "ready", viewer.port))
    while True:
        msg = queue.get()
        if msg is None:
            break
        kind, arg = msg
        try:
            if kind == "progress":
                viewer.progress(arg)
            elif kind == "new_plan":
                viewer.new_plan(arg)
            elif kind == "state":
                conn.send((arg[0], "state", viewer.state()))
            elif kind == "show":
                conn.send((arg[0], "show", viewer.state() if viewer.show(arg[1]) else None))
        except Exception as exc:  # the viewer must never stop over one bad message
            logger.exception("the viewer could not handle %r", kind)
            if kind in ("state", "show"):
                conn.send((arg[0], "error", f"{type(exc).__name__}: {exc}"))
    viewer.close()
