import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

import armopt
from armopt.sco import (
    CollisionTerm,
    JointAccelerationCost,
    JointVelocityCost,
    Layout,
    Mode,
    OptStatus,
    Penalty,
    PoseGoalTerm,
    Quadratic,
    Rows,
    SQPParameters,
    TrajectoryProblem,
    optimize,
)
from armopt.sco.qp import DEFAULT_SOLVER, ConvexQP

#: The two backends with their own API here (PIQP the default), then others through qpsolvers.
BACKENDS = ["piqp", "osqp"] + [s for s in ("clarabel", "proxqp") if s in qpsolvers.available_solvers]


class QuadraticTerm:
    """½ xᵀ P x + qᵀ x + c for tests."""

    name = "quad"
    mode = Mode.COST

    def __init__(self, P, q, c=0.0):
        self.P = sp.csc_matrix(np.atleast_2d(P))
        self.q, self.c = np.asarray(q, float), c

    def value(self, Q):
        x = Q.ravel()
        return float(0.5 * x @ (self.P @ x) + self.q @ x + self.c)

    def convex(self, Q):
        return Quadratic(self.P, self.q, self.c)


class FunctionConstraint:
    """g(x) ≤ 0 for a smooth g with gradient, linearized each iteration."""

    mode = Mode.CONSTRAINT

    def __init__(self, name, g, grad):
        self.name, self.g, self.grad = name, g, grad

    def violations(self, Q):
        return np.maximum(np.atleast_1d(self.g(Q.ravel())), 0.0)

    def value(self, Q):
        return float(self.violations(Q).sum())

    def convex(self, Q):
        x = Q.ravel()
        G = sp.csr_matrix(np.atleast_2d(self.grad(x)))
        return Rows(G, np.atleast_1d(self.g(x)), np.ones(G.shape[0]), Penalty.HINGE)


def _solve(layout, terms, x0, solver, lower=None, upper=None, **kw):
    lo = np.full((layout.T, layout.n), -10.0) if lower is None else lower
    hi = np.full((layout.T, layout.n), 10.0) if upper is None else upper
    problem = TrajectoryProblem(layout, lo, hi, terms)
    return optimize(problem, np.asarray(x0, float).reshape(layout.T, layout.n), SQPParameters.trajopt(qp_solver=solver, **kw))


@pytest.mark.parametrize("solver", BACKENDS)
def test_quadratic_with_a_linear_inequality(solver):
    # min (x − 2)² + (y − 1)²  s.t.  x + y ≤ 2  →  (1.5, 0.5)
    L = Layout(1, 2)
    cost = QuadraticTerm(2 * np.eye(2), [-4.0, -2.0], 5.0)
    con = FunctionConstraint("halfplane", lambda x: x[0] + x[1] - 2.0, lambda x: np.array([1.0, 1.0]))
    res = _solve(L, [cost, con], [0.0, 0.0], solver)
    assert res.status is OptStatus.CONVERGED
    np.testing.assert_allclose(res.Q.ravel(), [1.5, 0.5], atol=2e-3)


@pytest.mark.parametrize("solver", BACKENDS)
def test_one_dimensional_hinge(solver):
    # min x²  s.t.  x ≥ 1 (as 1 − x ≤ 0)  →  x = 1, reached by raising the penalty if needed.
    L = Layout(1, 1)
    res = _solve(
        L, [QuadraticTerm([[2.0]], [0.0]), FunctionConstraint("x>=1", lambda x: 1.0 - x[0], lambda x: np.array([-1.0]))], [-3.0], solver
    )
    assert res.status is OptStatus.CONVERGED and res.feasible
    assert res.Q[0, 0] == pytest.approx(1.0, abs=2e-3)


@pytest.mark.parametrize("solver", BACKENDS)
def test_nonconvex_constraint_outside_a_circle(solver):
    # min (x − 0.2)² + y²  s.t.  x² + y² ≥ 1  →  (1, 0): the closest point of the feasible set.
    L = Layout(1, 2)
    cost = QuadraticTerm(2 * np.eye(2), [-0.4, 0.0], 0.04)
    circle = FunctionConstraint("outside", lambda x: 1.0 - x @ x, lambda x: -2.0 * x)
    res = _solve(L, [cost, circle], [0.5, 0.05], solver, min_approx_improve=1e-10, max_iterations=300)
    assert res.status is OptStatus.CONVERGED
    np.testing.assert_allclose(res.Q.ravel(), [1.0, 0.0], atol=5e-3)


