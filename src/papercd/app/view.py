"""Configuration of the operator view (``papercd view CONFIG.toml``): strict tables of the one mechanism.

(In the application layer's ``app`` with the other commands' models, so that the configuration reference
documents it; :mod:`papercd.view.config` re-exports it.)

A view file has a ``[view]`` table (where the page listens, who may log in,
how much it shows) and one data source: ``[source]`` (live, from a running
``papercd run``'s own OPC UA server or from a twin) or ``[replay]`` (a recorded
history). ``papercd view CONFIG --replay PATH`` replays ``PATH`` with the
``[view]`` table of ``CONFIG``. Unknown keys are errors; the page listens on
the loopback interface unless ``allow_remote = true``; operator actions
(``writes = true``) need at least one ``[[view.users]]`` with a password from an
environment variable or a file, and there is no default password.
"""

from __future__ import annotations

import ipaddress
import tomllib
from pathlib import Path
from typing import Any, Literal
from urllib.parse import urlparse

from pydantic import Field, model_validator

from . import _schema
from ._schema import PosReal, integer, number

__all__ = ["ViewTable", "ViewUserTable", "SourceTable", "ReplayTable", "ViewConfig", "load_view_config",
           "is_loopback_host"]

_Policy = Literal["None", "Basic256Sha256_Sign", "Basic256Sha256_SignAndEncrypt"]


