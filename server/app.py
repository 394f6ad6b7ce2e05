"""The REST API. ``create_app`` builds it; ``serve`` runs it with uvicorn and the viewer.

Solves run in a process pool sized to the machine, each with a time limit, so a slow plan never
blocks health checks or other requests. Plans go to SQLite under the data directory.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import os
import signal
import sys
import time
import uuid
from collections.abc import Awaitable, Callable
from contextlib import asynccontextmanager
from pathlib import Path

import orjson
from armopt_server import worker
from armopt_server.models import CheckRequest, IKRequest, PlanRequest, RobotRegistration, TimingRequest
from armopt_server.pool import ProcessPool, SolveTimeout, WorkerDied
from armopt_server.registry import RobotRegistry, robot_info
from armopt_server.store import PlanStore, open_store
from fastapi import FastAPI, HTTPException, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.background import BackgroundTask

import armopt
from armopt.errors import ArmoptError, UnknownNameError

logger = logging.getLogger("armopt.server")

#: Largest request body [bytes] (robot registration carries meshes).
MAX_BODY = 200 * 1024 * 1024
#: Seconds a solve may take beyond its own time limit before the request gives up.
TIMEOUT_MARGIN = 30.0


def _json(data: dict) -> Response:
    """Encode once with orjson: the library's to_dict() is already JSON-ready, and FastAPI's
    jsonable_encoder would walk every float of a trajectory again (measured: several ms a plan)."""
    return Response(orjson.dumps(data, option=orjson.OPT_SERIALIZE_NUMPY), media_type="application/json")


class _Guard:
    """The body-size limit, and the bearer token on every route but health. A plain ASGI
    middleware: Starlette's ``@app.middleware("http")`` wraps every request in extra tasks and
    streams (measured ~0.5 ms a request here)."""

    def __init__(self, app, service: Service):
        self.app, self.service = app, service

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope["headers"])
        size = headers.get(b"content-length", b"")
        if size.isdigit() and int(size) > MAX_BODY:
            response = JSONResponse({"detail": f"request body of {int(size)} bytes exceeds the limit of {MAX_BODY} bytes"}, status_code=413)
            return await response(scope, receive, send)
        token = self.service.token
        if token and scope["path"] != "/v1/health" and headers.get(b"authorization") != f"Bearer {token}".encode():
            response = JSONResponse(
                {"detail": "missing or wrong bearer token: send 'Authorization: Bearer <ARMOPT_TOKEN>'"},
                status_code=401,
                headers={"WWW-Authenticate": "Bearer"},
            )
            return await response(scope, receive, send)
        await self.app(scope, receive, send)


class Service:
    """State shared by the routes: the pool, the store, the robots, the viewer."""

    def __init__(
        self,
        data_dir: Path,
        workers: int,
        token: str | None,
        viewer_host: str | None,
        viewer_port: int | None,
        demo: bool,
        store_url: str | None = None,
        ray_address: str | None = None,
    ):
        self.data_dir = Path(data_dir)
        self.store_url, self.ray_address = store_url, ray_address
        self.workers = workers
        self.token = token
        self.viewer_host, self.viewer_port = viewer_host, viewer_port
        self.demo = demo
        self.store: PlanStore | None = None
        self.registry: RobotRegistry | None = None
        self.pool: ProcessPool | None = None
        self.viewer = None
        self._robots: dict[str, armopt.Robot] = {}

    async def start(self) -> None:
        self.store = open_store(self.data_dir, self.store_url)
        self.registry = RobotRegistry(self.data_dir, shared=self.store if getattr(self.store, "shares_robots", False) else None)
        initializers = [(worker.exit_with_parent, (os.getpid(),)), (worker.warm_up, ())]
        if self.viewer_port is not None:
            from armopt_server.viewer import ViewerProcess

            self.viewer = ViewerProcess(
                self.viewer_host or "127.0.0.1",
                self.viewer_port,
                self.data_dir,
                multiprocessing.get_context("spawn"),
                os.getpid(),
                store_url=self.store_url,
            )
            initializers.append((worker.send_progress_to, (self.viewer.queue,)))
        if self.ray_address:  # solvers as Ray actors (each warms up when it starts)
            from armopt_server.ray_pool import RayPool

            self.pool = RayPool(self.workers, self.ray_address)
            self.workers = self.pool.workers
        else:
            self.pool = ProcessPool(self.workers, initializers)
        await self.pool.broadcast(os.getpid)  # answered once every process has run its initializers
        if self.viewer is not None:
            await asyncio.get_running_loop().run_in_executor(None, self.viewer.wait_ready)
        if self.demo and self.store.latest_id() is None:
            await self.demo_plan()
        if self.viewer is not None and self.store.latest_id() is not None:
            self.viewer.new_plan(self.store.latest_id())
        where = f"; viewer at http://{self.viewer_host or '127.0.0.1'}:{self.viewer.port}" if self.viewer is not None else ""
        logger.info("armopt service ready: %d workers, data in %s%s", self.workers, self.data_dir, where)

    async def stop(self) -> None:
        """Stop everything, each step on its own: one failing must not leave processes behind."""
        steps = []
        if self.pool is not None:
            steps.append(("pool", self.pool.shutdown))
        if self.viewer is not None:
            steps.append(("viewer", self.viewer.close))
        if self.store is not None:
            steps.append(("store", self.store.close))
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

    def remember(self, robot_id: str, robot: armopt.Robot) -> None:
        self._robots[robot_id] = robot

    def robot(self, robot_id: str) -> armopt.Robot:
        if robot_id not in self._robots:
            self._robots[robot_id] = self.registry.get(robot_id).load()
        return self._robots[robot_id]

    async def run(self, fn, *args, timeout: float) -> dict:
        try:
            out = await self.pool.call(fn, *args, timeout=timeout)
        except SolveTimeout:
            raise HTTPException(
                504,
                f"the solve did not finish within {timeout:.0f} s (its process was restarted); lower options.time_limit or simplify the request",
            ) from None
        except WorkerDied:
            raise HTTPException(
                503, "the solver process died during this request; it has been restarted, so the request can be retried"
            ) from None
        if "error" in out:
            err = out["error"]
            raise HTTPException(404 if err["kind"] == "not_found" else 422, f"{err['type']}: {err['message']}")
        return out

    async def demo_plan(self) -> None:
        from armopt.assets import DEFAULT_ROBOT, DEFAULT_SCENE, scene_path

        bench = orjson.loads(scene_path(DEFAULT_SCENE).read_bytes())
        bench["robot"] = DEFAULT_ROBOT
        try:
            _, _, keep = await self.plan(PlanRequest.model_validate(bench))  # the reply is not needed
            await keep()
        except HTTPException as exc:
            logger.warning("demo plan failed: %s", exc.detail)

    async def plan(self, req: PlanRequest) -> tuple[bytes, dict[str, float], Callable[[], Awaitable[None]]]:
        """Run one plan: its response (JSON), where the time went [s], and ``keep``, which stores
        it and shows it in the viewer.

        The route sends the response first and then awaits ``keep`` without yielding to the event
        loop in between, so no other request (a ``GET /v1/plans/{id}`` that follows at once) can run
        before the plan is stored, and the client does not wait for the write.
        """
        t0 = time.perf_counter()
        spec = self.registry.get(req.robot)
        plan_id = uuid.uuid4().hex[:12]
        timeout = req.options.time_limit + TIMEOUT_MARGIN
        # The solver sends its iterates to the viewer (from local processes only, not from Ray actors).
        live = self.viewer is not None and self.viewer.alive and getattr(self.pool, "local", True)
        out = await self.run(worker.plan, spec, req, plan_id, live, timeout=timeout)
        created = time.time()

        async def keep() -> None:
            try:
                self.store.put(
                    plan_id,
                    req.robot,
                    req.model_dump_json(),
                    out["json"].decode(),
                    success=out["success"],
                    status=out["status"],
                    created=created,
                )
            except Exception:
                logger.exception("plan %s could not be stored", plan_id)
                return
            if self.viewer is not None:
                self.viewer.new_plan(plan_id)

        head = orjson.dumps({"id": plan_id, "created": created, "robot": req.robot})
        times = {"solve": time.perf_counter() - t0, "worker": out["worker_time"], "plan": out["plan_time"]}
        return b"".join((head[:-1], b",", memoryview(out["json"])[1:])), times, keep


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

    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, exc: RequestValidationError):
        msgs = []
        for e in exc.errors():
            where = ".".join(str(x) for x in e.get("loc", ()) if x != "body")
            msgs.append(f"{where}: {e.get('msg')}" if where else str(e.get("msg")))
        # Only location, message and type: the offending input itself may not be JSON (NaN, bytes).
        errors = [
            {"loc": [str(x) for x in e.get("loc", ())], "msg": str(e.get("msg")), "type": str(e.get("type"))} for e in exc.errors()[:20]
        ]
        return JSONResponse({"detail": "; ".join(msgs[:10]) or "invalid request", "errors": errors}, status_code=422)

    @app.exception_handler(UnknownNameError)
    async def unknown(request: Request, exc: UnknownNameError):
        return JSONResponse({"detail": str(exc)}, status_code=404 if exc.kind == "robot" else 422)

    @app.exception_handler(ArmoptError)
    async def armopt_error(request: Request, exc: ArmoptError):
        return JSONResponse({"detail": f"{type(exc).__name__}: {exc}"}, status_code=422)

    @app.get("/v1/health")
    async def health():
        """Liveness; never needs the token."""
        return {"status": "ok", "version": armopt.__version__, "workers": svc.workers}

    @app.get("/v1/robots")
    async def robots():
        """Bundled and registered robots with their joint names and limits."""
        return [robot_info(svc.registry.get(i), svc.robot(i)) for i in svc.registry.ids()]

    @app.post("/v1/robots", status_code=201)
    async def register(reg: RobotRegistration):
        """Register a robot from URDF/SRDF text and its mesh files (base64), stored under the data dir."""
        loop = asyncio.get_running_loop()
        spec, robot = await loop.run_in_executor(
            None, lambda: svc.registry.register(reg.id, reg.urdf, reg.srdf, reg.files, reg.base_link, reg.tip_link)
        )
        svc.remember(spec.id, robot)
        return robot_info(spec, robot)

    @app.post("/v1/plan")
    async def plan(req: PlanRequest):
        """Plan a motion. Body: the bench problem format with ``robot`` an id (see ``GET /v1/robots``)."""
        body, times, keep = await svc.plan(req)
        timing = ", ".join(f"{k};dur={v * 1000:.2f}" for k, v in times.items())
        if getattr(svc.store, "shared", False):  # another instance may be asked for it as soon as the client has the reply
            await keep()
            return Response(body, media_type="application/json", headers={"Server-Timing": timing})
        return Response(body, media_type="application/json", headers={"Server-Timing": timing}, background=BackgroundTask(keep))

    @app.get("/v1/plans/{plan_id}")
    async def get_plan(plan_id: str):
        record = svc.store.get(plan_id)
        if record is None:
            raise HTTPException(404, f"no plan with id {plan_id!r}; GET /v1/plans lists them")
        return _json(record)

    @app.get("/v1/plans")
    async def list_plans(limit: int = Query(20, ge=1, le=500), offset: int = Query(0, ge=0)):
        items, total = svc.store.list(limit, offset)
        return {"items": items, "total": total, "limit": limit, "offset": offset}

    @app.post("/v1/ik")
    async def ik(req: IKRequest):
        return _json(await svc.run(worker.ik, svc.registry.get(req.robot), req.model_dump(mode="json"), timeout=60.0))

    @app.post("/v1/timing")
    async def timing(req: TimingRequest):
        spec = svc.registry.get(req.robot) if req.robot is not None else None
        return _json(await svc.run(worker.timing, spec, req.model_dump(mode="json"), timeout=60.0))

    @app.post("/v1/check")
    async def check(req: CheckRequest):
        return _json(await svc.run(worker.check, svc.registry.get(req.robot), req.model_dump(mode="json"), timeout=60.0))

    @app.get("/v1/viewer")
    async def viewer_state():
        """What the viewer shows (for scripts and tests); it reflects every plan answered before."""
        return await svc.viewer_call("state")

    @app.post("/v1/viewer/show/{plan_id}")
    async def viewer_show(plan_id: str):
        state = await svc.viewer_call("show", plan_id)
        if state is None:
            raise HTTPException(404, f"no plan with id {plan_id!r}")
        return state

    return app


def serve(
    host: str = "127.0.0.1",
    port: int = 8000,
    viewer_port: int | None = 8080,
    data_dir: str | Path = "armopt-data",
    workers: int | None = None,
    demo: bool = True,
    log_level: str = "info",
    store: str | None = None,
    ray: str | None = None,
) -> None:
    """Run the service (blocking); ``store`` and ``ray`` as in :func:`create_app`."""
    import uvicorn

    app = create_app(data_dir, workers=workers, viewer_host=host, viewer_port=viewer_port, demo=demo, store=store, ray=ray)
    # uvicorn re-raises SIGTERM once it has shut down gracefully. Leave through Python then, so that
    # exit handlers run (multiprocessing's unlink the viewer queue's semaphores; killed by the signal,
    # the process would leave that to its resource tracker, which warns of a leak).
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))
    uvicorn.run(app, host=host, port=port, log_level=log_level)
