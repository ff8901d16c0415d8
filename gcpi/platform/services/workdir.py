"""The workdir: gcpi's embedded defaults, no server to start (docs/architecture.md, workdir layout).

``./gcpi-runs`` (``--workdir``) holds ``mlflow.db`` (the SQLite tracking store), ``artifacts/``
(MLflow artifact roots), ``tune/`` (Ray Tune storage, an absolute path), ``datasets/`` (directories
runs publish, ``ctx.log_dataset``), ``cache/`` (published directories downloaded from the storage) and
``jax-cache/`` (JAX's persistent compilation cache, shared by every trial and resumed run; or the
directory ``GCPI_JAX_CACHE`` names, one cache for every workdir).
Any MLflow tracking URI (``--tracking-uri`` / ``MLFLOW_TRACKING_URI``: an ``mlflow server``,
Postgres) and any Ray storage URI (``--storage`` / ``GCPI_STORAGE``: ``s3://...``) replace the
embedded ones; a storage URI also receives published directories under ``<storage>/datasets/``
(:mod:`gcpi.platform.services.storage`), so a trial on a node without this filesystem can download them.

Neither URI may carry a credential (:func:`url_credential`): both are written into Tune's state, the
trials' specs and messages. A password comes from the environment of the process that connects instead
(``MLFLOW_TRACKING_PASSWORD`` / ``MLFLOW_TRACKING_TOKEN``, ``PGPASSWORD`` or ``~/.pgpass``, the cloud's
own credentials).
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import os
import re
import shutil
import stat
import warnings
from pathlib import Path
from urllib.parse import parse_qsl, urlsplit

from gcpi.platform.config.yaml_source import ConfigError

DEFAULT_WORKDIR = "gcpi-runs"

CREDENTIAL_KEYS = ("password", "passwd", "pwd", "token", "secret", "access_key", "accesskey", "api_key", "apikey",
                   "signature")
"""Query parameters whose name contains one of these (case-insensitive, ``-`` read as ``_``) carry a credential."""
CREDENTIAL_NAMES = ("key", "sig", "auth")
"""Query parameters with exactly one of these names carry one too (an API key, a SAS signature)."""
_HTTP = ("http", "https")
_SQLALCHEMY_USERINFO = re.compile(r"(?P<user>[^:/?#@]*)(?::(?P<password>[^@]*))?@")  # SQLAlchemy's reading
_URL_IN_TEXT = re.compile(r"\b[A-Za-z][A-Za-z0-9+.-]*://[^\s'\"<>()\[\]]+")
_QUERY_PAIR = re.compile(r"(?P<lead>[?&;])(?P<key>[^=&;#]+)=(?P<value>[^&;#]*)")
_TRACKING_FIX = ("give the credential through the environment instead: MLFLOW_TRACKING_USERNAME and "
                 "MLFLOW_TRACKING_PASSWORD, or MLFLOW_TRACKING_TOKEN, for an MLflow server; PGPASSWORD or "
                 "~/.pgpass (mode 0600) for Postgres, with the user name alone in the URL")
_STORAGE_FIX = ("give the storage's credentials through its own environment instead (AWS_ACCESS_KEY_ID and "
                "AWS_SECRET_ACCESS_KEY, ~/.aws/credentials, an instance profile or workload identity)")


def is_credential_key(key: str) -> bool:
    """Whether a URL query parameter named ``key`` carries a credential (``password=``, ``token=``, ...)."""
    name = key.strip().lower().replace("-", "_")
    return name in CREDENTIAL_NAMES or any(word in name for word in CREDENTIAL_KEYS)


def url_credential(url: str) -> str | None:
    """What credential ``url`` holds, in words (never its value), or None: a password in its user info, user
    info at all in an http(s) URL (there the name is a token), or a credential query parameter."""
    scheme, sep, rest = url.partition("://")
    if not sep:
        return None
    netloc = re.split(r"[/?#]", rest, maxsplit=1)[0]
    userinfo = netloc.rpartition("@")[0] if "@" in netloc else None
    if scheme.lower() in _HTTP:
        if userinfo is not None:
            return ("a password in its user info (user:password@)" if ":" in userinfo
                    else "user info (name@), which in an http(s) URL is a token")
    elif (userinfo is not None and ":" in userinfo) or (
            (found := _SQLALCHEMY_USERINFO.match(rest)) and found.group("password") is not None):
        return "a password in its user info (user:password@)"
    for key, _value in parse_qsl(urlsplit(url).query, keep_blank_values=True):
        if is_credential_key(key):
            return f"the query parameter {key!r}"
    return None


def redacted(url: str) -> str:
    """``url`` fit for a message or a log: its user info and the values of credential query parameters ``***``."""
    scheme, sep, rest = url.partition("://")
    if sep:
        found = None if scheme.lower() in _HTTP else _SQLALCHEMY_USERINFO.match(rest)
        netloc = re.split(r"[/?#]", rest, maxsplit=1)[0]
        if found:
            rest = "***@" + rest[found.end():]
        elif "@" in netloc:
            rest = "***@" + rest[netloc.rindex("@") + 1:]
        url = f"{scheme}{sep}{rest}"
    return _QUERY_PAIR.sub(lambda m: f"{m['lead']}{m['key']}=***" if is_credential_key(m["key"]) else m[0], url)


def redacted_text(text: str) -> str:
    """``text`` (an error's message) with every URL in it :func:`redacted`."""
    return _URL_IN_TEXT.sub(lambda m: redacted(m[0]), text)


def check_url(url: str, where: str, fix: str) -> str:
    """``url`` if it holds no credential, else a ConfigError at ``where`` (``--tracking-uri``, ``$VAR``) that
    names the credential's form, not its value, and says where the credential goes instead (``fix``)."""
    if (what := url_credential(url)) is not None:
        raise ConfigError(where, None, "", f"the URL {redacted(url)} holds {what}, which gcpi would write into "
                                           f"its ledger, Tune's state and messages: {fix}")
    return url


class WorkdirError(RuntimeError):
    """A workdir the command cannot use as asked (missing, read-only, its disk full): one line, naming it."""


DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)
"""An OSError with one of these is a full disk (or quota): nothing to retry, nothing the store can wait out."""
NOT_WRITABLE_ERRNOS = (errno.EACCES, errno.EPERM, errno.EROFS)
"""An OSError with one of these is a path this process may not write (mode, owner, a read-only mount)."""


