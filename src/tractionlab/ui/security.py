"""Who may use the screen: the address it binds to, the password, the login sessions.

* The screen binds to ``127.0.0.1`` unless told otherwise; any address that is not the machine's
  own (loopback) needs a password set first (:func:`check_bind`).
* The password is set once (``tractionlab ui --set-password``) and kept only as an Argon2id hash
  (``argon2-cffi``, its default parameters) in a file only its owner can read
  (:class:`PasswordFile`); replacing it asks for the old one.
* With a password set, every browser logs in; its login expires after ``timeout`` seconds
  without an action (:class:`Logins`), and the screen then shows the login again. A stop (pause,
  stop, emergency stop) is never refused for an expired login: only what moves the device or
  writes a record is.
"""

from __future__ import annotations

import ipaddress
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError

__all__ = ["MIN_PASSWORD", "PASSWORD_ENV", "Logins", "PasswordFile", "check_bind", "default_password_file",
           "is_loopback"]  # fmt: skip

#: The fewest characters of a password.
MIN_PASSWORD = 10
#: The environment variable that names the password file (default: the user's configuration folder).
PASSWORD_ENV = "TRACTIONLAB_UI_PASSWORD_FILE"


def default_password_file(env: dict[str, str] | None = None) -> Path:
    """``$TRACTIONLAB_UI_PASSWORD_FILE``, else ``ui_password`` in the user's configuration folder."""
    env = dict(os.environ) if env is None else env
    if env.get(PASSWORD_ENV):
        return Path(env[PASSWORD_ENV])
    import platformdirs

    return platformdirs.user_config_path("tractionlab") / "ui_password"


def is_loopback(host: str) -> bool:
    """True for the machine's own addresses (``localhost``, ``127.0.0.0/8``, ``::1``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class PasswordFile:
    """The screen's password, as an Argon2id hash in a file (mode 0600).

    Parameters
    ----------
    path : path
        The file.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        from argon2 import PasswordHasher

        self.path = Path(path)
        self._hasher = PasswordHasher()

    @property
    def is_set(self) -> bool:
        """True when a password was set."""
        return self.path.is_file() and self.path.stat().st_size > 0

    def _stored(self) -> str:
        try:
            return self.path.read_text(encoding="utf-8").strip()
        except OSError as err:
            raise ValidationError("password file", str(self.path), f"a readable file ({err.strerror or err})") from None

    def verify(self, password: str) -> bool:
        """Whether ``password`` is the one set (False when none is set)."""
        from argon2.exceptions import InvalidHashError, VerificationError

        if not self.is_set or not isinstance(password, str):
            return False
        try:
            return bool(self._hasher.verify(self._stored(), password))
        except (VerificationError, InvalidHashError):
            return False

    def set(self, password: str, *, old: str | None = None) -> Path:
        """Set the password (at least :data:`MIN_PASSWORD` characters); replacing one needs ``old``."""
        if self.is_set and (old is None or not self.verify(old)):
            raise ValidationError("password", "(not shown)", "the current password to replace it")
        if not isinstance(password, str) or len(password) < MIN_PASSWORD:
            raise ValidationError("password", "(not shown)", f"a password of at least {MIN_PASSWORD} characters")
        return _write_private(self.path, self._hasher.hash(password) + "\n")


def _write_private(path: Path, text: str) -> Path:
    """Write ``text`` atomically to a file only its owner can read (created 0600, never wider)."""
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)  # mode 0600
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def check_bind(host: str, passwords: PasswordFile) -> None:
    """Refuse to bind to an address other than loopback without a password set (a ValidationError)."""
    if not isinstance(host, str) or not host:
        raise ValidationError("--host", host, "an address to bind to, such as 127.0.0.1")
    if not is_loopback(host) and not passwords.is_set:
        raise ValidationError(
            "--host", host, f"127.0.0.1, or a password set first for another address (tractionlab ui --set-password; "
            f"kept in {passwords.path})",
        )  # fmt: skip


@dataclass
class Logins:
    """The browsers logged in, each until ``timeout`` seconds after its last action.

    Parameters
    ----------
    passwords : PasswordFile
    timeout : float
        s (> 0).
    clock : callable
        The time, s (``time.monotonic``; a test may pass its own).
    """

    passwords: PasswordFile
    timeout: float = 1800.0
    clock: Callable[[], float] = time.monotonic
    _until: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        v.positive("session timeout", self.timeout)

    @property
    def required(self) -> bool:
        """True when a password is set (every browser logs in)."""
        return self.passwords.is_set

    def _now(self) -> float:
        return float(self.clock())

    def login(self, browser: str, password: str) -> bool:
        """Check the password; on success ``browser`` is logged in for ``timeout`` s."""
        if not self.passwords.verify(password):
            return False
        self._until[browser] = self._now() + self.timeout
        return True

    def valid(self, browser: str) -> bool:
        """Whether ``browser`` may act now (always, when no password is set)."""
        if not self.required:
            return True
        until = self._until.get(browser)
        if until is None or self._now() >= until:
            self._until.pop(browser, None)
            return False
        return True

    def touch(self, browser: str) -> bool:
        """An action of ``browser``: valid, and its login extended by ``timeout`` s from now."""
        if not self.valid(browser):
            return False
        if self.required:
            self._until[browser] = self._now() + self.timeout
        return True

    def logout(self, browser: str) -> None:
        """End ``browser``'s login."""
        self._until.pop(browser, None)

    def left(self, browser: str) -> float:
        """Seconds until ``browser``'s login expires (inf without a password; 0 when not logged in)."""
        if not self.required:
            return float("inf")
        return max(0.0, self._until.get(browser, 0.0) - self._now()) if self.valid(browser) else 0.0