def is_loopback_host(host: str) -> bool:
    """Whether ``host`` (a name or an address) is the loopback interface."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _check_endpoint(url: str, allow_remote: bool) -> None:
    # the same rule as the runtime's endpoints (papercd.runtime.config.check_endpoint)
    u = urlparse(url)
    if u.scheme != "opc.tcp" or not u.hostname or u.port is None:
        raise ValueError(f"source.endpoint must look like opc.tcp://127.0.0.1:PORT/path, got {url!r}")
    if not allow_remote and not is_loopback_host(u.hostname):
        raise ValueError(f"source.endpoint host {u.hostname!r} is not loopback; set source.allow_remote = true to "
                         "connect to another interface")


class ViewUserTable(_schema.Table):
    """``[[view.users]]``: one person who may log in to the page to act (exactly one password source)."""

    name: str = Field(min_length=1)
    """[-] The login name (the runtime's audit log records it with every action)."""
    password_env: str | None = Field(None, min_length=1)
    """[-] Environment variable that holds the password."""
    password_file: str | None = Field(None, min_length=1)
    """[-] File whose first line is the password (relative to the working directory)."""

    @model_validator(mode="after")
    def _one_source(self) -> "ViewUserTable":
        if (self.password_env is None) == (self.password_file is None):
            raise ValueError(f"view user {self.name!r}: give exactly one of password_env or password_file "
                             "(there is no default password)")
        return self


class ViewTable(_schema.Table):
    """``[view]``: the page's address, its users, and how much it shows."""

    host: str = "127.0.0.1"
    """[-] Interface the page listens on (loopback unless `allow_remote = true`)."""
    port: integer(ge=1, le=65535) = 8600
    """[-] TCP port of the page."""
    allow_remote: bool = False
    """[-] Allow a `host` other than loopback (then list the names browsers use in `allowed_hosts`)."""
    allowed_hosts: list[str] = Field(default_factory=list)
    """[-] Further `Host` header names accepted (besides the loopback names); requests naming any other host are
    refused (DNS rebinding)."""
    title: str = ""
    """[-] Shown in the page's header (default: the source)."""
    writes: bool = False
    """[-] Operator actions from the page (mode, hold release, setpoint, manual output); they need a login of one
    of `users` and a `[source]` of kind `"runtime"`."""
    users: list[ViewUserTable] = Field(default_factory=list)
    """[-] `[[view.users]]`: who may log in to act (`name` and exactly one of `password_env` or `password_file`)."""
    session_idle_minutes: number(gt=0, le=1440) = 30.0
    """[min] A login ends after this long without a request from its page."""
    heatmap_scans: integer(ge=2, le=5000) = 200
    """[scans] Scans in the MD x CD heat map (and kept for a new page)."""
    heatmap_max_bins: integer(ge=16, le=4000) = 1000
    """[bins] Columns of the heat map at most: wider profiles are averaged in blocks of neighbouring bins for
    display (the profile plot always shows every bin)."""
    trend_points: integer(ge=10, le=100000) = 2000
    """[samples] Points of the trends (scans for CD, samples for a loop)."""
    variance_window: integer(ge=2, le=1000) = 20
    """[scans] Scans over which the MD, CD and residual variances are computed (a moving window)."""
    poll_interval: PosReal = 0.1
    """[s] Wall time between reads of the source."""

    @model_validator(mode="after")
    def _check(self) -> "ViewTable":
        if not self.allow_remote and not is_loopback_host(self.host):
            raise ValueError(f"view.host {self.host!r} is not loopback; set view.allow_remote = true to listen on "
                             "another interface")
        if self.writes and not self.users:
            raise ValueError("view.writes = true needs at least one [[view.users]] with a password (password_env "
                             "or password_file); there is no default password")
        return self


class SourceTable(_schema.Table):
    """``[source]``: the live data: a running runtime's own OPC UA server (`[control_server]`), or a twin."""

    kind: Literal["runtime", "twin"]
    """[-] `"runtime"`: the server of `papercd run` (modes, status, operator actions); `"twin"`: a twin's own
    nodes (the process only: read-only)."""
    endpoint: str
    """[-] `opc.tcp://127.0.0.1:PORT/path` of that server."""
    allow_remote: bool = False
    """[-] Allow an endpoint host other than loopback."""
    security: _Policy = "None"
    """[-] Endpoint security of the connection."""
    user: str | None = Field(None, min_length=1)
    """[-] OPC UA user of the view on that server (needed for operator actions; none: anonymous, read-only)."""
    password_env: str | None = Field(None, min_length=1)
    """[-] Environment variable with that user's password."""
    password_file: str | None = Field(None, min_length=1)
    """[-] File whose first line is that user's password (relative to the working directory)."""
    certificate_dir: str = "pki"
    """[-] The view's client certificate (generated on first use with a Basic256Sha256 policy)."""
    timeout: PosReal = 4.0
    """[s] OPC UA request timeout."""

    @model_validator(mode="after")
    def _check(self) -> "SourceTable":
        _check_endpoint(self.endpoint, self.allow_remote)
        if self.user is not None and (self.password_env is None) == (self.password_file is None):
            raise ValueError("source: a user needs exactly one of password_env or password_file (there is no "
                             "default password)")
        if self.user is None and (self.password_env is not None or self.password_file is not None):
            raise ValueError("source: a password without a user; give source.user too")
        return self


class ReplayTable(_schema.Table):
    """``[replay]``: a recorded history shown with a time slider."""

    history: str
    """[-] A runtime history (`.csv` file or `.parquet` folder of `runtime.history`) or a `papercd cd` output
    folder."""
    run_config: str | None = None
    """[-] The runtime configuration that wrote the history: its actuator limits and its audit log (the fault
    history) are shown too."""
    audit_log: str | None = None
    """[-] An audit log (JSON lines) to show as the event history (default: the `run_config`'s)."""


class ViewConfig(_schema.Table):
    """A view configuration: `[view]` and one of `[source]` or `[replay]`."""

    description: str = ""
    """[-] Free text."""
    view: ViewTable = Field(default_factory=ViewTable)
    source: SourceTable | None = None
    replay: ReplayTable | None = None

    @model_validator(mode="after")
    def _one_source(self) -> "ViewConfig":
        if (self.source is None) == (self.replay is None):
            raise ValueError("give exactly one of [source] (live) or [replay] (a recorded history)")
        if self.view.writes:
            if self.source is None or self.source.kind != "runtime":
                raise ValueError("view.writes = true needs a [source] of kind \"runtime\" (a twin or a replay "
                                 "takes no operator actions)")
            if self.source.user is None:
                raise ValueError("view.writes = true needs source.user and its password: the runtime's server "
                                 "accepts commands from users only")
        return self


def load_view_config(source: str | Path | dict[str, Any], *, replay: str | Path | None = None) -> ViewConfig:
    """Read and validate a view configuration.

    Parameters
    ----------
    source : str, Path or dict
        The TOML file, or its parsed content.
    replay : str or Path, optional
        Replay this history instead of the file's source (operator actions off).

    Returns
    -------
    ViewConfig

    Raises
    ------
    ConfigError
        One line naming the field (``papercd.app._schema.ConfigError``).
    """
    if isinstance(source, dict):
        data = dict(source)
    else:
        p = Path(source)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ValueError(f"{p}: file not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{p}: TOML syntax error: {exc}") from None
    if replay is not None:
        data.pop("source", None)
        data["replay"] = {"history": str(replay)}
        view = dict(data.get("view", {}))
        view["writes"] = False
        data["view"] = view
    return _schema.validate(ViewConfig, data)