@pytest.mark.parametrize("solver", BACKENDS)
def test_a_qp_that_cannot_be_solved_is_a_failure_not_a_convergence(solver):
    # The constraint's linearization is NaN: no QP can be solved. TrajOpt reports that as a
    # failure; reading the unchanged start point as "no improvement predicted" would call it converged.
    L = Layout(1, 1)
    broken = FunctionConstraint("broken", lambda x: 1.0 - x[0], lambda x: np.array([np.nan]))
    res = _solve(L, [QuadraticTerm([[2.0]], [0.0]), broken], [-3.0], solver)
    assert res.status is OptStatus.FAILED and not res.feasible
    assert res.iterations == 1 and res.Q[0, 0] == -3.0
    assert res.history[-1].qp_status not in ("solved", "solved inaccurate")


@pytest.mark.parametrize("solver", ["piqp", "osqp"])
def test_a_native_backend_solves_the_trust_region_qps_as_a_fresh_reference_solve(solver, rng):
    # A random QP of the SQP's form (a smoothness-like P, hinge and absolute-value rows, joint-limit
    # bounds), solved at three trust sizes in turn: the native backends set up once and only update
    # the bounds, and each answer must match clarabel's from scratch (an interior-point reference).
    N = 12
    Mq = rng.normal(size=(N, N))
    quad = Quadratic(sp.csc_matrix(Mq @ Mq.T / N + 0.1 * np.eye(N)), rng.normal(size=N), 0.0)
    hinge = Rows(sp.csr_matrix(rng.normal(size=(6, N))), rng.normal(size=6), np.full(6, 20.0), Penalty.HINGE)
    absolute = Rows(sp.csr_matrix(rng.normal(size=(2, N))), rng.normal(size=2), np.full(2, 5.0), Penalty.ABS)
    x0, lower, upper = rng.normal(size=N) * 0.3, np.full(N, -1.0), np.full(N, 1.0)
    lower[0] = upper[0] = x0[0]  # a fixed variable, as the start waypoint
    rows = [(hinge, 10.0), (absolute, 1.0)]
    qp = ConvexQP(x0, quad, rows, lower, upper, solver)
    tol = 1e-6 if solver == "piqp" else 2e-2  # OSQP: 400 ADMM iterations to 1e-3, judged by the merit
    for trust in (1.0, 0.1, 0.02):
        got = qp.solve(trust)
        ref = ConvexQP(x0, quad, rows, lower, upper, "clarabel").solve(trust)
        assert got.ok and ref.ok
        assert np.all(np.abs(got.x - x0) <= trust + 1e-9) and got.x[0] == x0[0]
        assert qp.model(got.x) == pytest.approx(qp.model(ref.x), rel=tol, abs=tol)
        if solver == "piqp":
            np.testing.assert_allclose(got.x, ref.x, atol=1e-5)


def test_a_qp_piqp_does_not_solve_is_solved_by_osqp():
    # Steep hinge rows (|G| ~ 3e3, as a collision row's gradient scaled by a large penalty): PIQP
    # 0.7 reports this always-feasible QP (every row has its own slack) primal infeasible. The SQP
    # must not end there as FAILED: OSQP solves the same QP, and the better of the two iterates by
    # the convex model is the step: here 86 % of the improvement clarabel's exact optimum makes.
    rng = np.random.default_rng(12)  # one of ~3 % of such random QPs PIQP reports infeasible
    N, m = int(rng.integers(6, 20)), int(rng.integers(2, 12))
    M = rng.normal(size=(N, N))
    quad = Quadratic(sp.csc_matrix(M @ M.T), rng.normal(size=N), 0.0)
    x0 = rng.normal(size=N)
    lower, upper = x0 - 1.0, x0 + 1.0
    lower[0] = upper[0] = x0[0]
    rows = [(Rows(sp.csr_matrix(rng.normal(size=(m, N)) * 3e3), rng.normal(size=m) * 3e3, np.full(m, 20.0), Penalty.HINGE), 1e5)]
    qp = ConvexQP(x0, quad, rows, lower, upper, "piqp")
    assert qp._solve_piqp(*qp.bounds(0.01))[0].status == "primal infeasible"  # the case this test is about
    sol = qp.solve(0.01)
    assert sol.ok and "piqp: primal infeasible" in sol.status and np.all(np.abs(sol.x - x0) <= 0.01 + 1e-9)
    best = ConvexQP(x0, quad, rows, lower, upper, "clarabel").solve(0.01)
    improvement, optimal = qp.model(x0) - qp.model(sol.x), qp.model(x0) - qp.model(best.x)
    assert optimal > 0 and improvement >= 0.5 * optimal


