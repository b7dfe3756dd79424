"""Shared set-up of the operator-view tests: a twin, a runtime with its control server, and the view, on free
loopback ports, in one asyncio loop in a background thread (the browser tests drive Playwright from the main
thread); Chromium from the system (Debian's package) with the flags a headless test machine needs."""

from __future__ import annotations

import asyncio
import copy
import threading
import time
from pathlib import Path
from typing import Any, Callable

from runtime_support import (OPERATOR_ENV, OPERATOR_PASSWORD, PASSWORD, PASSWORD_ENV, free_port, run_config,
                             twin_config)

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
VIEW_ENV = "PAPERCD_TEST_VIEW_PASSWORD"
VIEW_USER = "night-shift"
VIEW_PASSWORD = "view-test-secret-5"


def launch_chromium(playwright: Any) -> Any:
    """Debian's Chromium under Playwright (Playwright's own browser download is not used)."""
    return playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)


def view_config(*, port: int, source: dict | None = None, replay: dict | None = None, writes: bool = True,
                **view: Any) -> dict:
    cfg: dict = {"view": {"port": port, "writes": writes, "poll_interval": 0.05, **view}}
    if writes:
        cfg["view"]["users"] = [{"name": VIEW_USER, "password_env": VIEW_ENV}]
    if source is not None:
        cfg["source"] = source
    if replay is not None:
        cfg["replay"] = replay
    return cfg


class Machine:
    """Twin + runtime (+ views) in a background event loop; ``call`` runs a coroutine there and waits."""

    def __init__(self, tmp: Path, *, kind: str = "cd", factor: float = 40.0, process: dict | None = None,
                 control: dict | None = None, view: dict | None = None) -> None:
        self.tmp = tmp
        self.twin_ep = f"opc.tcp://127.0.0.1:{free_port()}/papercd/twin"
        self.cs_ep = f"opc.tcp://127.0.0.1:{free_port()}/papercd/runtime"
        self.view_port = free_port()
        self.twin_cfg = twin_config(self.twin_ep, kind, factor=factor, sync="free", **(process or {}))
        rc = run_config(self.twin_ep, kind, factor=factor, tmp=tmp, control_server=self.cs_ep,
                        runtime={"heartbeat_timeout": None, "stale_min_wall": 30.0, "speed_range": [0.5, 1.5]},
                        **(process or {}), **(control or {}))
        self.run_cfg = rc
        self.view_cfg = view_config(port=self.view_port, source={
            "kind": "runtime", "endpoint": self.cs_ep, "user": "shift-lead", "password_env": OPERATOR_ENV},
            **(view or {}))
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, name="machine", daemon=True)
        self.published: dict[int, float] = {}  # sequence number -> wall time the runtime's server had it
        self.twin = self.runtime = self.view = None
        self._run_task = None

    def call(self, coro: Any, timeout: float = 60) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

    def start(self) -> "Machine":
        import os

        os.environ.setdefault(PASSWORD_ENV, PASSWORD)
        os.environ.setdefault(OPERATOR_ENV, OPERATOR_PASSWORD)
        os.environ.setdefault(VIEW_ENV, VIEW_PASSWORD)
        self.thread.start()
        self.call(self._start(), timeout=180)
        return self

    async def _start(self) -> None:
        from papercd.runtime import Runtime, Twin
        from papercd.view import ViewServer

        self.twin = Twin(copy.deepcopy(self.twin_cfg), base_dir=self.tmp)
        await self.twin.start()
        self.runtime = Runtime(copy.deepcopy(self.run_cfg), base_dir=self.tmp)
        await self.runtime.start()
        publish = self.runtime._publish

        async def recorded() -> None:  # when each sample is on the runtime's server (the latency's start)
            await publish()
            seq = self.runtime.loop.last_seq
            if seq is not None and seq not in self.published:
                self.published[seq] = time.time()

        self.runtime._publish = recorded
        self._run_task = asyncio.ensure_future(self.runtime.run())
        self.view = ViewServer(copy.deepcopy(self.view_cfg), base_dir=self.tmp)
        await self.view.start()

    def wait_for(self, cond: Callable[[], bool], timeout: float = 30.0, what: str = "") -> None:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                raise AssertionError(f"timed out waiting for {what or cond}")
            page = getattr(self, "page", None)
            if page is not None:
                # the context routes every request through a handler in this process (test_view_browser's
                # outside-request guard); Playwright's sync API runs such handlers only while this thread is
                # inside a Playwright call, so a plain sleep here would hold the page's own fetch (a click's
                # POST) until the wait times out: wait inside Playwright instead
                page.wait_for_timeout(20)
            else:
                time.sleep(0.02)

    @property
    def url(self) -> str:
        return self.view.url

    def stop(self) -> None:
        async def _stop() -> None:
            if self.view is not None:
                await self.view.stop()
            if self.runtime is not None:
                await self.runtime.stop()
            if self._run_task is not None:
                self._run_task.cancel()
                try:
                    await self._run_task
                except (asyncio.CancelledError, Exception):  # noqa: BLE001 - stopping
                    pass
            if self.twin is not None:
                await self.twin.stop()

        try:
            self.call(_stop(), timeout=30)
        finally:
            self.loop.call_soon_threadsafe(self.loop.stop)
            self.thread.join(10)
