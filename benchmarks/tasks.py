"""Tasks on MotionBenchMaker Panda problems: level carry, linear approach, grasped box; plan time
with one path constraint against the same plans without it.

    python benchmarks/tasks.py [--section carry|linear|box|all] [--problems DIR] [--limit N]

- **carry**: start and goal are two grasp configurations of one scene (the goal joints of dev
  problems i and i+1, i and i+3 of a scene: a carry from one grasp pose to another); the grasp
  frame is held at its start orientation within (0.1, 0.1, free) rad (``armopt.PoseConstraint``).
  Eligible: tasks whose start and goal satisfy the constraint and are collision-free in the first
  problem's scene (MotionBenchMaker moves the objects per problem). The same tasks are planned without
  the constraint for the time ratio.
- **linear**: start is the configuration 10 cm back along the tool (z) axis of the problem's goal
  pose, tracked by IK from the goal configuration in 1 cm steps (eligible if that converges and the
  start is collision-free); a PoseGoal with ``armopt.LinearMotion`` onto the goal pose.
- **box**: a 4 × 4 × 12 cm box held at the grasp frame (``armopt.AttachedObject``), the object the
  goal reaches for (the obstacle nearest the goal's grasp frame) removed from the scene; from the
  problem's goal configuration back to its start (carrying the grasped box out). Eligible: start
  and goal free with the box.

Every success is re-checked here, independently of the planner: the timed trajectory at 100 Hz
and at 10 kHz (constraint errors, line deviation), and for collisions on the exact meshes (coal BVH
triangle meshes of the URDF's collision meshes, exact primitives for obstacles and the box) at
configurations ≤ 2 mrad apart in every joint, self-collision over the checker's pairs. A success
that fails a re-check is a *false success*. One core; medians over tasks.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import coal
import numpy as np
from _common import DEV_PROBLEMS, pin_to_one_core, problem_files

import armopt
import armopt.attached
from armopt.collision.geometry import load_mesh
from armopt.collision.obstacles import coal_shape
from armopt.constraints import quaternion_of
from armopt.ik.target import pose_errors

FRAME = "panda_grasptarget"
TILT = 0.1  # [rad]
BOX = (0.04, 0.04, 0.12)  # [m]


class ExactMeshes:
    """Independent exact collision verdicts: the URDF's collision meshes as coal BVH models."""

    def __init__(self, robot, scene, attached=()):
        self.robot = robot
        self.checker = armopt.CollisionChecker(robot, scene)
        self.links, self.models, self.frames, self.radius, self.center = [], [], [], [], []
        for link in robot._urdf.links:
            for col in link.collisions:
                g = col.geometry
                T = col.origin if col.origin is not None else np.eye(4)
                if g.mesh is not None:
                    mesh = load_mesh(robot.mesh_resolver.resolve(g.mesh.filename))
                    v = np.asarray(mesh.vertices) * (g.mesh.scale if g.mesh.scale is not None else 1.0)
                    m = coal.BVHModelOBBRSS()
                    m.beginModel(len(mesh.faces), len(v))
                    pts, tris = coal.StdVec_Vec3s(), coal.StdVec_Triangle()
                    pts.extend(list(np.asarray(v, dtype=float)))
                    for a, b, c in np.asarray(mesh.faces):
                        tris.append(coal.Triangle(int(a), int(b), int(c)))
                    m.addSubModel(pts, tris)
                    m.endModel()
                elif g.box is not None:
                    v, m = np.array([np.asarray(g.box.size) / 2]), coal.Box(*map(float, g.box.size))
                elif g.cylinder is not None:
                    v, m = np.array([[g.cylinder.radius, 0, g.cylinder.length / 2]]), coal.Cylinder(g.cylinder.radius, g.cylinder.length)
                elif g.sphere is not None:
                    v, m = np.array([[g.sphere.radius, 0, 0]]), coal.Sphere(g.sphere.radius)
                else:
                    continue
                self.links.append(link.name)
                self.models.append(m)
                self.frames.append((robot.frame_id(link.name), T))
                c = v.mean(axis=0) if len(v) > 1 else np.zeros(3)
                self.center.append(T[:3, :3] @ c + T[:3, 3])
                self.radius.append(float(np.max(np.linalg.norm(v - c, axis=1))) if len(v) > 1 else float(np.linalg.norm(v[0])))
        self.attached = []
        for a in attached:
            fid = robot.frame_id(a.link)
            T_link_obj = armopt.pose_to_matrix(a.position, a.quaternion_wxyz)
            self.attached.append((a, fid, T_link_obj, coal.Box(*map(float, a.size)), float(np.linalg.norm(a.size) / 2)))
        self.obstacles = [(ob.name, coal_shape(ob), ob.T_world_obstacle) for ob in scene]
        self.ob_radius = [_bounding_radius(ob) for ob in scene]
        self.self_pairs = [(a, b) for a, b in self.checker.self_pairs]

    def _collide(self, g1, T1, g2, T2) -> bool:
        req, res = coal.CollisionRequest(), coal.CollisionResult()
        return coal.collide(g1, coal.Transform3s(T1[:3, :3], T1[:3, 3]), g2, coal.Transform3s(T2[:3, :3], T2[:3, 3]), req, res) > 0

    def first_contact(self, Q: np.ndarray) -> str | None:
        """The first contact along configurations Q (k, n), or None. Bounding spheres prune pairs
        (vectorized); every remaining pair gets coal's exact collision test."""
        fids = np.array([f for f, _ in self.frames] + [f for _, f, _, _, _ in self.attached], dtype=np.int64)
        Tf = self.robot.chain.frame_poses(Q, fids)
        nl = len(self.frames)
        local = [T_lc for _, T_lc in self.frames] + [T_lo for _, _, T_lo, _, _ in self.attached]
        T = Tf @ np.array(local)  # (k, G, 4, 4) geometry poses
        # Sphere centres: links' in the link frame (collision origin applied); attached objects' at their origin.
        C = np.einsum("kgij,gj->kgi", Tf[:, :nl, :3, :3], np.array(self.center)) + Tf[:, :nl, :3, 3]
        if self.attached:
            C = np.concatenate([C, T[:, nl:, :3, 3]], axis=1)
        names = self.links + [a.name for a, *_ in self.attached]
        models = self.models + [g for *_, g, _ in self.attached]
        radii = np.array(self.radius + [r for *_, r in self.attached])
        if self.obstacles:
            oc = np.array([oT[:3, 3] for _, _, oT in self.obstacles])
            near = np.linalg.norm(C[:, :, None] - oc[None, None], axis=-1) <= radii[None, :, None] + np.array(self.ob_radius)[None, None]
            for k, g, o in zip(*np.nonzero(near)):
                oname, og, oT = self.obstacles[o]
                if self._collide(models[g], T[k, g], og, oT):
                    return f"{names[g]}–{oname} at sample {k}"
        pairs = []
        for j, (a, *_) in enumerate(self.attached):
            touch = {a.link, *a.touch_links}
            pairs += [(nl + j, i) for i in range(nl) if self.links[i] not in touch]
        for a, b in self.self_pairs:
            pairs += [(ia, ib) for ia in range(nl) if self.links[ia] == a for ib in range(nl) if self.links[ib] == b]
        if pairs:
            P = np.array(pairs)
            near = np.linalg.norm(C[:, P[:, 0]] - C[:, P[:, 1]], axis=-1) <= radii[P[:, 0]] + radii[P[:, 1]]
            for k, p in zip(*np.nonzero(near)):
                ga, gb = P[p]
                if self._collide(models[ga], T[k, ga], models[gb], T[k, gb]):
                    return f"{names[ga]}–{names[gb]} at sample {k}"
        return None