def test_feasible_uses_the_runs_own_constraint_tolerance():
    L = Layout(1, 1)
    terms = [QuadraticTerm([[2.0]], [0.0]), FunctionConstraint("x>=1", lambda x: 1.0 - x[0], lambda x: np.array([-1.0]))]
    fixed = np.full((1, 1), 0.99)  # violation 0.01, forever
    assert not _solve(L, terms, [0.99], DEFAULT_SOLVER, lower=fixed, upper=fixed).feasible
    assert _solve(L, terms, [0.99], DEFAULT_SOLVER, lower=fixed, upper=fixed, cnt_tolerance=0.02).feasible


def test_penalty_stops_rising_once_the_violation_does_not_fall():
    # min x²  s.t.  x ≥ 1 with x fixed at 0 by its bounds: the violation (1) cannot change.
    L = Layout(1, 1)
    terms = [QuadraticTerm([[2.0]], [0.0]), FunctionConstraint("x>=1", lambda x: 1.0 - x[0], lambda x: np.array([-1.0]))]
    fixed = np.zeros((1, 1))
    always = _solve(L, terms, [0.0], DEFAULT_SOLVER, lower=fixed, upper=fixed)  # TrajOpt: raise μ to the limit
    assert always.status is OptStatus.PENALTY_LIMIT and always.merit_coeff == pytest.approx(10.0 * 10.0**5)
    early = _solve(L, terms, [0.0], DEFAULT_SOLVER, lower=fixed, upper=fixed, min_violation_decrease=0.01)
    assert early.status is OptStatus.PENALTY_LIMIT and early.merit_coeff == pytest.approx(100.0)  # one increase showed no gain
    assert early.iterations < always.iterations and early.violations == always.violations == {"x>=1": 1.0}
    # A violation that does fall keeps the penalty rising until the constraint holds.
    res = _solve(L, terms, [-3.0], DEFAULT_SOLVER, min_violation_decrease=0.01)
    assert res.status is OptStatus.CONVERGED and res.feasible


def test_merit_falls_on_accepted_steps_and_trust_region_shrinks_on_rejection(dev_problem_files):
    p = _bench_problem(dev_problem_files, "bookshelf_thin/0001")
    _, problem = _collision_problem(p)
    params = SQPParameters.trajopt(initial_trust_box_size=0.5)  # a large first box: some steps are rejected
    res = optimize(problem, np.linspace(p.start, p.goal_joints, 16), params)
    steps = [h for h in res.history if h.new_merit != h.merit or h.accepted]  # QP steps that were judged
    assert any(h.accepted for h in steps) and any(not h.accepted for h in steps), "expected accepted and rejected steps"
    for a, b in zip(res.history, res.history[1:]):
        if b.merit_coeff != a.merit_coeff:
            continue  # the penalty was raised between them
        if a.accepted:
            assert a.new_merit < a.merit
            assert b.trust == pytest.approx(a.trust * params.trust_expand_ratio)
        elif a in steps:
            assert b.trust == pytest.approx(a.trust * params.trust_shrink_ratio)


def _bench_problem(dev_problem_files, name):
    return armopt.load_problem(next(f for f in dev_problem_files if name in str(f)))


def _collision_problem(p, T=16):
    checker = armopt.CollisionChecker(p.robot, p.scene)
    L = Layout(T, p.robot.n)
    lo, hi = np.tile(p.robot.lower, (T, 1)), np.tile(p.robot.upper, (T, 1))
    lo[0] = hi[0] = p.start
    lo[-1] = hi[-1] = p.goal_joints
    terms = [JointVelocityCost(L), CollisionTerm(L, checker, 0.02, 0.06, 20.0)]
    return checker, TrajectoryProblem(L, lo, hi, terms)


