"""The REST API. ``create_app`` builds it; ``serve`` runs it with uvicorn and the viewer.

Solves run in a process pool sized to the machine, each with a time limit, so a slow plan never
blocks health checks or other requests. Plans go to SQLite under the data directory.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import os
import secrets
import signal
import sys
import time
import uuid
from collections.abc import Sequence
from contextlib import asynccontextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import orjson
from armopt_server import limits, worker
from armopt_server.limits import MAX_BODY
from armopt_server.models import (
    CheckReply,
    CheckRequest,
    ErrorReply,
    Health,
    IKReply,
    IKRequest,
    PlanList,
    PlanReply,
    PlanRequest,
    RobotInfo,
    RobotRegistration,
    StoredPlan,
    TimingReply,
    TimingRequest,
    ViewerState,
)
from armopt_server.pool import CallFailed, ProcessPool, ShuttingDown, SolveTimeout, WorkerDied
from armopt_server.registry import RobotBuilding, RobotExists, RobotRegistry
from armopt_server.store import PlanStore, open_store
from fastapi import APIRouter, Depends, FastAPI, HTTPException, Query, Request
from fastapi import Path as PathParam
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

if TYPE_CHECKING:
    from armopt_server.viewer import ViewerProcess

import armopt
from armopt.errors import ArmoptError, UnknownNameError

logger = logging.getLogger("armopt.server")

#: The error replies every route can send (each with an :class:`ErrorReply` body), for the OpenAPI document.
_ERRORS = {
    400: "the body is not JSON the service can read",
    401: "missing or wrong bearer token (when the service has ARMOPT_TOKEN)",
    404: "no such robot or plan",
    409: "a robot with this id exists already, or its collision geometry is still building",
    413: f"the request body exceeds {MAX_BODY} bytes",
    422: "the request is invalid: detail says which field and why",
    503: "the solver process died during the request (it was replaced; retry), the service is shutting down, or the viewer is not answering",
    504: "the solve overran its time limit (its process was replaced)",
}


def _responses(*codes: int) -> dict:
    return {c: {"model": ErrorReply, "description": _ERRORS[c]} for c in codes}


_ALL = (400, 401, 404, 413, 422, 503, 504)
PlanId = Annotated[str, PathParam(max_length=64, description="a plan id (from POST /v1/plan or GET /v1/plans)")]


def _json(data: dict) -> Response:
    """Encode once with orjson: the worker's reply is already JSON-ready data (``armopt.schema.dump``
    of the declared response type), and FastAPI's jsonable_encoder would walk every float of a
    trajectory again (measured: several ms a plan)."""
    return Response(orjson.dumps(data), media_type="application/json")


def token_matches(token: str, offered: bytes | str | None) -> bool:
    """Constant-time comparison of an offered secret with the token (no timing side channel)."""
    if offered is None:
        return False
    offered = offered.encode("utf-8", "surrogateescape") if isinstance(offered, str) else offered
    return secrets.compare_digest(offered, token.encode())


class _Guard:
    """The bearer token on every route but health, and the body limits: the body is read here,
    its bytes counted as they stream in (a chunked body has no Content-Length), 413 past
    :data:`MAX_BODY`; a JSON body nested deeper than :data:`limits.MAX_DEPTH` is refused (422)
    before any route parses it. A plain ASGI middleware: Starlette's ``@app.middleware("http")``
    wraps every request in extra tasks and streams (measured ~0.5 ms a request here)."""

    def __init__(self, app, service: Service):
        self.app, self.service = app, service

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope["headers"])
        token = self.service.token
        if token and scope["path"] != "/v1/health" and not token_matches(f"Bearer {token}", headers.get(b"authorization")):
            return await _reply(
                scope,
                receive,
                send,
                401,
                "missing or wrong bearer token: send 'Authorization: Bearer <ARMOPT_TOKEN>'",
                {"WWW-Authenticate": "Bearer"},
                close=True,
            )
        size = headers.get(b"content-length", b"")
        if size.isdigit() and int(size) > MAX_BODY:
            return await _reply(
                scope, receive, send, 413, f"request body of {int(size)} bytes exceeds the limit of {MAX_BODY} bytes", close=True
            )
        chunks, total, more = [], 0, True
        while more:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                return
            chunk = message.get("body", b"")
            total += len(chunk)
            if total > MAX_BODY:
                return await _reply(scope, receive, send, 413, f"request body exceeds the limit of {MAX_BODY} bytes", close=True)
            chunks.append(chunk)
            more = message.get("more_body", False)
        body = b"".join(chunks)
        kind = headers.get(b"content-type", b"")
        if body and (not kind or b"json" in kind):
            try:
                deep = limits.json_depth_exceeds(orjson.loads(body))
            except orjson.JSONDecodeError as exc:  # malformed JSON is the route's to report; too deep is ours
                if "utf-8" in str(exc).lower():
                    return await _reply(scope, receive, send, 400, f"the body is not UTF-8 text, so not JSON: {exc}")
                deep = "depth" in str(exc) or "recursion" in str(exc)
            if deep:
                return await _reply(scope, receive, send, 422, f"the JSON body nests arrays/objects deeper than {limits.MAX_DEPTH} levels")
        replayed = False

        async def replay():
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


def _messages(errors: Sequence[Any]) -> list[tuple[str, str]]:
    """(field, message) for each validation error, for ``detail``: pydantic's union-branch tags
    (``list[constrained-float]``) are left out of the field, and where a field of a union has a
    real complaint (a value out of range), the other branches' "should be a valid list" are too."""
    rows = []
    for e in errors:
        loc = [str(x) for x in e.get("loc", ()) if x != "body"]
        tagged = any(not (x.isidentifier() or x.isdigit()) for x in loc)
        field = ".".join(x for x in loc if x.isidentifier() or x.isdigit())
        rows.append((field, str(e.get("msg")), tagged and str(e.get("type", "")).endswith("_type")))
    real = {f for f, _, noise in rows if not noise}
    return [(f, m) for f, m, noise in rows if not (noise and any(r == f or r.startswith(f + ".") for r in real))]


