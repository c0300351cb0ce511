"""The key store: the CURVE key pairs and authorised public keys that make the solver link and the live-goal endpoint
authenticated by default (docs/auth.md).

One directory (``$SIMPPI_KEYS``, else ``~/.config/simppi/keys``; ``server.keys_dir`` / ``robot.keys_dir`` override
both), mode 0700, holds::

    solver.key  solver.key_secret            the solver's pair (simppi-solver makes it on first use)
    robot.key   robot.key_secret             the robot's pair (simppi-robot makes it on first use); its live-goal
                                             endpoint serves with the same pair
    goal_client.key  goal_client.key_secret  the pair of simppi-goal / simppi-world (made on their first use)
    robots/*.key                             the robots the solver accepts
    goal_clients/*.key                       the goal clients the robot's live-goal endpoint accepts

Each process makes only its own pair, and a robot or goal client that makes its pair lists its public key in the
store's ``robots/`` or ``goal_clients/`` at once: on one host (the loopback simulation, CI) both processes find each
other's keys with no step of the user. On two hosts, each host's store has only its own pairs: the peers' public
keys are copied across with ``simppi-keys export`` / ``import`` / ``authorize`` (:mod:`shared.keys_cli`), and a
missing one stops the process at start with one line that says which file to copy where (:class:`MissingKeyError`).

Anyone who can read the store can read the secrets in it, so nothing is lost when a process of the same user lists
a key in it: the store's own mode (0700, checked at every use) is what keeps strangers out.
"""

from __future__ import annotations

import fcntl
import logging
import os
import shutil
import stat
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, NamedTuple

from shared.config import AUTH_MODES
from shared.errors import ConfigError
from shared.protocol import CurveKeys, generate_key_pair, load_public_key, load_secret_key

log = logging.getLogger("simppi.keys")

KEYS_ENV = "SIMPPI_KEYS"  # the store's directory, where the config field leaves it "" (tests set it per session)
DEFAULT_KEYS_DIR = "~/.config/simppi/keys"
PAIRS = ("solver", "robot", "goal_client")  # the pairs a store may hold, one per role
LISTS = {"robot": "robots", "goal_client": "goal_clients"}  # role -> the folder its accepted public keys are in
SERVES = {"robots": "solver", "goal_clients": "robot"}  # that folder -> the process that accepts the keys in it


class MissingKeyError(ConfigError):
    """A peer's public key is not in the key store; the message says which file to copy where (one line)."""

    def __init__(self, field: str, path: Path, how: str) -> None:
        super().__init__(field, str(path), how)
        self.args = (f"no {path.stem} public key at {path} ({field}): {how}",)


class ServerCurve(NamedTuple):
    """What a CURVE server socket needs: its own pair and the folder of the clients' public keys it accepts."""

    keys: CurveKeys
    authorized: str  # a directory of NAME.key files (shared.handshake.ZapHandler reloads it when it changes)
    store: bool  # from the key store (an empty list is a warning: clients on this host list themselves later)


class ClientCurve(NamedTuple):
    """What a CURVE client socket needs: its own pair and the server's public key."""

    keys: CurveKeys
    server_public: bytes


def keys_dir(configured: str = "") -> Path:
    """The store's directory: ``configured`` (a config field), else ``$SIMPPI_KEYS``, else ~/.config/simppi/keys."""
    return Path(os.path.expanduser(configured or os.environ.get(KEYS_ENV) or DEFAULT_KEYS_DIR))