def test_straight_line_through_obstacles_becomes_collision_free_within_limits(dev_problem_files):
    p = _bench_problem(dev_problem_files, "bookshelf_thin/0001")
    checker, problem = _collision_problem(p)
    Q0 = np.linspace(p.start, p.goal_joints, 16)
    assert checker.path_in_collision(Q0)
    iterates = []
    res = optimize(problem, Q0, callback=lambda Q, rec: iterates.append(Q))
    assert iterates and all(np.all(p.robot.within_limits(Q, 1e-12)) for Q in iterates)
    assert res.violations["collision"] <= 1e-4
    assert checker.check_path(res.Q).collision_free
    np.testing.assert_allclose(res.Q[[0, -1]], [p.start, p.goal_joints])


def test_collision_linearization_matches_finite_differences(dev_problem_files):
    p = _bench_problem(dev_problem_files, "box/0003")
    checker, _ = _collision_problem(p)
    T = 6
    L = Layout(T, 7)
    term = CollisionTerm(L, checker, 0.02, 0.3, 1.0, swept=False)
    Q = np.linspace(p.start, p.goal_joints, T)
    rows = term.convex(Q)
    d = term.distances(Q).discrete
    assert len(d) > 5
    h = 1e-6
    for k in range(0, len(d), max(1, len(d) // 12)):
        t, link, other, is_link = d.waypoint[k], d.link[k], d.other[k], d.other_is_link[k]

        def pair_distance(q, link=link, other=other, is_link=is_link):
            c = checker.distances(q, max_distance=1.0)
            sel = (c.link == link) & (c.other == other) & (c.other_is_link == is_link)
            return c.distance[sel][0]

        fd = np.array([(pair_distance(Q[t] + h * e) - pair_distance(Q[t] - h * e)) / (2 * h) for e in np.eye(7)])
        G = rows.G[k].toarray().ravel()[t * 7 : (t + 1) * 7]
        np.testing.assert_allclose(-G, fd, atol=2e-4, err_msg=f"pair {checker.link_names[link]} / {other} at waypoint {t}")


def test_swept_rows_point_away_from_the_obstacle(dev_problem_files, rng):
    """Stepping against a swept row's gradient (G = −∂sd) must open that pair's swept distance."""
    p = _bench_problem(dev_problem_files, "cage/0002")
    checker, _ = _collision_problem(p)
    Q = np.linspace(p.start, p.goal_joints, 6)
    L = Layout(6, 7)
    term = CollisionTerm(L, checker, 0.02, 0.3, 1.0)
    rows = term.convex(Q)
    td = term.distances(Q)
    m, sw = len(td.discrete), td.swept
    assert len(sw) > 5 and np.all((sw.alpha >= 0) & (sw.alpha <= 1))
    opened = []
    for k in range(len(sw)):
        g = rows.G[m + k].toarray().ravel()
        if np.linalg.norm(g) < 1e-9:
            continue
        Qn = Q - (1e-3 * g / np.linalg.norm(g)).reshape(Q.shape)
        after = checker.trajectory_distances(Qn, 0.5, substeps=term.substeps).swept
        sel = (after.segment == sw.segment[k]) & (after.u0 == sw.u0[k]) & (after.link == sw.link[k]) & (after.obstacle == sw.obstacle[k])
        if sel.any():
            opened.append(after.distance[sel][0] > sw.distance[k])
    assert len(opened) > 5 and np.mean(opened) >= 0.9


def test_planner_repairs_a_segment_the_exact_check_found_in_contact(dev_problem_files, monkeypatch):
    """When validation finds a contact inside segment s at fraction f, the planner inserts that
    configuration as a waypoint and optimizes again (the swept hull missed the arc there)."""
    import armopt.planner as planner

    p = _bench_problem(dev_problem_files, "bookshelf_thin/0001")
    validate, seeds = planner._validate, []
    real_optimize = planner._optimize

    def optimize(run, Q0, q_goal):
        seeds.append(Q0.copy())
        return real_optimize(run, Q0, q_goal)

    def first_in_contact(run, Q):
        if len(seeds) == 1:  # the first optimized path: "a contact in segment 3, 40 % along"
            return planner.Validation(planner.PlanStatus.COLLISION, planner.PathCheck(False, 3, 0.4, 0.0, ("panda_hand", "x"), 0.0))
        return validate(run, Q)

    monkeypatch.setattr(planner, "_optimize", optimize)
    monkeypatch.setattr(planner, "_validate", first_in_contact)
    res = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), armopt.PlanOptions(n_waypoints=10))
    assert res.success and res.diagnostics.attempts[0].init == "straight+repaired"
    assert len(seeds) == 2 and len(seeds[1]) == 11  # one waypoint more, at 40 % of the first result's segment 3
    first = seeds[1]  # the inserted configuration lies on the segment it repaired
    np.testing.assert_allclose(first[4], first[3] + 0.4 * (first[5] - first[3]), atol=1e-12)
    checker = armopt.CollisionChecker(p.robot, p.scene)
    assert checker.check_path(res.waypoints).collision_free and checker.check_trajectory(res.trajectory).collision_free