async def _reply(scope, receive, send, status: int, detail: str, headers: dict | None = None, close: bool = False) -> None:
    headers = dict(headers or {})
    if close:  # the rest of the body is not read: the connection cannot carry another request
        headers["Connection"] = "close"
    await JSONResponse({"detail": detail}, status_code=status, headers=headers)(scope, receive, send)


class Service:
    """State shared by the routes: the pool, the store, the robots, the viewer."""

    def __init__(
        self,
        data_dir: Path,
        workers: int | None,
        token: str | None,
        viewer_host: str | None,
        viewer_port: int | None,
        demo: bool,
        store_url: str | None = None,
        ray_address: str | None = None,
    ):
        if token is not None and not token.isprintable():
            raise ValueError("ARMOPT_TOKEN must be printable text (it is sent in an HTTP header)")
        self.data_dir = Path(data_dir)
        self.store_url, self.ray_address = store_url, ray_address
        self.workers = workers
        self.token = token
        self.viewer_host, self.viewer_port = viewer_host, viewer_port
        self.demo = demo
        self._store: PlanStore | None = None
        self._registry: RobotRegistry | None = None
        self._pool: ProcessPool | None = None
        self.viewer: ViewerProcess | None = None
        self._robots: dict[str, armopt.Robot] = {}
        self._specs: dict = {}

    def _started(self, part):
        if part is None:
            raise RuntimeError("the service has not started (its lifespan starts the store, registry and pool)")
        return part

    @property
    def store(self) -> PlanStore:
        return self._started(self._store)

    @property
    def registry(self) -> RobotRegistry:
        return self._started(self._registry)

    @property
    def pool(self) -> ProcessPool:
        return self._started(self._pool)

    async def start(self) -> None:
        self._store = open_store(self.data_dir, self.store_url)
        self._registry = RobotRegistry(self.data_dir, shared=self.store if getattr(self.store, "shares_robots", False) else None)
        initializers = [(worker.exit_with_parent, (os.getpid(),)), (worker.warm_up, ())]
        if self.viewer_port is not None:
            from armopt_server.viewer import ViewerProcess

            self.viewer = ViewerProcess(
                self.viewer_host or "127.0.0.1",
                self.viewer_port,
                self.data_dir,
                multiprocessing.get_context("spawn"),
                os.getpid(),
                token=self.token,
                store_url=self.store_url,
            )
            initializers.append((worker.send_progress_to, (self.viewer.queue,)))
        if self.ray_address:  # solvers as Ray actors (each warms up when it starts)
            from armopt_server.ray_pool import RayPool

            self._pool = RayPool(self.workers, self.ray_address)
            self.workers = self.pool.workers
        else:
            self._pool = ProcessPool(self.workers, initializers)
        await self.pool.broadcast(os.getpid)  # answered once every process has run its initializers
        if self.viewer is not None:
            await asyncio.get_running_loop().run_in_executor(None, self.viewer.wait_ready)
        if self.demo and self.store.latest_id() is None:
            await self.demo_plan()
        if self.viewer is not None and self.store.latest_id() is not None:
            self.viewer.new_plan(self.store.latest_id())
        where = f"; viewer at http://{self.viewer_host or '127.0.0.1'}:{self.viewer.port}/" if self.viewer is not None else ""
        if where and self.token:
            where += "?token=<ARMOPT_TOKEN> (the viewer needs the token too)"
        logger.info("armopt service ready: %d workers, data in %s%s", self.workers, self.data_dir, where)

    async def stop(self) -> None:
        """Stop everything, each step on its own: one failing must not leave processes behind."""
        steps = []
        if self._pool is not None:
            steps.append(("pool", self._pool.shutdown))
        if self.viewer is not None:
            steps.append(("viewer", self.viewer.close))
        if self._registry is not None:
            steps.append(("registry", self._registry.close))
        if self._store is not None:
            steps.append(("store", self._store.close))
        for name, step in steps:
            try:
                step()
            except Exception:
                logger.exception("stopping the %s failed", name)

    async def viewer_call(self, method: str, *args):
        """``state``/``show`` on the viewer process, off the event loop."""
        if self.viewer is None:
            raise HTTPException(404, "the viewer is not running (start with --viewer-port)")
        try:
            return await asyncio.get_running_loop().run_in_executor(None, getattr(self.viewer, method), *args)
        except (TimeoutError, RuntimeError) as exc:
            raise HTTPException(503, f"the viewer is not answering: {exc}") from None

    async def stored(self, fn, *args, **kw):
        """A call to the plan store (SQLite or PostgreSQL: file or network I/O), in a worker thread."""
        return await run_in_threadpool(fn, *args, **kw)

    async def spec(self, robot_id: str, wait: float = 0.0):
        """The registered robot's spec. The registry's lookup may read the disk or the shared
        store, so it runs off the loop; a spec once found does not change (an id is registered once;
        only a failed build, never returned, frees it) and is kept here, so later requests pay no
        thread hop. A robot whose collision geometry is still building is waited for up to
        ``wait`` s, then :class:`RobotBuilding` (a 409)."""
        spec = self._specs.get(robot_id)
        if spec is not None:
            return spec
        deadline = time.monotonic() + wait
        while True:
            try:
                spec = await run_in_threadpool(self.registry.get, robot_id)
            except RobotBuilding:
                if time.monotonic() >= deadline:
                    raise
                await asyncio.sleep(0.1)
                continue
            self._specs[robot_id] = spec
            return spec

    def remember(self, robot_id: str, robot: armopt.Robot) -> None:
        self._robots[robot_id] = robot

    def robot(self, robot_id: str) -> armopt.Robot:
        """The loaded robot (loads it the first time: call it off the event loop)."""
        if robot_id not in self._robots:
            self._robots[robot_id] = self.registry.get(robot_id).load()
        return self._robots[robot_id]

    def health(self) -> dict:
        state = self.pool.state()
        ok = state["alive"] == state["workers"]
        return {"status": "ok" if ok else "degraded", "version": armopt.__version__, **state}

    async def run(self, fn, *args, timeout: float) -> dict:
        try:
            out = await self.pool.call(fn, *args, timeout=timeout)
        except SolveTimeout:
            raise HTTPException(
                504,
                f"the solve did not finish within {timeout:.0f} s (its process was restarted); lower options.time_limit or simplify the request",
            ) from None
        except ShuttingDown as exc:
            raise HTTPException(503, str(exc), headers={"Retry-After": "5"}) from None
        except WorkerDied:
            raise HTTPException(
                503, "the solver process died during this request; it has been restarted, so the request can be retried"
            ) from None
        except CallFailed as exc:
            raise HTTPException(422, str(exc)) from None
        if "error" in out:
            err = out["error"]
            raise HTTPException(404 if err["kind"] == "not_found" else 422, f"{err['type']}: {err['message']}")
        return out

    async def demo_plan(self) -> None:
        from armopt.assets import DEFAULT_ROBOT, DEFAULT_SCENE, scene_path

        bench = orjson.loads(scene_path(DEFAULT_SCENE).read_bytes())
        bench["robot"] = DEFAULT_ROBOT
        try:
            await self.plan(PlanRequest.model_validate(bench))  # the reply is not needed
        except HTTPException as exc:
            logger.warning("demo plan failed: %s", exc.detail)

    async def plan(self, req: PlanRequest) -> tuple[bytes, dict[str, float]]:
        """Run one plan and store it: its response (JSON) and where the time went [s].

        The plan is in the store (committed: it survives the service being killed) before the
        reply is sent, so every plan whose reply arrived can be fetched, also after a restart.
        """
        t0, arrived = time.perf_counter(), time.monotonic()
        spec = await self.spec(req.robot, wait=req.options.time_limit)  # a robot still building: waited for
        plan_id = uuid.uuid4().hex[:12]
        timeout = req.options.time_limit + limits.TIME_LIMIT_MARGIN
        # The solver sends its iterates to the viewer (from local processes only, not from Ray actors).
        live = self.viewer is not None and self.viewer.alive and getattr(self.pool, "local", True)
        out = await self.run(worker.plan, spec, req, plan_id, live, arrived, timeout=timeout)
        created = time.time()
        await self.stored(
            self.store.put,
            plan_id,
            req.robot,
            req.model_dump_json(),
            out["json"].decode(),
            success=out["success"],
            status=out["status"],
            created=created,
        )
        if self.viewer is not None:
            self.viewer.new_plan(plan_id)
        head = orjson.dumps({"id": plan_id, "created": created, "robot": req.robot})
        times = {"solve": time.perf_counter() - t0, "worker": out["worker_time"], "plan": out["plan_time"]}
        return b"".join((head[:-1], b",", memoryview(out["json"])[1:])), times