def _bounding_radius(ob) -> float:
    if ob.size is not None:
        return float(np.linalg.norm(ob.size) / 2)
    if ob.vertices is not None:
        return float(np.max(np.linalg.norm(ob.vertices, axis=1)))
    return float(ob.radius + (ob.length or 0.0) / 2)


def dense_configurations(traj, step: float = 0.002) -> np.ndarray:
    """Configurations of the timed trajectory ≤ ``step`` [rad] apart in every joint (a time step of
    step / peak joint speed), ends included."""
    vmax = float(np.max(traj.peak_velocity()))
    m = max(2, int(np.ceil(traj.duration * vmax / step)) + 1)
    return traj.sample(np.linspace(0.0, traj.duration, m))[0]


def carry_tasks(files):
    per = defaultdict(list)
    for f in files:
        per[f.parent.name].append(f)
    for fs in per.values():
        for fa in fs:
            for fb in fs:
                if fa != fb:
                    yield fa, fb


def run_carry(files, args):
    rows, times_free, times_con, false, fails = [], [], [], [], []
    cache: dict = {}
    for fa, fb in carry_tasks(files):
        pa, pb = armopt.load_problem(fa), armopt.load_problem(fb)
        robot, scene = pa.robot, pa.scene
        start, goal = pa.goal().q, pb.goal().q
        T_ref = robot.fk(start, FRAME)
        er = pose_errors(robot.fk(goal, FRAME), T_ref)[1]
        if np.max(np.abs(er[:2])) > TILT:
            continue
        key = fa
        if key not in cache:
            cache = {key: (armopt.CollisionChecker(robot, scene), ExactMeshes(robot, scene))}
        checker, exact = cache[key]
        if checker.in_collision(start) or checker.in_collision(goal):
            continue  # MotionBenchMaker moves the scene per problem: one problem's grasp may collide in another's
        c = armopt.PoseConstraint(FRAME, quaternion_wxyz=quaternion_of(T_ref), orientation_tolerance=(TILT, TILT, np.inf))
        t0 = time.perf_counter()
        armopt.plan(robot, scene, start, armopt.JointGoal(goal), checker=checker)
        t1 = time.perf_counter()
        r = armopt.plan(robot, scene, start, armopt.JointGoal(goal), checker=checker, constraints=[c])
        t2 = time.perf_counter()
        times_free.append(t1 - t0)
        times_con.append(t2 - t1)
        name = f"{fa.parent.name}/{fa.stem}->{fb.stem}"
        rows.append(r.success)
        if not r.success:
            fails.append(f"{name}: {r.status.value} {r.message[:80]}")
            continue
        why = _recheck_tilt(robot, r.trajectory, T_ref) or exact.first_contact(dense_configurations(r.trajectory))
        if why:
            false.append(f"{name}: {why}")
        if args.verbose:
            print(f"  {name}: {r.status.value} {t2 - t1:.3f}s (free {t1 - t0:.3f}s) {why or ''}")
    # B: each problem's start to its goal position, the grasp frame level as at the start (yaw
    # free) both along the way and at the goal (a partial pose goal: orientation (0.05, 0.05, free)).
    rows_b, false_b = [], []
    for f in files:
        p = armopt.load_problem(f)
        robot, scene = p.robot, p.scene
        checker, exact = armopt.CollisionChecker(robot, scene), ExactMeshes(robot, scene)
        T_ref = robot.fk(p.start, FRAME)
        q_level = quaternion_of(T_ref)
        goal = armopt.PoseGoal(FRAME, robot.fk(p.goal().q, FRAME)[:3, 3], q_level, 0.005, (0.05, 0.05, np.inf))
        ik = armopt.solve_ik(
            robot, armopt.pose_to_matrix(goal.position, q_level), FRAME, q0=p.start, scene=checker, weights=[1, 1, 1, 1, 1, 0]
        )
        if not ik.success:
            continue  # no level grasp of that position is free
        c = armopt.PoseConstraint(FRAME, quaternion_wxyz=q_level, orientation_tolerance=(TILT, TILT, np.inf))
        t0 = time.perf_counter()
        armopt.plan(robot, scene, p.start, goal, checker=checker)
        t1 = time.perf_counter()
        r = armopt.plan(robot, scene, p.start, goal, checker=checker, constraints=[c])
        t2 = time.perf_counter()
        times_free.append(t1 - t0)
        times_con.append(t2 - t1)
        rows_b.append(r.success)
        name = f"{f.parent.name}/{f.stem} (to a level goal)"
        if not r.success:
            fails.append(f"{name}: {r.status.value} {r.message[:80]}")
            continue
        why = _recheck_tilt(robot, r.trajectory, T_ref) or exact.first_contact(dense_configurations(r.trajectory))
        if why:
            false_b.append(f"{name}: {why}")
        if args.verbose:
            print(f"  {name}: {r.status.value} {t2 - t1:.3f}s (free {t1 - t0:.3f}s) {why or ''}")
    print(
        f"level carry B (a problem's start to its goal position, level, yaw free): {sum(rows_b)}/{len(rows_b)} = {100 * sum(rows_b) / max(len(rows_b), 1):.1f} % success, {len(false_b)} false successes"
    )
    false += false_b
    n = len(rows)
    print(
        f"level carry A (grasp to grasp of a scene, tilt <= {TILT} rad, yaw free): {sum(rows)}/{n} = {100 * sum(rows) / max(n, 1):.1f} % success, {len(false)} false successes"
    )
    med_c, med_f = np.median(times_con), np.median(times_free)
    ratio = np.median(np.array(times_con) / np.array(times_free))
    print(
        f"  plan time, same tasks (A and B): constrained median {med_c * 1e3:.1f} ms, unconstrained {med_f * 1e3:.1f} ms; ratio of medians {med_c / med_f:.2f}, median per-task ratio {ratio:.2f}"
    )
    for s in fails + false:
        print("   ", s)


