"""Who may act from the page: logins, sessions, and the checks against cross-site requests.

* **Users** come from ``[[view.users]]``, each password from an environment
  variable or a file (there is no default); passwords are compared in
  constant time, and a user name is refused for a while after repeated
  failures.
* **Sessions**: a login gives a random session id in a cookie that scripts
  cannot read (``HttpOnly``) and that browsers send only with requests started
  from the page's own site (``SameSite=Strict``), and a CSRF token the page
  sends back in a header with every write; the session ends after
  ``session_idle_minutes`` without a request, or at logout.
* **Cross-site requests**: every request must name one of the page's own hosts
  (the ``Host`` header: a DNS-rebinding page cannot pass), and a write must
  come from the page's own origin (``Origin``, else ``Sec-Fetch-Site``), be
  JSON (an HTML form cannot send that), carry a session and its CSRF token.
  ``SameSite`` alone is not enough: another port of ``127.0.0.1`` is the same
  *site*, and the cookie is sent to it.
"""

from __future__ import annotations

import hmac
import secrets
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..runtime.security import Credentials, resolve_password

__all__ = ["Session", "Sessions", "load_users", "allowed_hosts", "origin_ok"]


def load_users(users: list[Any], base: Path | None = None) -> list[Credentials]:
    """The ``[[view.users]]`` with their passwords.

    Parameters
    ----------
    users : list of ViewUserTable
        ``[[view.users]]``.
    base : Path, optional
        Directory of relative password files (default the working directory).

    Returns
    -------
    list of Credentials

    Raises
    ------
    SecretError
        A password that cannot be had (unset variable, missing or empty file): the view does not start.
    """
    return [Credentials(u.name, resolve_password(u.password_env, u.password_file, base=base,
                                                 what=f"view user {u.name!r}")) for u in users]


def allowed_hosts(host: str, port: int, extra: list[str]) -> set[str]:
    """``Host`` header values the page answers (lower case).

    Parameters
    ----------
    host : str
        The interface the page listens on; on loopback every loopback name (``127.0.0.1``,
        ``localhost``, ``[::1]``) is accepted.
    port : int
        The page's port (part of every accepted value).
    extra : list of str
        ``view.allowed_hosts``; a name without a port gets the page's.

    Returns
    -------
    set of str
    """
    from .config import is_loopback_host

    if is_loopback_host(host):
        names = {"127.0.0.1", "localhost", "[::1]", f"[{host}]" if ":" in host else host}
    else:
        names = {f"[{host}]" if ":" in host else host}
    out = {f"{n}:{port}" for n in names}
    for e in extra:
        out.add(e if ":" in e.rsplit("]", 1)[-1] else f"{e}:{port}")
    return {h.lower() for h in out}


def origin_ok(headers: Any, hosts: set[str]) -> bool:
    """Whether a write comes from the page's own origin.

    Parameters
    ----------
    headers : mapping
        The request's headers (lower-case names).
    hosts : set of str
        From :func:`allowed_hosts`.

    Returns
    -------
    bool
        ``Origin`` must be ``http(s)://`` one of ``hosts``; without it ``Sec-Fetch-Site`` must be
        ``same-origin``; a request with neither is not from a browser (a browser names the origin of
        every POST) and is left to the session and CSRF checks.
    """
    origin = headers.get("origin")
    if origin is not None:
        return origin.lower() in {f"http://{h}" for h in hosts} | {f"https://{h}" for h in hosts}
    site = headers.get("sec-fetch-site")
    if site is not None:
        return site == "same-origin"
    return True  # not a browser (a browser names the origin of every POST): the CSRF token still has to match


@dataclass
class Session:
    """A logged-in page."""

    user: str
    csrf: str
    last_seen: float = field(default_factory=time.monotonic)


class Sessions:
    """Logins and their sessions (in memory: a restarted view asks everyone to log in again).

    Parameters
    ----------
    users : list of Credentials
        Who may log in.
    idle_s : float
        A session ends after this long without a request.
    max_failures, lockout_s : int, float
        A user name is refused for ``lockout_s`` seconds after ``max_failures`` wrong passwords in a row.
    """

    def __init__(self, users: list[Credentials], idle_s: float, *, max_failures: int = 5,
                 lockout_s: float = 60.0) -> None:
        self._users = {u.name: u.password for u in users}
        self.idle_s = idle_s
        self.max_failures = max_failures
        self.lockout_s = lockout_s
        self._sessions: dict[str, Session] = {}
        self._failures: dict[str, tuple[int, float]] = {}
        self.rejected = 0  # wrong logins (for tests and the log)

    def login(self, user: str, password: str) -> tuple[str, Session] | None:
        """A new session for a right password, else None (counted)."""
        now = time.monotonic()
        n, since = self._failures.get(user, (0, now))
        if n >= self.max_failures and now - since < self.lockout_s:
            self.rejected += 1
            return None
        want = self._users.get(user)
        # compared even for an unknown user: the time does not tell which names exist
        ok = hmac.compare_digest((want or "\0").encode("utf-8"), str(password).encode("utf-8")) and want is not None
        if not ok:
            self.rejected += 1
            self._failures[user] = (n + 1 if now - since < self.lockout_s else 1, now)
            return None
        self._failures.pop(user, None)
        sid = secrets.token_urlsafe(32)
        s = Session(user=user, csrf=secrets.token_urlsafe(32))
        self._sessions[sid] = s
        return sid, s

    def get(self, sid: str | None) -> Session | None:
        """The live session of a cookie value (refreshing its idle time), or None."""
        if not sid:
            return None
        s = self._sessions.get(sid)
        now = time.monotonic()
        if s is None:
            return None
        if now - s.last_seen > self.idle_s:
            del self._sessions[sid]
            return None
        s.last_seen = now
        return s

    def logout(self, sid: str | None) -> None:
        """End a session."""
        if sid:
            self._sessions.pop(sid, None)

    @staticmethod
    def csrf_ok(session: Session, token: str | None) -> bool:
        """Whether ``token`` is the session's CSRF token (constant time)."""
        return bool(token) and hmac.compare_digest(session.csrf.encode(), str(token).encode())