# ------------------------------------------------------------------------------------ routes


async def service(request: Request) -> Service:
    """The app's :class:`Service` (a dependency of every route). ``async``: FastAPI runs a plain
    function dependency in a worker thread, a hop measured at 0.3-2.5 ms a request here."""
    return request.app.state.service


Svc = Annotated[Service, Depends(service)]

system = APIRouter(prefix="/v1", tags=["service"])
robots = APIRouter(prefix="/v1/robots", tags=["robots"])
plans = APIRouter(prefix="/v1", tags=["plans"])
tools = APIRouter(prefix="/v1", tags=["kinematics, timing and collision"])
viewer = APIRouter(prefix="/v1/viewer", tags=["viewer"])


@system.get("/health", response_model=Health, responses=_responses(400, 413))
async def health(svc: Svc):
    """Liveness and the solver pool's state; never needs the token. ``status`` is "degraded"
    while a solver process is down."""
    return svc.health()


@robots.get("", response_model=list[RobotInfo], responses=_responses(*_ALL))
async def list_robots(svc: Svc):
    """Bundled and registered robots with their joint names and limits."""
    return await run_in_threadpool(lambda: [svc.registry.describe(i, svc.robot) for i in svc.registry.ids()])


@robots.get("/{robot_id}", response_model=RobotInfo, responses=_responses(*_ALL))
async def get_robot(robot_id: Annotated[str, PathParam(max_length=128, description="a robot id")], svc: Svc):
    """One robot; ``geometry`` is "building" while its collision geometry is built after
    registration, then "ready", or "failed" with ``geometry_error``."""
    return await run_in_threadpool(svc.registry.describe, robot_id, svc.robot)


