"""The operator view: a local web page of a running loop and its CD profile (``papercd view CONFIG.toml``).

Application layer (it imports the runtime and the library; the library never imports it):

* :mod:`~papercd.view.server` -- :class:`ViewServer`: FastAPI on uvicorn, the page and
  its data, logins, operator actions (``run_view`` is the command);
* :mod:`~papercd.view.sources` -- live data from the runtime's own OPC UA server or from a
  twin, and operator commands through the runtime's methods;
* :mod:`~papercd.view.replay` -- a recorded runtime history or ``papercd cd`` output;
* :mod:`~papercd.view.store`, :mod:`~papercd.view.data` -- what the page draws (2-sigma,
  variance partition, actuators at a limit) and the compact binary frames it receives;
* :mod:`~papercd.view.auth` -- users, sessions, CSRF and origin checks;
* :mod:`~papercd.view.config` -- the configuration models.
"""

from .config import ViewConfig, load_view_config
from .data import block_mean, limit_flags, pack, two_sigma, unpack, variance_partition
from .replay import Replay, load_replay
from .server import ViewServer, run_view

__all__ = ["ViewServer", "run_view", "ViewConfig", "load_view_config", "Replay", "load_replay", "pack", "unpack",
           "two_sigma", "variance_partition", "limit_flags", "block_mean"]