def test_quadratic_costs_are_exact(rng):
    L = Layout(5, 3)
    Q = rng.normal(size=(5, 3))
    for cost in (JointVelocityCost(L, 2.0), JointAccelerationCost(L, 0.5)):
        c = cost.convex(Q)
        x = Q.ravel()
        assert cost.value(Q) == pytest.approx(0.5 * x @ (c.P @ x))
    assert JointVelocityCost(L, 1.0).value(Q) == pytest.approx(np.sum(np.diff(Q, axis=0) ** 2))
    assert JointAccelerationCost(L, 1.0).value(Q) == pytest.approx(np.sum(np.diff(Q, 2, axis=0) ** 2))


def test_pose_goal_linearization_matches_finite_differences(panda, rng):
    L = Layout(3, 7)
    target = panda.fk(panda.random_configurations(1, rng)[0])
    term = PoseGoalTerm(L, panda, None, target, 0.005, 0.05)
    Q = panda.random_configurations(3, rng)
    rows = term.convex(Q)
    r0 = term.problem.evaluate(Q[-1], jacobian=False)[0]
    h = 1e-6
    fd = np.stack(
        [(term.problem.evaluate(Q[-1] + h * e, False)[0] - term.problem.evaluate(Q[-1] - h * e, False)[0]) / (2 * h) for e in np.eye(7)], 1
    )
    G = rows.G.toarray()[:6, 14:21]
    np.testing.assert_allclose(G, fd, atol=1e-6)
    np.testing.assert_allclose(rows.g0[:6], r0 - term.tol)


def test_inner_self_collision_rows_match_finite_differences(dev_problem_files):
    """A self-collision row at a segment's inner substep q(u) = (1 − u) q_s + u q_{s+1} has the
    pair's distance gradient at q(u), times (1 − u) on q_s and u on q_{s+1}."""
    p = _bench_problem(dev_problem_files, "box/0003")
    checker = armopt.CollisionChecker(p.robot, p.scene)
    T, n = 5, p.robot.n
    L = Layout(T, n)
    term = CollisionTerm(L, checker, 0.02, 0.3, 1.0, substeps=2, self_substeps=True)
    Q = np.linspace(p.start, p.goal_joints, T)
    rows = term.convex(Q)
    inner = term.inner_self_contacts(Q)
    assert len(inner) > 3 and np.all(inner.other_is_link) and np.all(inner.waypoint % 2 == 1)
    first = rows.G.shape[0] - len(inner)
    h = 1e-6
    for k in range(0, len(inner), max(1, len(inner) // 8)):
        e, link, other = inner.waypoint[k], inner.link[k], inner.other[k]
        s, u = divmod(int(e), 2)
        u = u / 2

        def pair_distance(Qv, link=link, other=other, s=s, u=u):
            c = checker.distances((1 - u) * Qv[s] + u * Qv[s + 1], max_distance=1.0)
            sel = (c.link == link) & (c.other == other) & c.other_is_link
            return c.distance[sel][0]

        G = rows.G[first + k].toarray().ravel()
        for t in (s, s + 1):
            fd = []
            for j in range(n):
                Qp, Qm = Q.copy(), Q.copy()
                Qp[t, j] += h
                Qm[t, j] -= h
                fd.append((pair_distance(Qp) - pair_distance(Qm)) / (2 * h))
            np.testing.assert_allclose(-G[t * n : (t + 1) * n], fd, atol=2e-4, err_msg=f"inner row {k}, waypoint {t}")
    assert np.all(term.violations(Q)[-len(inner) :] == np.maximum(0.01 - inner.distance, 0.0))
