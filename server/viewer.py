"""The browser viewer (Viser): robot, scene, the selected plan with play/pause and a time slider,
the end-effector path, joint plots, and the optimizer's iterates live while a plan is solved."""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import trimesh
import viser
import viser.uplot as uplot
import yourdfpy
from armopt_server.registry import RobotRegistry
from armopt_server.store import PlanStore
from viser.extras import ViserUrdf

import armopt
from armopt.timing import TimedTrajectory

logger = logging.getLogger("armopt.server.viewer")

_COLORS = ["#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4", "#f032e6", "#bfef45", "#469990"]
_OBSTACLE_RGB = (120, 140, 170)


class Viewer:
    """A Viser server showing plans from ``store`` for robots from ``registry``."""

    def __init__(self, host: str, port: int, registry: RobotRegistry, store: PlanStore):
        self.registry, self.store = registry, store
        self.server = viser.ViserServer(host=host, port=port, label="armopt", verbose=False)
        self.port = port
        self._lock = threading.RLock()
        self._urdfs: dict[str, tuple[ViserUrdf, armopt.Robot, list[str]]] = {}
        self._nodes: dict[str, object] = {}
        self._plots: list = []
        self._traj: TimedTrajectory | None = None
        self._robot_id: str | None = None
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
            robot = self._robot(record["robot"])
            self._scene(record["request"].get("obstacles", []))
            self.plan_id = plan_id
            if plan_id in self.plan_dropdown.options:
                self.plan_dropdown.value = plan_id
            result = armopt.PlanResult.from_dict(record)
            self._traj = result.trajectory
            if result.waypoints is not None:
                self._path(robot, result.trajectory, result.waypoints)
            if self._traj is not None:
                self.time_slider.max = max(self._traj.duration, 0.01)
                self._plots_for(self._traj, robot)
            self._clock = 0.0
            self.time_slider.value = 0.0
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
            robot = self._robot(msg["robot"], show=self._robot_id in (None, msg["robot"]))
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

    def _scene(self, obstacles: list[dict]) -> None:
        for key in [k for k in self._nodes if k.startswith("obstacle:")]:
            self._nodes.pop(key).remove()
        scene = armopt.Scene.from_obstacles(obstacles)
        for ob in scene:
            T = ob.T_world_obstacle
            pos, wxyz = T[:3, 3], armopt.matrix_to_pose(T)[1]
            name = f"/scene/{ob.name}"
            if ob.shape is armopt.Shape.BOX:
                h = self.server.scene.add_box(name, _OBSTACLE_RGB, tuple(ob.size), wxyz=wxyz, position=pos)
            elif ob.shape is armopt.Shape.SPHERE:
                h = self.server.scene.add_icosphere(name, ob.radius, _OBSTACLE_RGB, position=pos)
            else:
                if ob.shape is armopt.Shape.CYLINDER:
                    mesh = trimesh.creation.cylinder(radius=ob.radius, height=ob.length, sections=32)
                elif ob.shape is armopt.Shape.CAPSULE:
                    mesh = trimesh.creation.capsule(height=ob.length, radius=ob.radius)
                else:
                    mesh = trimesh.Trimesh(ob.vertices, ob.faces)
                h = self.server.scene.add_mesh_simple(
                    name,
                    np.asarray(mesh.vertices, np.float32),
                    np.asarray(mesh.faces, np.uint32),
                    color=_OBSTACLE_RGB,
                    wxyz=wxyz,
                    position=pos,
                )
            self._nodes[f"obstacle:{ob.name}"] = h

    def _path(self, robot: armopt.Robot, traj: TimedTrajectory | None, waypoints: np.ndarray) -> None:
        old = self._nodes.pop("path", None)
        if old is not None:
            old.remove()
        Q = traj.resample(max(traj.duration / 200, 1e-3))[1] if traj is not None else waypoints
        P = robot.fk(Q)[:, :3, 3]
        self._nodes["path"] = self.server.scene.add_line_segments(
            "/plan/ee_path", np.stack([P[:-1], P[1:]], axis=1), (30, 120, 255), thickness=0.005
        )

    def _plots_for(self, traj: TimedTrajectory, robot: armopt.Robot) -> None:
        for p in self._plots:
            p.remove()
        t, q, qd, _ = traj.resample(max(traj.duration / 300, 1e-3))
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

    def _set_time(self, t: float) -> None:
        with self._lock:
            if self._traj is None or self._robot_id is None:
                return
            vis, robot, names = self._urdfs[self._robot_id]
            q = self._traj.sample(t)[0]
            index = {n: i for i, n in enumerate(robot.joint_names)}
            vis.update_cfg(np.array([q[index[n]] if n in index else 0.0 for n in names]))

    def _animate(self) -> None:
        """Play the selected plan: the robot moves at 20 Hz; the slider (a display) follows at 5 Hz."""
        last = time.monotonic()
        frame = 0
        while not self._stop.wait(1 / 20):
            now = time.monotonic()
            dt, last = now - last, now
            traj = self._traj
            if traj is None or not self.play.value or traj.duration <= 0:
                continue
            self._clock = getattr(self, "_clock", 0.0) + dt * self.speed.value
            if self._clock > traj.duration + 0.5:  # rest half a second at the goal, then again
                self._clock = 0.0
            t = min(self._clock, traj.duration)
            self._set_time(t)
            frame += 1
            if frame % 4 == 0:
                self.time_slider.value = t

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