def free_space(path: str | os.PathLike) -> str:
    """The free space of the filesystem that holds ``path`` (or its nearest existing parent), in words:
    ``12.0 MB free``."""
    probe = Path(path)
    with contextlib.suppress(OSError):
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        free = shutil.disk_usage(probe).free
        return f"{free / 1e9:.1f} GB free" if free >= 1e9 else f"{free / 1e6:.1f} MB free"
    return "free space unknown"


def disk_full(where: str | os.PathLike, doing: str, reason: str, *, workdir: bool = True) -> WorkdirError:
    """The one line for a write refused because the disk of ``where`` (a workdir, else a directory) is full."""
    return WorkdirError(f"the disk of {'workdir ' if workdir else ''}{where} is full ({free_space(where)}): "
                        f"{reason} during {doing}")


def os_error(err: OSError, root: Path, doing: str) -> WorkdirError:
    """The one line for an OSError met while ``doing`` something in workdir ``root``: its disk full, a path in it
    this process may not write, a file where a directory should be, or else the error itself, named."""
    where = f" ({err.filename})" if err.filename is not None else ""
    if err.errno in DISK_FULL_ERRNOS:
        return disk_full(root, doing, f"{err.strerror}{where}")
    if err.errno in NOT_WRITABLE_ERRNOS:
        return WorkdirError(f"workdir {root} cannot be written: {err.strerror}{where} during {doing}; give a "
                            "--workdir you can write to")
    if err.errno in (errno.ENOTDIR, errno.EEXIST):
        return WorkdirError(f"workdir {root} cannot be made: {err.filename or root} is a file, not a directory")
    return WorkdirError(f"workdir {root}: {err.strerror or err}{where} during {doing}")