def _recheck_tilt(robot, traj, T_ref) -> str | None:
    for rate in (100.0, 10000.0):
        t = np.linspace(0.0, traj.duration, max(2, int(traj.duration * rate) + 1))
        er = pose_errors(robot.fk(traj.sample(t)[0], FRAME), T_ref)[1]
        worst = float(np.abs(er[:, :2]).max())
        if worst > TILT:
            return f"tilt {worst:.4f} rad at {rate:.0f} Hz"
    return None


def run_linear(files, args):
    ok, n, false, fails, devs, times = 0, 0, [], [], [], []
    for f in files:
        p = armopt.load_problem(f)
        robot, scene = p.robot, p.scene
        checker, exact = armopt.CollisionChecker(robot, scene), ExactMeshes(robot, scene)
        qg = p.goal().q
        T_goal = robot.fk(qg, FRAME)
        start = _back_along_tool_axis(robot, qg, T_goal, 0.10)
        if start is None or checker.in_collision(start):
            continue
        n += 1
        pos, quat = armopt.matrix_to_pose(T_goal)
        t0 = time.perf_counter()
        r = armopt.plan(
            robot, scene, start, armopt.PoseGoal(FRAME, pos, quat), checker=checker, constraints=[armopt.LinearMotion(FRAME, 0.001)]
        )
        times.append(time.perf_counter() - t0)
        name = f"{f.parent.name}/{f.stem}"
        if not r.success:
            fails.append(f"{name}: {r.status.value} {r.message[:80]}")
            continue
        ok += 1
        p0, d = robot.fk(start, FRAME)[:3, 3], T_goal[:3, 3] - robot.fk(start, FRAME)[:3, 3]
        worst = 0.0
        for rate in (100.0, 10000.0):
            t = np.linspace(0.0, r.trajectory.duration, max(2, int(r.trajectory.duration * rate) + 1))
            P = robot.fk(r.trajectory.sample(t)[0], FRAME)[:, :3, 3]
            s = np.clip((P - p0) @ d / (d @ d), 0, 1)
            worst = max(worst, float(np.linalg.norm(P - (p0 + s[:, None] * d), axis=1).max()))
        devs.append(worst)
        why = f"left the line by {worst * 1e3:.3f} mm" if worst > 0.001 else exact.first_contact(dense_configurations(r.trajectory))
        if why:
            false.append(f"{name}: {why}")
        if args.verbose:
            print(f"  {name}: {r.status.value} {times[-1]:.3f}s dev {worst * 1e3:.3f} mm {why or ''}")
    print(
        f"linear approach (10 cm along the tool axis, 1 mm): {ok}/{n} = {100 * ok / max(n, 1):.1f} % success, {len(false)} false successes"
    )
    if devs:
        print(
            f"  deviation from the line: max {max(devs) * 1e3:.3f} mm, median {np.median(devs) * 1e3:.3f} mm; plan time median {np.median(times) * 1e3:.1f} ms"
        )
    for s in fails + false:
        print("   ", s)


