"""The runners behind ``papercd twin``, ``papercd run`` and ``papercd browse`` (the CLI stays thin)."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from .security import SecretError

__all__ = ["ConfigError", "twin", "run", "browse"]

if importlib.util.find_spec("asyncua") is None:  # the CLI turns this into "not available in this build"
    raise ImportError("OPC UA support is not installed: pip install \".[opcua]\" in the source folder "
                      "(or pip install \"papercd[opcua]\"; asyncua, cryptography)")


class ConfigError(ValueError):
    """Bad configuration or a missing secret (the CLI's exit code 2)."""


def _config_error(path: Path, exc: Exception) -> ConfigError:
    if type(exc).__name__ == "ConfigError":  # already one line naming the field
        return ConfigError(str(exc).replace("config error: ", f"config error: {path}: ", 1))
    if isinstance(exc, ValidationError):  # the configuration's one translator (papercd.app._schema)
        from ..app._schema import translate

        return ConfigError(str(translate(exc)).replace("config error: ", f"config error: {path}: ", 1))
    return ConfigError(f"config error: {path}: {exc}")


def twin(config: str | Path, *, duration: float | None = None) -> None:
    """Validate a twin configuration and serve it (see :func:`papercd.runtime.twin.run_twin`).

    Parameters
    ----------
    config : str or Path
        TOML file.
    duration : float, optional
        Wall seconds to serve.
    """
    from .twin import Twin, run_twin

    path = Path(config)
    try:
        Twin(path)  # validation and secrets first: a bad file fails before any socket opens
    except (ValidationError, SecretError, ValueError) as exc:
        raise _config_error(path, exc) from None
    run_twin(path, duration=duration)


def run(config: str | Path, *, max_intervals: int | None = None) -> None:
    """Validate a runtime configuration and run it (see :func:`papercd.runtime.runtime.run_runtime`).

    Parameters
    ----------
    config : str or Path
        TOML file.
    max_intervals : int, optional
        Control intervals to run.
    """
    from .config import load_run_config
    from .runtime import run_runtime

    path = Path(config)
    try:
        cfg = load_run_config(path)
        from .security import resolve_password

        resolve_password(cfg.server.password_env, cfg.server.password_file, base=Path.cwd(),
                         what="server")
    except (ValidationError, SecretError, ValueError) as exc:
        raise _config_error(path, exc) from None
    run_runtime(path, max_intervals=max_intervals)


def browse(endpoint: str, *, user: str | None = None, password_env: str | None = None, security: str = "None",
           certificate_dir: str | Path = "pki") -> str:
    """The node list of a server as text (see :func:`papercd.runtime.browse.browse`).

    Parameters
    ----------
    endpoint : str
        Server endpoint.
    user, password_env : str, optional
        Credentials: the user and the environment variable with the password.
    security : str
        Endpoint security.
    certificate_dir : str or Path
        This client's certificate directory.
    """
    from .browse import browse_sync, format_nodes
    from .config import check_endpoint

    try:
        check_endpoint(endpoint, allow_remote=True)
    except ValueError as exc:
        raise ConfigError(f"error: {exc}") from None
    password = None
    if password_env:
        password = os.environ.get(password_env)
        if not password:
            raise ConfigError(f"error: --password-env: environment variable {password_env} is not set")
    return format_nodes(browse_sync(endpoint, user=user, password=password, security=security,
                                    certificate_dir=certificate_dir))