@robots.post("", status_code=201, response_model=RobotInfo, responses=_responses(*_ALL, 409))
async def register_robot(reg: RobotRegistration, svc: Svc):
    """Register a robot from URDF/SRDF text and its mesh files (base64), stored under the data dir.
    Answered once the robot is checked, with ``"geometry": "building"``: its collision geometry
    is built in the background (``GET /v1/robots/{id}`` reports it; plans wait for it)."""
    spec, robot = await run_in_threadpool(
        svc.registry.register, reg.id, reg.urdf, reg.srdf, reg.files, reg.base_link, reg.tip_link, reg.derive_srdf
    )
    svc.remember(spec.id, robot)  # joints, limits and frames (without collision geometry: GET /v1/robots reads these only)
    return svc.registry.describe(spec.id, svc.robot)


@plans.post("/plan", response_model=PlanReply, responses=_responses(*_ALL, 409))
async def plan(req: PlanRequest, svc: Svc):
    """Plan a motion. Body: the bench problem format with ``robot`` an id (see ``GET /v1/robots``).
    ``options`` is :class:`armopt.PlanOptions`: what it leaves out keeps the library's defaults.
    The reply comes once the plan is stored."""
    body, times = await svc.plan(req)
    timing = ", ".join(f"{k};dur={v * 1000:.2f}" for k, v in times.items())
    return Response(body, media_type="application/json", headers={"Server-Timing": timing})


