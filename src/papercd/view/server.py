"""The operator view's web server (FastAPI on uvicorn): the page, its data, logins and operator actions.

Routes (all answer only requests whose ``Host`` is one of the page's own):

=======================  ===================================================================
``GET /``                the page (``static/index.html``); ``/static/*`` its script, style and
                         plotly.js (served from the installed ``plotly`` package: no CDN)
``GET /api/live``        live data newer than ``seq``, waiting up to ``wait`` s for a change past
                         ``version`` (long polling); a packed binary body (:func:`papercd.view.data.pack`)
``GET /api/replay``      a recorded run at row ``index`` (with the whole trend when ``trend=1``)
``GET /api/session``     who is logged in on this page, and its CSRF token
``POST /api/login``      ``{"user", "password"}``: a session cookie and a CSRF token
``POST /api/logout``     end the session
``POST /api/command``    ``{"action", "value", "zones"}``: an operator action, sent to the runtime
=======================  ===================================================================

Security headers on every answer: a Content-Security-Policy that allows
scripts, styles, images and requests from the page's own origin only (so the
page cannot fetch anything from outside), no framing, no referrer.
"""

# no `from __future__ import annotations` here: FastAPI reads the routes' annotations (Request), which are
# imported inside create_app (the package imports without FastAPI)
import asyncio
import importlib.util
import json
import logging
import math
import time
from pathlib import Path
from typing import Any

from .auth import Sessions, allowed_hosts, load_users, origin_ok
from .config import ViewConfig, load_view_config
from .replay import Replay, load_replay
from .sources import CommandRefused, make_source
from .store import Store

__all__ = ["ViewServer", "create_app", "run_view", "plotly_js_path", "STATIC"]

_log = logging.getLogger("papercd.view")

#: the page's own files
STATIC = Path(__file__).resolve().parent / "static"
_FILES = {"app.js": "text/javascript", "app.css": "text/css"}
_CSP = ("default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
        "connect-src 'self'; font-src 'self'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'")
_ACTIONS = ("mode", "release_hold", "setpoint", "manual_output")


def plotly_js_path() -> Path:
    """plotly.js as the ``plotly`` Python package installs it (``package_data/plotly.min.js``).

    The page loads plotly.js from the view itself, so it works on a machine
    without internet; the ``plotly`` package (the ``view`` extra) is the
    maintained carrier of a tested plotly.js build.
    """
    spec = importlib.util.find_spec("plotly")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("the operator view needs plotly.js from the plotly package: pip install \".[view]\" in "
                          "the source folder (or pip install \"papercd[view]\")")
    p = Path(list(spec.submodule_search_locations)[0]) / "package_data" / "plotly.min.js"
    if not p.is_file():
        raise ImportError(f"the plotly package has no {p.name} (looked in {p.parent})")
    return p


class ViewServer:
    """The view of one configuration: its data source, its sessions, its web server.

    Parameters
    ----------
    config : ViewConfig, dict or path
        The configuration (see :mod:`papercd.view.config`).
    base_dir : Path, optional
        Directory of relative paths (password files, certificates, replay files; default the working directory).

    Raises
    ------
    SecretError
        A user's password cannot be had (the view does not start).
    ValueError
        A replay that cannot be read.
    """

    def __init__(self, config: Any, *, base_dir: Path | None = None) -> None:
        self.config = config if isinstance(config, ViewConfig) else load_view_config(config)
        self.base_dir = Path.cwd() if base_dir is None else Path(base_dir)
        v = self.config.view
        # the passwords first: a view with writes and no password must not start
        self.sessions = Sessions(load_users(v.users, self.base_dir) if v.writes else [], v.session_idle_minutes * 60)
        self.store: Store | None = None
        self.source: Any = None
        self.replay: Replay | None = None
        if self.config.replay is not None:
            r = self.config.replay
            rel = lambda p: None if p is None else (Path(p) if Path(p).is_absolute() else self.base_dir / p)  # noqa: E731
            self.replay = load_replay(rel(r.history), run_config=rel(r.run_config), audit_log=rel(r.audit_log),
                                      heatmap_scans=v.heatmap_scans, heatmap_max_bins=v.heatmap_max_bins,
                                      variance_window=v.variance_window)
        else:
            self.store = Store(heatmap_scans=v.heatmap_scans, heatmap_max_bins=v.heatmap_max_bins,
                               trend_points=v.trend_points, variance_window=v.variance_window)
            self.source = make_source(self.config.source, self.store, poll_interval=v.poll_interval,
                                      base_dir=self.base_dir)
        self.hosts = allowed_hosts(v.host, v.port, v.allowed_hosts)
        self.app = create_app(self)
        self.refused: list[tuple[str, int, str]] = []  # (path, status, reason) of refused writes
        self.commands: list[dict[str, Any]] = []  # accepted operator commands
        self._server: Any = None
        self._tasks: list[asyncio.Task] = []

    @property
    def writes(self) -> bool:
        """Whether operator actions are on."""
        return bool(self.config.view.writes and self.source is not None and self.source.can_write)

    @property
    def url(self) -> str:
        """The page's address."""
        v = self.config.view
        host = f"[{v.host}]" if ":" in v.host else v.host
        return f"http://{host}:{v.port}/"

    def title(self) -> str:
        """The header's text."""
        if self.config.view.title:
            return self.config.view.title
        if self.replay is not None:
            return f"replay of {Path(self.replay.meta['path']).name}"
        return f"{self.config.source.kind} {self.config.source.endpoint}"

    async def start(self) -> None:
        """Start reading the source and serving the page (returns once the port listens)."""
        import uvicorn

        v = self.config.view
        if self.source is not None:
            self._tasks.append(asyncio.create_task(self.source.run(), name="papercd-view-source"))
        cfg = uvicorn.Config(self.app, host=v.host, port=v.port, log_level="warning", access_log=False,
                             lifespan="off", timeout_graceful_shutdown=1)
        self._server = uvicorn.Server(cfg)
        task = asyncio.create_task(self._server.serve(), name="papercd-view-http")
        self._tasks.append(task)
        while not self._server.started:
            if task.done():
                task.result()  # the port could not be opened: say why
                raise OSError(f"the view could not listen on {v.host}:{v.port}")
            await asyncio.sleep(0.01)

    async def serve_forever(self) -> None:
        """Until the web server stops (Ctrl-C)."""
        await self._tasks[-1]

    async def stop(self) -> None:
        """Stop the web server and the source."""
        if self.source is not None:
            self.source.stop()
        if self._server is not None:
            self._server.should_exit = True
        for t in self._tasks:
            try:
                await asyncio.wait_for(t, timeout=5)
            except (asyncio.TimeoutError, asyncio.CancelledError, Exception):  # noqa: BLE001 - shutting down
                t.cancel()
        self._tasks = []


