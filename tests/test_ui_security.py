"""Who may use the screen: a non-local bind needs a password, the password is kept only as an
Argon2id hash in a private file, a wrong one is refused, logins expire."""

from __future__ import annotations

import io
import stat

import pytest

pytest.importorskip("argon2")

from tractionlab.app.cli import main
from tractionlab.core.validation import ValidationError
from tractionlab.ui.security import Logins, PasswordFile, check_bind, is_loopback

SECRET = "correct horse battery"


@pytest.fixture
def passwords(tmp_path):
    return PasswordFile(tmp_path / "config" / "ui_password")


def test_the_password_is_kept_as_a_private_argon2id_hash(passwords):
    assert not passwords.is_set and not passwords.verify(SECRET)
    path = passwords.set(SECRET)
    text = path.read_text()
    assert text.startswith("$argon2id$") and SECRET not in text
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert passwords.verify(SECRET)
    assert not passwords.verify("correct horse battery ")  # not even one character more
    assert not passwords.verify("")


def test_a_short_password_is_refused_and_replacing_one_needs_the_old(passwords):
    with pytest.raises(ValidationError, match="at least 10 characters"):
        passwords.set("short")
    passwords.set(SECRET)
    with pytest.raises(ValidationError, match="current password"):
        passwords.set("another password here")
    with pytest.raises(ValidationError, match="current password"):
        passwords.set("another password here", old="wrong guess!")
    passwords.set("another password here", old=SECRET)
    assert passwords.verify("another password here") and not passwords.verify(SECRET)


@pytest.mark.parametrize("host", ["127.0.0.1", "127.3.2.1", "::1", "localhost"])
def test_loopback_needs_no_password(host, passwords):
    assert is_loopback(host)
    check_bind(host, passwords)


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.20", "::", "clinic-screen.example"])
def test_another_address_needs_a_password_set_first(host, passwords):
    assert not is_loopback(host)
    with pytest.raises(ValidationError, match=r"--host.*password set first"):
        check_bind(host, passwords)
    passwords.set(SECRET)
    check_bind(host, passwords)


def test_the_command_refuses_a_non_local_bind_without_a_password(tmp_path, capsys):
    status = main(["ui", "--host", "0.0.0.0", "--password-file", str(tmp_path / "pw"), "--db",
                   str(tmp_path / "r.sqlite")])  # fmt: skip
    err = capsys.readouterr().err
    assert status == 2 and "tractionlab ui: error: --host: expected 127.0.0.1, or a password set first" in err
    assert not (tmp_path / "r.sqlite").exists()  # refused before anything was opened


def test_the_command_sets_the_password_once_asked_twice(tmp_path, monkeypatch, capsys):
    pw = tmp_path / "pw"
    monkeypatch.setattr("sys.stdin", io.StringIO(f"{SECRET}\n{SECRET}\n"))
    assert main(["ui", "--set-password", "--password-file", str(pw)]) == 0
    assert "password set" in capsys.readouterr().out and PasswordFile(pw).verify(SECRET)
    monkeypatch.setattr("sys.stdin", io.StringIO(f"{SECRET}\nnew password one\nnew password two\n"))
    assert main(["ui", "--set-password", "--password-file", str(pw)]) == 2  # the two differ
    assert "the same password twice" in capsys.readouterr().err and PasswordFile(pw).verify(SECRET)


class _Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_logins_expire_after_the_timeout_without_an_action(passwords):
    passwords.set(SECRET)
    clock = _Clock()
    logins = Logins(passwords, timeout=60.0, clock=clock)
    assert logins.required and not logins.valid("browser-a")
    assert not logins.login("browser-a", "wrong password")
    assert not logins.valid("browser-a")
    assert logins.login("browser-a", SECRET) and logins.valid("browser-a") and not logins.valid("browser-b")
    clock.now += 59.0
    assert logins.touch("browser-a")  # an action extends the login
    clock.now += 59.0
    assert logins.valid("browser-a") and logins.left("browser-a") == pytest.approx(1.0)
    clock.now += 1.0
    assert not logins.valid("browser-a") and not logins.touch("browser-a")  # expired: log in again
    assert logins.login("browser-a", SECRET)
    logins.logout("browser-a")
    assert not logins.valid("browser-a")


def test_without_a_password_no_login_is_needed(passwords):
    logins = Logins(passwords, timeout=1.0)
    assert not logins.required and logins.valid("anyone") and logins.touch("anyone")