@plans.get("/plans/{plan_id}", response_model=StoredPlan, responses=_responses(*_ALL))
async def get_plan(plan_id: PlanId, svc: Svc):
    """A stored plan with its request."""
    record = await svc.stored(svc.store.get, plan_id)
    if record is None:
        raise HTTPException(404, f"no plan with id {plan_id!r}; GET /v1/plans lists them")
    return _json(record)


@plans.get("/plans", response_model=PlanList, responses=_responses(*_ALL))
async def list_plans(
    svc: Svc,
    limit: int = Query(20, ge=1, le=limits.MAX_PAGE, description="plans per page"),
    offset: int = Query(0, ge=0, le=limits.MAX_OFFSET, description="plans to skip (newest first)"),
):
    """Stored plans, newest first."""
    items, total = await svc.stored(svc.store.list, limit, offset)
    return {"items": items, "total": total, "limit": limit, "offset": offset}


@tools.post("/ik", response_model=IKReply, responses=_responses(*_ALL, 409))
async def ik(req: IKRequest, svc: Svc):
    """Inverse kinematics for a pose of a frame (default: the tip link)."""
    spec = await svc.spec(req.robot, wait=limits.ROUTE_TIME_LIMIT)  # (a robot still building: waited for)
    return _json(await svc.run(worker.ik, spec, req, timeout=limits.ROUTE_TIME_LIMIT))


@tools.post("/timing", response_model=TimingReply, responses=_responses(*_ALL, 409))
async def timing(req: TimingRequest, svc: Svc):
    """Time-parameterize a joint path within velocity and acceleration limits."""
    spec = await svc.spec(req.robot, wait=limits.ROUTE_TIME_LIMIT) if req.robot is not None else None
    return _json(await svc.run(worker.timing, spec, req, timeout=limits.ROUTE_TIME_LIMIT))


@tools.post("/check", response_model=CheckReply, responses=_responses(*_ALL, 409))
async def check(req: CheckRequest, svc: Svc):
    """Collision check of a configuration (distances, contacts) or of a path (continuous)."""
    spec = await svc.spec(req.robot, wait=limits.ROUTE_TIME_LIMIT)
    return _json(await svc.run(worker.check, spec, req, timeout=limits.ROUTE_TIME_LIMIT))


@viewer.get("", response_model=ViewerState, responses=_responses(*_ALL))
async def viewer_state(svc: Svc):
    """What the viewer shows (for scripts and tests); it reflects every plan answered before."""
    return await svc.viewer_call("state")


@viewer.post("/show/{plan_id}", response_model=ViewerState, responses=_responses(*_ALL))
async def viewer_show(plan_id: PlanId, svc: Svc):
    """Show a stored plan in the viewer."""
    state = await svc.viewer_call("show", plan_id)
    if state is None:
        raise HTTPException(404, f"no plan with id {plan_id!r}")
    return state


# ------------------------------------------------------------------------------------ errors


async def _invalid(request: Request, exc: RequestValidationError):
    msgs = [f"{where}: {msg}" if where else msg for where, msg in _messages(exc.errors())]
    # Only location, message and type: the offending input itself may not be JSON (NaN, bytes).
    errors = [{"loc": [str(x) for x in e.get("loc", ())], "msg": str(e.get("msg")), "type": str(e.get("type"))} for e in exc.errors()[:20]]
    return JSONResponse({"detail": "; ".join(msgs[:10]) or "invalid request", "errors": errors}, status_code=422)


async def _http_error(request: Request, exc: StarletteHTTPException):
    headers = dict(exc.headers or {})
    if exc.status_code == 405:  # every method of the path (Starlette names only its first route's)
        methods = sorted(
            {
                m
                for r in request.app.routes
                if getattr(r, "path", None) and r.matches(request.scope)[0].name != "NONE"
                for m in r.methods or ()
            }
        )
        headers["Allow"] = ", ".join(methods)
    return JSONResponse({"detail": str(exc.detail)}, status_code=exc.status_code, headers=headers)


async def _exists(request: Request, exc: RobotExists | RobotBuilding):
    return JSONResponse({"detail": str(exc)}, status_code=409)


