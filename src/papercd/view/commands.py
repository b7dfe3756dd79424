"""The runner behind ``papercd view`` (the CLI stays thin)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from pydantic import ValidationError

from ..runtime.security import SecretError

__all__ = ["ConfigError", "view"]

for _mod, _what in (("fastapi", "FastAPI"), ("uvicorn", "uvicorn"), ("plotly", "plotly.js (the plotly package)"),
                    ("asyncua", "asyncua")):
    if importlib.util.find_spec(_mod) is None:  # the CLI turns this into "not available in this build"
        raise ImportError(f"the operator view needs {_what}: pip install \".[view]\" in the source folder "
                          "(or pip install \"papercd[view]\")")


class ConfigError(ValueError):
    """Bad configuration or a missing secret (the CLI's exit code 2)."""


def view(config: str | Path, *, replay: str | Path | None = None) -> None:
    """Validate a view configuration, read its passwords, and serve the page (see :func:`papercd.view.run_view`).

    Parameters
    ----------
    config : str or Path
        TOML file.
    replay : str or Path, optional
        Replay this history (a runtime history or a ``papercd cd`` output folder) instead of the file's source.
    """
    from .config import load_view_config
    from .server import ViewServer, _main

    path = Path(config)
    try:
        server = ViewServer(load_view_config(path, replay=replay))  # every check before the port opens
    except (ValidationError, SecretError, ValueError) as exc:
        text = str(exc)
        if type(exc).__name__ == "ConfigError":
            text = text.replace("config error: ", f"config error: {path}: ", 1)
        else:
            text = f"config error: {path}: {text}"
        raise ConfigError(text) from None
    import asyncio

    try:
        asyncio.run(_main(server))
    except KeyboardInterrupt:
        pass
