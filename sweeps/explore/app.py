"""The explorer's ASGI application (starlette): the page, its bundled scripts and a JSON API.

The page (static/index.html, static/explore.js) draws with plotly.js, served from the `plotly`
package's own copy (no CDN: it works offline). Every number comes from the API, which calls the
library (`sweeps.explore.compute`); the browser computes nothing of the theory.

Safety on a shared machine (docs/explore.md):

* only GET, only the routes below, a query string of at most MAX_QUERY bytes and only the known
  parameters; every value is checked by the CLI's validation (the `Backend` the command passes
  in), so a bad one is a 400 with one line naming the parameter and its range;
* every computation runs in a worker thread, at most MAX_RUNNING at once (a slider move's view
  and isochrones compute side by side on two cores): at most MAX_PENDING requests wait, each
  at most BUSY_WAIT_S for a slot (else 503), and a request is answered within its timeout
  (503 after it; the work per request is bounded by fixed array sizes, so the thread finishes
  soon after);
* the event loop never computes, so the page, the health check and other requests stay
  served while one computes; an unexpected exception is a 500 with one line, never a crash.
"""

from __future__ import annotations

import math
import tempfile
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import anyio
import orjson  # JSON of the views: about 10x faster than the standard library's encoder
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from sweeps.explore import compute

MAX_QUERY = 2048  # bytes of query string
MAX_PENDING = 8  # requests waiting for or holding a compute slot
MAX_RUNNING = 2  # computations at once (the view and the isochrones of one update)
BUSY_WAIT_S = 20.0  # longest wait for a compute slot
TIMEOUT_S = {"view": 30.0, "trajectory": 60.0, "sets": 120.0}
JOINT_FIELDS = ("mode", "stiffness", "inertia", "damping", "joint_damping", "phi_max", "u_max")
JOINT_FIELDS += ("sqrt_esl",)
STATIC = resources.files("sweeps.explore") / "static"


