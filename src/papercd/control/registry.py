"""Controllers by kind name, for configuration files, sweeps and the command line.

>>> from papercd.control.registry import make_controller
>>> c = make_controller("ladrc", b0=0.94, wc=0.3, wo=1.0, ts=0.1)
>>> type(c).__name__
'LADRC'
"""

from __future__ import annotations

from typing import Any

from .base import Controller
from .delayed_adrc import DelayedInputADRC
from .fuzzy_pid_smith import FuzzyPIDSmith
from .ladrc import LADRC
from .mpadrc import MPADRC
from .padrc import PADRC
from .pi import PI
from .smith_pi import FilteredSmithPI

__all__ = ["CONTROLLERS", "make_controller", "register_controller"]

#: kind name -> controller class
CONTROLLERS: dict[str, type] = {
    "pi": PI,
    "ladrc": LADRC,
    "delayed_input_adrc": DelayedInputADRC,
    "padrc": PADRC,
    "mpadrc": MPADRC,
    "fuzzy_pid_smith": FuzzyPIDSmith,
    "filtered_smith_pi": FilteredSmithPI,
}


def register_controller(kind: str, cls: type) -> None:
    """Add a controller class under ``kind`` (a module of another controller calls this).

    Parameters
    ----------
    kind : str
        Lower-case name, e.g. ``"fuzzy_pid_smith"``.
    cls : type
        A :class:`~papercd.control.base.Controller` subclass.

    Raises
    ------
    TypeError
        If ``cls`` is not a ``Controller`` subclass.
    ValueError
        If ``kind`` is already taken by another class.
    """
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise TypeError(f"cls must be a Controller subclass, got {cls!r}")
    if kind in CONTROLLERS and CONTROLLERS[kind] is not cls:
        raise ValueError(f"controller kind {kind!r} is already registered for {CONTROLLERS[kind].__name__}")
    CONTROLLERS[kind] = cls


def make_controller(kind: str, **params: Any) -> Controller:
    """Build a controller of the given kind.

    Parameters
    ----------
    kind : str
        One of :data:`CONTROLLERS` (``"pi"``, ``"ladrc"``, ``"delayed_input_adrc"``,
        ``"padrc"``, ``"mpadrc"``, and any registered later).
    **params
        The class's constructor arguments (unknown ones are rejected by the class).

    Returns
    -------
    Controller

    Raises
    ------
    ValueError
        If ``kind`` is unknown; the message lists the known kinds.
    """
    try:
        cls = CONTROLLERS[kind]
    except (KeyError, TypeError):
        raise ValueError(f"unknown controller kind {kind!r}; known kinds: {', '.join(sorted(CONTROLLERS))}") \
            from None
    return cls(**params)