def _cookie_name(port: int) -> str:
    # cookies do not keep ports apart: two views on one host need two names
    return f"papercd_view_{port}"


def create_app(view: ViewServer) -> Any:
    """The FastAPI application of a :class:`ViewServer`."""
    from fastapi import FastAPI, Request
    from fastapi.responses import FileResponse, JSONResponse, Response

    app = FastAPI(title="papercd view", docs_url=None, redoc_url=None, openapi_url=None)
    cookie = _cookie_name(view.config.view.port)
    plotly_js = plotly_js_path()

    @app.middleware("http")
    async def _guard(request: Request, call_next: Any) -> Any:
        host = (request.headers.get("host") or "").lower()
        if host not in view.hosts:
            resp: Any = JSONResponse({"error": f"host {host!r} is not this page's"}, status_code=403)
        else:
            resp = await call_next(request)
        resp.headers["Content-Security-Policy"] = _CSP
        resp.headers["X-Content-Type-Options"] = "nosniff"
        resp.headers["X-Frame-Options"] = "DENY"
        resp.headers["Referrer-Policy"] = "no-referrer"
        resp.headers["Cross-Origin-Resource-Policy"] = "same-origin"
        if request.url.path.startswith("/api/"):
            resp.headers["Cache-Control"] = "no-store"
        return resp

    def refuse(request: Request, status: int, reason: str) -> Any:
        view.refused.append((request.url.path, status, reason))
        _log.warning("refused %s %s: %s", request.method, request.url.path, reason)
        return JSONResponse({"error": reason}, status_code=status)

    async def write_checks(request: Request, need_session: bool) -> tuple[bool, Any, Any]:
        """(True, session, payload) of an acceptable write, or (False, None, the refusal)."""
        if not origin_ok(request.headers, view.hosts):
            return False, None, refuse(request, 403, "cross-site request refused (Origin is not this page's)")
        if request.headers.get("content-type", "").split(";")[0].strip().lower() != "application/json":
            return False, None, refuse(request, 415, "writes must be JSON (application/json)")
        session = None
        if need_session:
            session = view.sessions.get(request.cookies.get(cookie))
            if session is None:
                return False, None, refuse(request, 401, "log in first: no valid session")
            if not view.sessions.csrf_ok(session, request.headers.get("x-csrf-token")):
                return False, None, refuse(request, 403, "missing or wrong CSRF token")
        try:
            payload = json.loads(await request.body() or b"{}")
        except ValueError:
            return False, None, refuse(request, 400, "the body is not JSON")
        if not isinstance(payload, dict):
            return False, None, refuse(request, 400, "the body must be a JSON object")
        return True, session, payload

    @app.get("/")
    async def index() -> Any:
        return FileResponse(STATIC / "index.html", media_type="text/html", headers={"Cache-Control": "no-cache"})

    @app.get("/favicon.ico")
    async def favicon() -> Any:
        return Response(status_code=204)

    @app.get("/static/{name}")
    async def static(name: str) -> Any:
        if name == "plotly.min.js":
            return FileResponse(plotly_js, media_type="text/javascript", headers={"Cache-Control": "max-age=3600"})
        if name not in _FILES:
            return JSONResponse({"error": "not found"}, status_code=404)
        return FileResponse(STATIC / name, media_type=_FILES[name], headers={"Cache-Control": "no-cache"})

    @app.get("/api/info")
    async def info() -> Any:
        return {"title": view.title(), "source": "replay" if view.replay is not None else "live",
                "writes": view.writes, "kind": (view.replay.meta if view.replay else view.store.meta).get("kind")}

    @app.get("/api/live")
    async def live(version: int = -1, seq: int = -1, wait: float = 0.0) -> Any:
        if view.store is None:
            return JSONResponse({"error": "this view replays a history: use /api/replay"}, status_code=404)
        wait = min(max(float(wait), 0.0), 25.0) if math.isfinite(wait) else 0.0
        if wait > 0:
            await view.store.wait(version, wait)
        return Response(view.store.body(seq), media_type="application/octet-stream")

    @app.get("/api/replay")
    async def replay(index: int = -1, trend: int = 0) -> Any:
        if view.replay is None:
            return JSONResponse({"error": "this view is live: use /api/live"}, status_code=404)
        k = index if index >= 0 else len(view.replay.seq) - 1
        return Response(view.replay.body(k, with_trend=bool(trend)), media_type="application/octet-stream")

    @app.get("/api/session")
    async def session(request: Request) -> Any:
        s = view.sessions.get(request.cookies.get(cookie))
        return {"user": None if s is None else s.user, "csrf": None if s is None else s.csrf, "writes": view.writes}

    @app.post("/api/login")
    async def login(request: Request) -> Any:
        ok, _, payload = await write_checks(request, need_session=False)
        if not ok:
            return payload
        if not view.writes:
            return refuse(request, 403, "operator actions are off in this view (view.writes)")
        user, pw = payload.get("user"), payload.get("password")
        if not isinstance(user, str) or not isinstance(pw, str) or not user or not pw:
            return refuse(request, 400, "give user and password")
        got = view.sessions.login(user, pw)
        if got is None:
            await asyncio.sleep(0.5)  # slows a guesser down
            return refuse(request, 401, "wrong user or password")
        sid, s = got
        _log.info("login %s", user)
        resp = JSONResponse({"user": s.user, "csrf": s.csrf})
        resp.set_cookie(cookie, sid, httponly=True, samesite="strict", path="/",
                        max_age=int(view.config.view.session_idle_minutes * 60) + 60)
        return resp

    @app.post("/api/logout")
    async def logout(request: Request) -> Any:
        ok, s, payload = await write_checks(request, need_session=True)
        if not ok:
            return payload
        view.sessions.logout(request.cookies.get(cookie))
        resp = JSONResponse({"user": None})
        resp.delete_cookie(cookie, path="/", httponly=True, samesite="strict")
        return resp

    @app.post("/api/command")
    async def command(request: Request) -> Any:
        ok, s, payload = await write_checks(request, need_session=True)
        if not ok:
            return payload
        if not view.writes:
            return refuse(request, 403, "operator actions are off in this view (view.writes)")
        action, value, zones = payload.get("action"), payload.get("value"), payload.get("zones")
        if action not in _ACTIONS:
            return refuse(request, 400, f"action must be one of {', '.join(_ACTIONS)}, got {action!r}")
        if action == "mode" and value not in ("auto", "manual", "hold"):
            return refuse(request, 400, f"mode must be 'auto', 'manual' or 'hold', got {value!r}")
        if action in ("setpoint", "manual_output"):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                return refuse(request, 400, f"{action} must be a finite number, got {value!r}")
        if zones is not None:
            n = int(view.store.meta.get("n_zones") or 0)
            if (not isinstance(zones, list) or len(zones) != 2 or not all(isinstance(z, int) and
                                                                          not isinstance(z, bool) for z in zones)
                    or not 0 <= zones[0] <= zones[1] < n):
                return refuse(request, 400, f"zones must be [first, last] with 0 <= first <= last < {n}, "
                                            f"got {zones!r}")
        try:
            await view.source.command(action, value, operator=s.user, zones=zones)
        except CommandRefused as exc:
            return refuse(request, 409, str(exc))
        rec = {"time": time.time(), "user": s.user, "action": action, "value": value, "zones": zones}
        view.commands.append(rec)
        _log.info("command %s", rec)
        return {"ok": True, "user": s.user, "action": action}

    return app


async def _main(view: ViewServer) -> None:
    await view.start()
    kind = "replay" if view.replay is not None else view.config.source.kind
    print(f"papercd view ({kind}) on {view.url}; operator actions {'on' if view.writes else 'off'}; Ctrl-C stops",
          flush=True)
    try:
        await view.serve_forever()
    finally:
        await view.stop()


def run_view(config_path: str | Path, *, replay: str | Path | None = None) -> None:
    """Serve the view until interrupted (the ``papercd view`` command).

    Parameters
    ----------
    config_path : str or Path
        The TOML configuration.
    replay : str or Path, optional
        Replay this history instead of the configuration's source.
    """
    view = ViewServer(load_view_config(config_path, replay=replay))
    try:
        asyncio.run(_main(view))
    except KeyboardInterrupt:
        pass