async def _unknown(request: Request, exc: UnknownNameError):
    return JSONResponse({"detail": str(exc)}, status_code=404 if exc.kind == "robot" else 422)


async def _armopt_error(request: Request, exc: ArmoptError):
    return JSONResponse({"detail": f"{type(exc).__name__}: {exc}"}, status_code=422)


def create_app(
    data_dir: str | Path = "armopt-data",
    *,
    workers: int | None = None,
    token: str | None = None,
    viewer_host: str | None = "127.0.0.1",
    viewer_port: int | None = None,
    demo: bool = False,
    store: str | None = None,
    ray: str | None = None,
) -> FastAPI:
    """The FastAPI app.

    Args:
        data_dir: where the SQLite plan store and registered robots live.
        workers: solver processes (default: the machine's cores).
        token: if set (default: ``$ARMOPT_TOKEN``), every route but ``/v1/health`` needs
            ``Authorization: Bearer <token>``.
        viewer_port: start the Viser viewer on this port (None: no viewer).
        demo: plan the bundled default scene at start when the store is empty.
        store: None (plans in SQLite under ``data_dir``) or a ``postgresql://`` URL: plans and
            registered robots in PostgreSQL, shared by every instance given the same URL.
        ray: run the solvers as Ray actors on this cluster (``auto``, ``host:port``, ``ray://...``,
            or ``local`` for a new local one); ``workers`` then defaults to the cluster's CPUs.
    """
    svc = Service(
        Path(data_dir),
        workers or (None if ray else os.cpu_count() or 1),
        token if token is not None else os.environ.get("ARMOPT_TOKEN") or None,
        viewer_host,
        viewer_port,
        demo,
        store,
        ray,
    )

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        await svc.start()
        yield
        await svc.stop()

    app = FastAPI(
        title="armopt",
        version=armopt.__version__,
        description="Trajectory optimization for robot arms (TrajOpt-style SCO), IK, time parameterization and collision checks.",
        lifespan=lifespan,
    )
    app.state.service = svc
    app.add_middleware(_Guard, service=svc)
    # Starlette types every handler as taking Exception, though it calls each with its own class.
    app.add_exception_handler(RequestValidationError, _invalid)  # type: ignore[arg-type]
    app.add_exception_handler(StarletteHTTPException, _http_error)  # type: ignore[arg-type]
    app.add_exception_handler(RobotExists, _exists)
    app.add_exception_handler(RobotBuilding, _exists)
    app.add_exception_handler(UnknownNameError, _unknown)  # type: ignore[arg-type]
    app.add_exception_handler(ArmoptError, _armopt_error)  # type: ignore[arg-type]
    for router in (system, robots, plans, tools, viewer):
        app.include_router(router)
    return app


def serve(
    host: str = "127.0.0.1",
    port: int = 8000,
    viewer_port: int | None = 8080,
    data_dir: str | Path = "armopt-data",
    workers: int | None = None,
    demo: bool = True,
    log_level: str = "info",
    viewer_host: str = "127.0.0.1",
    store: str | None = None,
    ray: str | None = None,
) -> None:
    """Run the service (blocking). The viewer binds ``viewer_host`` (default this machine only,
    whatever ``host`` the API binds); with ``$ARMOPT_TOKEN`` it needs the token too. ``store`` and
    ``ray`` as in :func:`create_app`."""
    import uvicorn

    app = create_app(data_dir, workers=workers, viewer_host=viewer_host, viewer_port=viewer_port, demo=demo, store=store, ray=ray)
    # uvicorn re-raises SIGTERM once it has shut down gracefully. Leave through Python then, so that
    # exit handlers run (multiprocessing's unlink the viewer queue's semaphores; killed by the signal,
    # the process would leave that to its resource tracker, which warns of a leak).
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))

    # At a SIGTERM the solver pool closes at once: a solve in flight is answered 503 "shutting down"
    # and no solver is started again, so the stop does not wait on a long solve (uvicorn alone would
    # wait its graceful timeout, then cancel the request into a plain-text 500).
    class Server(uvicorn.Server):
        def handle_exit(self, sig, frame) -> None:
            super().handle_exit(sig, frame)
            pool = app.state.service._pool
            if pool is not None:
                pool.close_soon()

    config = uvicorn.Config(app, host=host, port=port, log_level=log_level, timeout_graceful_shutdown=5)
    Server(config).run()