@dataclasses.dataclass(frozen=True)
class Workdir:
    """Where a run's ledger, artifacts, Ray storage, datasets and compile cache live."""

    root: Path
    tracking_uri: str
    storage: str

    @classmethod
    def resolve(cls, root: str | os.PathLike | None = None, tracking_uri: str | None = None,
                storage: str | None = None) -> Workdir:
        """The workdir at ``root`` (default ``./gcpi-runs``), with tracking/storage overrides or env vars (a
        relative ``$GCPI_JAX_CACHE`` is made absolute in the environment); a ConfigError if either URI holds
        a credential (:func:`url_credential`)."""
        path = Path(root or os.environ.get("GCPI_WORKDIR") or DEFAULT_WORKDIR).expanduser().resolve()
        uri = tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{path / 'mlflow.db'}"
        store = storage or os.environ.get("GCPI_STORAGE") or str(path / "tune")
        check_url(uri, "--tracking-uri" if tracking_uri else "$MLFLOW_TRACKING_URI", _TRACKING_FIX)
        check_url(store, "--storage" if storage else "$GCPI_STORAGE", _STORAGE_FIX)
        shared_cache = os.environ.get("GCPI_JAX_CACHE")
        if shared_cache:  # made absolute here: the trials inherit it and run in Ray's working directories
            os.environ["GCPI_JAX_CACHE"] = str(Path(shared_cache).expanduser().resolve())
        return cls(root=path, tracking_uri=uri, storage=store)

    @property
    def artifacts(self) -> Path:
        return self.root / "artifacts"

    @property
    def sqlite_path(self) -> Path | None:
        """The SQLite file of a ``sqlite:///`` tracking URI (the workdir's ``mlflow.db``, or another), else None."""
        return sqlite_path(self.tracking_uri)

    def require_ledger(self) -> Workdir:
        """This workdir, if its ledger is there to read; else a WorkdirError: no workdir (a typo), no ledger in
        it, or a ledger this process may not read. It creates nothing: what read-only commands (``gcpi ledger``,
        ``report``, ``ui``) call before they open the store, which MLflow would create (directories, the
        database, its tables). A tracking server or Postgres answers for itself."""
        db = self.sqlite_path
        if db is None:
            return self
        try:
            if db.is_file():
                if not os.access(db, os.R_OK):
                    raise WorkdirError(f"the ledger {db} cannot be read: permission denied")
                return self
            own = db == self.root / "mlflow.db"
            if own and not self.root.exists():
                raise WorkdirError(f"no workdir {self.root} (no ledger at {db}; give the --workdir of earlier runs, "
                                   "or set $GCPI_WORKDIR)")
            if own and not self.root.is_dir():
                raise WorkdirError(f"workdir {self.root} is a file, not a directory (no ledger there)")
        except OSError as err:  # a parent this process may not search
            raise WorkdirError(f"the ledger {db} cannot be read: {err.strerror}") from err
        if own:
            raise WorkdirError(f"no ledger in workdir {self.root} (no mlflow.db there: nothing has run with this "
                               "--workdir yet)")
        raise WorkdirError(f"no ledger at {db} (the SQLite file of the tracking URI does not exist)")

    def check_writable(self, doing: str) -> Workdir:
        """This workdir, if this process may write in it (and to its ``mlflow.db``, if there): else a WorkdirError
        naming what it cannot write. A workdir not made yet passes (``create`` makes it)."""
        paths = [self.root] + ([db] if (db := self.sqlite_path) is not None and db.parent == self.root else [])
        for path in paths:
            if path.exists() and not os.access(path, os.W_OK | (os.X_OK if path.is_dir() else 0)):
                raise WorkdirError(f"workdir {self.root} is read-only for this user ({path} is mode "
                                   f"{stat.filemode(path.stat().st_mode)}): {doing} writes there; give a "
                                   "--workdir you can write to")
        return self

    @property
    def artifact_root(self) -> Path | None:
        """Where new MLflow experiments keep artifacts: the workdir's for the embedded store, else the server's."""
        return self.artifacts if self.tracking_uri.startswith("sqlite:") else None

    @property
    def datasets(self) -> Path:
        return self.root / "datasets"

    @property
    def jax_cache(self) -> Path:
        """``jax-cache/``, or ``$GCPI_JAX_CACHE`` (a cache shared across workdirs: each compiles once)."""
        shared = os.environ.get("GCPI_JAX_CACHE")
        return Path(shared).expanduser().resolve() if shared else self.root / "jax-cache"

    @property
    def runs(self) -> Path:
        """Local state of in-process runs (their checkpoints)."""
        return self.root / "runs"

    def create(self) -> Workdir:
        """Make the local directories, the workdir (and a local Ray storage) private to this user (0700);
        warns if an existing one is another user's, or group- or world-writable. Why: ``gcpi resume`` unpickles Tune's
        state from the storage and every trial runs compiled code from ``jax-cache/``, so whoever can
        write there can run code as the next user of the workdir. A workdir this user may not write (or its
        ``mlflow.db``: checked first), a file in its path or a full disk is one WorkdirError."""
        roots = [self.root] + ([Path(self.storage)] if "://" not in self.storage else [])
        roots += [self.jax_cache] if not self.jax_cache.is_relative_to(self.root) else []
        try:
            self.check_writable("a run")
            for root in roots:
                _private_dir(root)
            for path in (self.artifacts, self.datasets, self.jax_cache, self.runs):
                path.mkdir(parents=True, exist_ok=True)
        except OSError as err:  # a file in its path, a parent not ours, a full disk: one line, no traceback
            raise os_error(err, self.root, "making its directories") from err
        return self

    def environment(self) -> dict[str, str]:
        """Env vars that point a worker process at this workdir."""
        return {"GCPI_WORKDIR": str(self.root), "MLFLOW_TRACKING_URI": self.tracking_uri,
                "GCPI_STORAGE": self.storage}