class KeyStore:
    """One key store directory (see the module's text). ``field`` names the setting it came from, for errors."""

    def __init__(self, root: str | Path, field: str = KEYS_ENV) -> None:
        self.root = Path(root)
        self.field = field

    @classmethod
    def from_setting(cls, configured: str, field: str) -> "KeyStore":
        return cls(keys_dir(configured), field)

    def _open(self) -> None:
        """Create the directory (0700) if missing; refuse one that others may open (its secrets would be theirs)."""
        try:
            self.root.mkdir(mode=0o700, parents=True, exist_ok=True)
            mode = self.root.stat().st_mode
        except OSError as exc:
            raise ConfigError(self.field, str(self.root), f"a directory this user can create for the CURVE keys "
                              f"({exc.strerror or exc})") from None
        if not stat.S_ISDIR(mode):
            raise ConfigError(self.field, str(self.root), "a directory for the CURVE keys, not a file")
        if mode & 0o077:
            raise ConfigError(self.field, str(self.root), f"a key store only its owner can open (mode "
                              f"{stat.S_IMODE(mode):04o} lets others read the secret keys: chmod 700 {self.root})")

    @contextmanager
    def _locked(self) -> Iterator[None]:
        """Hold the store's lock file: a solver and a robot starting together never make a pair twice."""
        self._open()
        with open(self.root / ".lock", "a") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    def path(self, name: str, secret: bool = False) -> Path:
        return self.root / f"{name}.key{'_secret' if secret else ''}"

    def pair(self, role: str) -> CurveKeys:
        """``role``'s own key pair, made on first use (secret file 0600); a robot's or goal client's public key is
        listed in the store at once, so a solver or robot on this host accepts it."""
        secret = self.path(role, secret=True)
        with self._locked():
            if not secret.exists():
                generate_key_pair(str(self.root), role, force=True)
                log.info("made the %s key pair in %s (first use)", role, self.root)
                if role in LISTS:
                    self._list(self.path(role), LISTS[role], role)
        return load_secret_key(str(secret), self.field)

    def peer(self, role: str, how: str) -> bytes:
        """The public key of ``role`` (the server this process connects to); MissingKeyError saying ``how`` to get
        it here when it is not in the store."""
        path = self.path(role)
        self._open()
        if not path.exists():
            raise MissingKeyError(self.field, path, how)
        return load_public_key(str(path), self.field)

    def listed(self, folder: str) -> Path:
        """The folder of the public keys accepted by the process that serves ``folder`` (created, 0700)."""
        self._open()
        path = self.root / folder
        path.mkdir(mode=0o700, exist_ok=True)
        return path

    def _list(self, public: Path, folder: str, name: str) -> Path:
        """Copy a public key file into ``folder`` as NAME.key (atomically: the ZAP handler may read it now)."""
        target = self.listed(folder) / f"{name}.key"
        tmp = target.with_suffix(f".{os.getpid()}.tmp")
        shutil.copyfile(public, tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
        return target

    def authorize(self, role: str, file: str | Path, name: str) -> Path:
        """List the public key in ``file`` (a robot's or goal client's, from another host) as ``name``."""
        load_public_key(str(file), "FILE")  # a bad file fails here, before it is listed
        if not name or os.sep in name or name.startswith("."):
            raise ConfigError("--name", name, "a plain file name such as 'robot2'")
        with self._locked():
            return self._list(Path(file), LISTS[role], name)

    def import_server(self, role: str, file: str | Path) -> Path:
        """Take the public key in ``file`` as this host's ``role`` server key (the solver's on a robot host, the
        robot's on a goal-client host). Refused where this host has that role's own pair: it is the one in force."""
        load_public_key(str(file), "FILE")
        with self._locked():
            if self.path(role, secret=True).exists():
                raise ConfigError("FILE", str(file), f"a host without a {role} key pair of its own: this store has "
                                  f"{self.path(role, secret=True)}, so a {role} of this host is the one its peers "
                                  "use (on one host nothing needs importing)")
            target = self.path(role)
            tmp = target.with_suffix(f".{os.getpid()}.tmp")
            shutil.copyfile(file, tmp)
            os.chmod(tmp, 0o644)
            os.replace(tmp, target)
        return target


def _copy_hint(role: str, store: Path, here: str) -> str:
    """How a missing ``role`` public key gets into ``store``: from the host where ``role`` runs, or by starting it
    here first."""
    return (f"copy {role}.key from the {role}'s host (there: simppi-keys export {role} {role}.key; here: "
            f"simppi-keys import {role} {role}.key), or, on one host, start simppi-{role} once first (it makes its "
            f"key pair in {store}); {here}")


def _listed_files(secret_key: str, authorized: str, secret_field: str, authorized_field: str) -> ServerCurve:
    """A server's explicit key files: its secret key file and a folder of at least one client public key."""
    keys = load_secret_key(secret_key, secret_field)
    listed = [f for f in os.listdir(authorized) if f.endswith(".key")] if os.path.isdir(authorized) else []
    for name in listed:  # a bad file in the folder fails here, naming it
        load_public_key(os.path.join(authorized, name), authorized_field)
    if not listed:
        raise ConfigError(authorized_field, authorized, "a directory holding the public key files (NAME.key) of the "
                          "clients to accept")
    return ServerCurve(keys, authorized, False)


def solver_curve(sc) -> ServerCurve | None:
    """The solver socket's CURVE from ``[server]``: server.curve_* files when given, else the store's solver pair
    and its robots/ list; None for ``server.auth = "none"``."""
    if sc.auth == "none":
        return None
    if sc.curve_secret_key:
        return _listed_files(sc.curve_secret_key, sc.curve_authorized_keys, "server.curve_secret_key",
                             "server.curve_authorized_keys")
    store = KeyStore.from_setting(sc.keys_dir, "server.keys_dir")
    return ServerCurve(store.pair("solver"), str(store.listed("robots")), True)


def goal_endpoint_curve(rc) -> ServerCurve | None:
    """The live-goal endpoint's CURVE from ``[robot]``: robot.goal_curve_* files when given, else the store's robot
    pair and its goal_clients/ list; None for ``robot.goal_auth = "none"``."""
    if rc.goal_auth == "none":
        return None
    if rc.goal_curve_secret_key:
        return _listed_files(rc.goal_curve_secret_key, rc.goal_curve_authorized_keys, "robot.goal_curve_secret_key",
                             "robot.goal_curve_authorized_keys")
    store = KeyStore.from_setting(rc.keys_dir, "robot.keys_dir")
    return ServerCurve(store.pair("robot"), str(store.listed("goal_clients")), True)


def robot_link_curve(rc) -> ClientCurve | None:
    """The robot's end of the solver link from ``[robot]``: robot.curve_* files when given, else the store's robot
    pair and solver.key; None for ``robot.auth = "none"``. A missing solver key stops the robot here."""
    if rc.auth == "none":
        return None
    if rc.curve_secret_key:
        return ClientCurve(load_secret_key(rc.curve_secret_key, "robot.curve_secret_key"),
                           load_public_key(rc.curve_server_key, "robot.curve_server_key"))
    store = KeyStore.from_setting(rc.keys_dir, "robot.keys_dir")
    keys = store.pair("robot")
    return ClientCurve(keys, store.peer("solver", _copy_hint("solver", store.root, "robot.auth = \"none\" runs plain "
                                                            "TCP, unauthenticated")))


def goal_client_curve(auth: str, keys_dir_setting: str = "", secret_key: str = "", server_key: str = "",
                      flag: str = "--keys") -> ClientCurve | None:
    """A live-goal client's keys (simppi-goal, simppi-world, tools): explicit files when given, else the store's
    goal_client pair (listed in the store on first use) and the robot's public key; None for ``auth = "none"``."""
    if auth not in AUTH_MODES:
        raise ConfigError("--auth", auth, f"one of {AUTH_MODES}")
    if auth == "none":
        return None
    if secret_key:
        return ClientCurve(load_secret_key(secret_key, "--curve-secret-key"),
                           load_public_key(server_key, "--curve-server-key"))
    store = KeyStore.from_setting(keys_dir_setting, flag)
    keys = store.pair("goal_client")
    return ClientCurve(keys, store.peer("robot", _copy_hint("robot", store.root, "and on the robot's host run "
                                                           "simppi-keys authorize goal_client with this host's "
                                                           "goal_client.key (simppi-keys export goal_client)")))


def warn_plain(what: str, setting: str, endpoint: str) -> str:
    """The WARNING line of a process asked for plain mode by name (logged at start, on each side)."""
    text = (f"{setting} = \"none\": the {what} on {endpoint} is plain, unauthenticated ZeroMQ: any process that can "
            "reach it can send to it and be answered (docs/auth.md); remove the setting for CURVE")
    log.warning(text)
    return text