def _back_along_tool_axis(robot, q_goal, T_goal, distance: float):
    """The configuration ``distance`` [m] back along the goal pose's tool (z) axis, tracked by IK
    from the goal configuration in 1 cm steps (the same arm branch as the goal), or None."""
    from armopt.ik.solvers import IKOptions, Method, PoseProblem
    from armopt.ik.target import PoseTarget

    q = np.asarray(q_goal, dtype=float)
    fid = robot.frame_id(FRAME)
    for s in np.linspace(0.01, distance, int(round(distance / 0.01))):
        T = T_goal.copy()
        T[:3, 3] -= s * T_goal[:3, 2]
        res = PoseProblem(robot, fid, PoseTarget(T, np.ones(6)), IKOptions(position_tolerance=1e-5, orientation_tolerance=1e-4)).solve(
            Method.LM, q
        )
        if not res.converged or np.max(np.abs(res.q - q)) > 0.3:
            return None
        q = res.q
    return q


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--section", choices=["carry", "linear", "box", "all"], default="all")
    parser.add_argument("--problems", default=str(DEV_PROBLEMS))
    parser.add_argument("--limit", type=int, default=0, help="first N problems per scene (0: all)")
    parser.add_argument("--verbose", action="store_true")
    args = parser.parse_args()
    pin_to_one_core()
    files = problem_files(args.problems)
    if args.limit:
        per = defaultdict(list)
        for f in files:
            per[f.parent.name].append(f)
        files = [f for fs in per.values() for f in fs[: args.limit]]
    if args.section in ("carry", "all"):
        run_carry(files, args)
    if args.section in ("linear", "all"):
        run_linear(files, args)
    if args.section in ("box", "all"):
        run_box(files, args)