def sqlite_path(tracking_uri: str) -> Path | None:
    """The file a ``sqlite:///PATH`` tracking URI opens (None for another store, or an in-memory database)."""
    if not tracking_uri.startswith("sqlite:///"):
        return None
    path = tracking_uri.removeprefix("sqlite:///").split("?", 1)[0]
    return Path(path) if path and path != ":memory:" else None


class UnsafeWorkdirWarning(UserWarning):
    """A workdir (or Ray storage) that other users can write to."""


def _private_dir(path: Path) -> None:
    """Create ``path`` 0700 (its missing parents too, with the umask's mode); warn when an existing one is
    group- or world-writable."""
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileExistsError):  # made concurrently by another trial
            path.mkdir(mode=0o700)
        return
    info = path.stat()
    if info.st_uid != os.getuid():
        warnings.warn(f"{path} belongs to uid {info.st_uid}, not to you: its owner can run code in your runs "
                      "(Tune's pickled state, jax-cache/); use a workdir of your own unless you trust them",
                      UnsafeWorkdirWarning, stacklevel=3)
    mode = info.st_mode
    if mode & (stat.S_IWGRP | stat.S_IWOTH):
        warnings.warn(f"{path} is writable by other users (mode {stat.filemode(mode)}): anyone who can write "
                      "there can run code in your runs (Tune's pickled state, jax-cache/); chmod 700 it "
                      "unless you trust them all", UnsafeWorkdirWarning, stacklevel=3)


def enable_compilation_cache(path: Path) -> None:
    """Turn on JAX's persistent compilation cache at ``path`` (every compile of >= 0.5 s is kept)."""
    import jax

    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