class ParamError(ValueError):
    """A refused request parameter: `field` (the API name) and a one-line message."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field
        self.message = message


class Busy(RuntimeError):
    pass


@dataclass(frozen=True)
class Backend:
    """What the app needs from the command line layer (sweeps.cli.explore builds it, so that
    the checks and outputs are exactly those of the CLI):

    joint: query parameters -> (reachset Joint, the parameters as the CLI would spell them);
        raises ParamError.
    solve: (joint, problem, qdot, phi) -> the `reachset solve` record of that state.
    write_sets: (joint, params, path) -> writes the NetCDF of `reachset sets --no-raster`.
    ranges: the slider ranges and defaults the page offers (API names).
    initial: the joint parameters the page starts with.
    """

    joint: Callable[[Mapping[str, str]], tuple]
    solve: Callable
    write_sets: Callable
    ranges: dict
    initial: dict
    warm: Callable[[], None] = lambda: None
    state: dict = field(default_factory=lambda: {"ready": False, "stage": "starting"})


def _error(status: int, message: str, field: str | None = None) -> JSONResponse:
    return JSONResponse({"error": message, "field": field}, status_code=status)


class Compute:
    """At most MAX_RUNNING computations at once; bounded queue; a timeout per request."""

    def __init__(self):
        self.slots = threading.BoundedSemaphore(MAX_RUNNING)
        self.pending = 0
        self.count = threading.Lock()

    async def run(self, fn: Callable, timeout: float):
        with self.count:
            if self.pending >= MAX_PENDING:
                raise Busy(f"busy: {self.pending} requests are waiting; try again")
            self.pending += 1

        def guarded():
            if not self.slots.acquire(timeout=BUSY_WAIT_S):
                raise Busy(f"busy: the explorer computed for more than {BUSY_WAIT_S:g} s")
            try:
                return fn()
            finally:
                self.slots.release()

        try:
            with anyio.fail_after(timeout):
                return await anyio.to_thread.run_sync(guarded, abandon_on_cancel=True)
        except TimeoutError:
            raise Busy(f"timed out after {timeout:g} s") from None
        finally:
            with self.count:
                self.pending -= 1


def _float(query: Mapping[str, str], name: str, lo: float, hi: float) -> float:
    raw = query.get(name)
    if raw is None:
        raise ParamError(name, f"{name}: missing")
    try:
        x = float(raw)
    except ValueError:
        raise ParamError(name, f"{name}: must be a number, got {raw[:40]!r}") from None
    if not (math.isfinite(x) and lo <= x <= hi):
        raise ParamError(name, f"{name}: must lie in [{lo:g}, {hi:g}], got {raw[:40]}")
    return x


def create_app(backend: Backend) -> Starlette:
    """The explorer application for `backend` (see Backend)."""
    engine = Compute()
    regions: dict = {}

    def check_query(request: Request, allowed: tuple[str, ...]):
        if len(request.url.query.encode()) > MAX_QUERY:
            raise ParamError("query", f"query string longer than {MAX_QUERY} bytes")
        unknown = sorted(set(request.query_params) - set(allowed))
        if unknown:
            raise ParamError(
                unknown[0],
                f"{unknown[0]!r}: unknown parameter (allowed: {', '.join(allowed) or 'none'})",
            )
        for name in request.query_params:  # a second value is not silently the one taken
            if len(request.query_params.getlist(name)) > 1:
                raise ParamError(name, f"{name}: given more than once")
        return request.query_params

    def joint_of(query):
        return backend.joint({k: query[k] for k in JOINT_FIELDS if k in query})

    async def guarded(request: Request, allowed: tuple, handler, timeout: float):
        try:
            query = check_query(request, allowed)
            return await handler(query, timeout)
        except ParamError as err:
            return _error(400, err.message, err.field)
        except Busy as err:
            return _error(503, str(err))
        except Exception as err:  # a defect: one line, the server stays up
            return _error(500, f"internal error: {type(err).__name__}: {str(err)[:200]}")

    async def index(request: Request):
        return FileResponse(str(STATIC / "index.html"), media_type="text/html")

    async def plotly_js(request: Request):
        return FileResponse(str(resources.files("plotly") / "package_data" / "plotly.min.js"))

    async def health(request: Request):
        async def handle(query, timeout):
            return JSONResponse(dict(backend.state))

        return await guarded(request, (), handle, 0.0)

    async def config(request: Request):
        async def handle(query, timeout):
            return JSONResponse({"ranges": backend.ranges, "initial": backend.initial})

        return await guarded(request, (), handle, 0.0)

    def timed_view(fn: Callable, name: str):
        """A GET route answering fn(joint) with the joint's `params`, the computation's wall
        and CPU time (every thread of the process) and a Server-Timing header (compute, JSON
        encoding)."""

        async def route(request: Request):
            async def handle(query, timeout):
                t_recv = 1e3 * time.time()
                joint, params = joint_of(query)

                def run():  # computed and encoded in the worker thread
                    t0, c0 = time.perf_counter(), time.process_time()
                    t_start = 1e3 * time.time()
                    out = fn(joint)
                    out["compute_cpu_ms"] = 1e3 * (time.process_time() - c0)
                    out["compute_ms"] = 1e3 * (time.perf_counter() - t0)
                    out["params"] = params
                    # the server's clock (epoch ms): the page places them on its timeline
                    out["clock_ms"] = {"received": t_recv, "started": t_start}
                    out["clock_ms"]["done"] = 1e3 * time.time()
                    t1 = time.perf_counter()
                    body = orjson.dumps(out, option=orjson.OPT_SERIALIZE_NUMPY)
                    return body, out["compute_ms"], 1e3 * (time.perf_counter() - t1)

                body, compute_ms, encode_ms = await engine.run(run, timeout)
                res = Response(body, media_type="application/json")
                res.headers["Server-Timing"] = (
                    f"compute;dur={compute_ms:.2f}, encode;dur={encode_ms:.2f}"
                )
                return res

            return await guarded(request, JOINT_FIELDS, handle, TIMEOUT_S[name])

        return route

    async def trajectory(request: Request):
        async def handle(query, timeout):
            joint, params = joint_of(query)
            problem = query.get("problem", "brake")
            if problem not in ("reach", "brake"):
                raise ParamError("problem", f"problem: must be reach or brake, got {problem[:20]}")
            q_lim, p_lim = compute.state_scale(joint)
            qdot = _float(query, "qdot", -q_lim, q_lim)
            phi = _float(query, "phi", -p_lim, p_lim)

            def run():
                record = backend.solve(joint, problem, qdot, phi)
                return compute.trajectory(joint, problem, record)

            out = await engine.run(run, timeout)
            out["params"] = params
            return JSONResponse(out)

        allowed = JOINT_FIELDS + ("problem", "qdot", "phi")
        return await guarded(request, allowed, handle, TIMEOUT_S["trajectory"])

    async def sets_nc(request: Request):
        async def handle(query, timeout):
            joint, params = joint_of(query)

            def run():
                with tempfile.TemporaryDirectory(prefix="reachset-explore-") as tmp:
                    path = Path(tmp) / "sets.nc"
                    backend.write_sets(joint, params, path)
                    return path.read_bytes()

            data = await engine.run(run, timeout)
            headers = {"Content-Disposition": 'attachment; filename="sets.nc"'}
            return Response(data, media_type="application/x-netcdf", headers=headers)

        return await guarded(request, JOINT_FIELDS, handle, TIMEOUT_S["sets"])

    async def region_map(request: Request):
        async def handle(query, timeout):
            if not regions:
                regions.update(await engine.run(compute.region_map_data, timeout))
            return JSONResponse(regions)

        return await guarded(request, (), handle, TIMEOUT_S["view"])

    routes = [
        Route("/", index),
        Route("/static/plotly.min.js", plotly_js),
        Mount("/static", StaticFiles(directory=str(STATIC)), name="static"),
        Route("/favicon.ico", lambda request: Response(status_code=204)),
        Route("/api/health", health),
        Route("/api/config", config),
        Route("/api/view", timed_view(compute.view, "view")),
        Route("/api/isochrones", timed_view(compute.isochrone_view, "view")),
        Route("/api/trajectory", trajectory),
        Route("/api/regions", region_map),
        Route("/api/sets.nc", sets_nc),
    ]
    app = Starlette(routes=routes)

    def warm_up():
        """Compile everything a request runs (and fill the region map), in order; the page
        shows the stage (/api/health). Run it in a thread: the page is served meanwhile."""
        stages = [
            ("compiling the views", compute.warm_up),
            ("labelling the region map", lambda: regions.update(compute.region_map_data())),
            ("compiling the time-optimal solver", backend.warm),
        ]
        try:
            for stage, fn in stages:
                backend.state["stage"] = stage
                fn()
        except Exception as err:  # the page says so; requests still report their own errors
            backend.state["stage"] = f"warm-up failed: {type(err).__name__}: {str(err)[:200]}"
            return
        backend.state.update(ready=True, stage="ready")

    app.state.warm_up = warm_up
    return app