TOUCH = ("panda_leftfinger", "panda_rightfinger", "panda_hand")


def run_box(files, args):
    ok, n, skipped, false, fails, times = 0, 0, 0, [], [], []
    for f in files:
        p = armopt.load_problem(f)
        robot, scene = p.robot, p.scene
        T_grasp = robot.fk(p.goal().q, FRAME)
        target = min(scene, key=lambda ob: np.linalg.norm(ob.T_world_obstacle[:3, 3] - T_grasp[:3, 3]))
        scene.remove(target.name)
        T_box = T_grasp.copy()
        T_box[:3, :3] = target.T_world_obstacle[:3, :3]  # centred at the grasp frame, long side along the object's axis
        pos, quat = armopt.matrix_to_pose(np.linalg.inv(T_grasp) @ T_box)
        box = armopt.AttachedObject("box", FRAME, "box", size=BOX, position=pos, quaternion_wxyz=quat, touch_links=TOUCH)
        view = armopt.attached.robot_with(robot, [box])
        checker = armopt.CollisionChecker(view, scene)
        start, goal = p.goal().q, p.start  # carry the grasped object out, back to the problem's start
        if checker.in_collision(start) or checker.in_collision(goal):
            skipped += 1
            continue
        n += 1
        exact = ExactMeshes(robot, scene, attached=[box])
        t0 = time.perf_counter()
        r = armopt.plan(robot, scene, start, armopt.JointGoal(goal), attached=[box])
        times.append(time.perf_counter() - t0)
        name = f"{f.parent.name}/{f.stem} ({target.name} removed)"
        if not r.success:
            fails.append(f"{name}: {r.status.value} {r.message[:80]}")
            continue
        ok += 1
        why = exact.first_contact(dense_configurations(r.trajectory))
        if why:
            false.append(f"{name}: {why}")
        if args.verbose:
            print(f"  {name}: {r.status.value} {times[-1]:.3f}s {why or ''}")
    print(
        f"grasped box {BOX[0] * 100:.0f}x{BOX[1] * 100:.0f}x{BOX[2] * 100:.0f} cm (goal -> start, the target object removed): "
        f"{ok}/{n} = {100 * ok / max(n, 1):.1f} % success, {len(false)} collisions found by the exact re-check; "
        f"{skipped} problems skipped (start or goal not free with the box); plan time median {np.median(times) * 1e3:.1f} ms"
    )
    for s in fails + false:
        print("   ", s)


if __name__ == "__main__":
    main()
