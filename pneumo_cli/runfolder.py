"""The run folder: its name, its exclusive claim, its layout, safe writes into it, and reading it back.

A run folder holds one run: ``profile.yaml`` (everything needed to repeat it), ``log.csv`` (the tick
log, streamed as the run goes), ``log.mat``, ``metrics.json`` and the overview figure ``overview.svg``. While a run writes it,
the folder holds ``.pneumo.lock``: an advisory lock (``flock``) held for the whole run, so a second
writer is refused with one line, and a lock left by a crashed process is recognised as stale (the
kernel drops a dead process's lock).

Every output of every command goes through :func:`write_output` / :func:`open_output` (the one
writer): a new or regular file is written to a temporary file beside it and renamed over it (a
reader never sees half a file, a full disk leaves no partial file); an existing regular file is
replaced only when the command was told so (``--overwrite``); a path the user named that exists
and is something else is written *through* (a device, a pipe) and never replaced; a symlink the
user named is written through to its target, while a symlink inside a folder (a file name the
command chose, such as ``RUN/overview.png``) is never followed: a folder received from someone
else cannot redirect a write.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import json
import math
import os
import socket
import stat
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Callable, Iterator

from pneumo_cli.errors import PneumoError

PROFILE = "profile.yaml"
LOG = "log.csv"
MAT = "log.mat"
METRICS = "metrics.json"
LOCK = ".pneumo.lock"
OVERVIEW = "overview.svg"  # drawn by every run (pneumo_cli/svgplot.py); the PNGs come from pneumo log plot
PLOTS = (OVERVIEW, "overview.png", "position.png", "error.png", "pressures.png", "valves.png")
RUNS_ROOT = Path("runs")


class RunFolderError(PneumoError):
    """A run folder cannot be claimed, written or read; the message is one line naming the path."""


# ------------------------------------------------------------------------------------- naming


def fresh_folder(root: Path = RUNS_ROOT, prefix: str = "", suffix: str = "") -> Path:
    """``root/<prefix><timestamp><suffix>``, numbered ``-2``, ``-3``... if that exists already.

    A name, not a claim: :func:`claim` is what makes it ours (two processes picking the same name
    in the same second are told apart there)."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{prefix}{stamp}{suffix}"
    folder, n = base, 1
    while folder.exists() or folder.is_symlink():
        n += 1
        folder = base.with_name(f"{base.name}-{n}")
    return folder


def default_folder(system: str, controller: str, trajectory: str, root: Path = RUNS_ROOT) -> Path:
    return fresh_folder(root, suffix=f"-{system}-{controller}-{trajectory}")


# -------------------------------------------------------------------------- checking outputs


def check_folder_option(path: Path | str | None, option: str = "--out", overwrite: bool | None = False) -> Path | None:
    """Refuse an output folder that cannot be used, before any work starts: ``''``, a file, a
    non-empty folder (unless ``overwrite``, and then only a folder pneumo wrote), a folder in use.
    ``overwrite=None``: the command has no ``--overwrite`` option."""
    if path is None:
        return None
    text = os.fspath(path)
    if text.strip() in ("", "."):
        raise RunFolderError(f"{option} {text!r}: expected a path to a run folder (e.g. runs/my-run), not the current directory")
    folder = Path(text).expanduser()
    if folder.exists() and not folder.is_dir():
        raise RunFolderError(f"{option} {folder}: exists and is not a folder")
    if folder.is_symlink() and not folder.exists():
        raise RunFolderError(f"{option} {folder}: a broken symbolic link")
    if folder.is_dir():
        _check_reusable(folder, option, overwrite)
        if is_locked(folder):
            raise RunFolderError(f"{option} {folder}: in use by another pneumo process ({_lock_owner(folder)}); choose another {option}")
    else:
        parent = _existing_parent(folder)
        if not parent.is_dir():
            raise RunFolderError(f"{option} {folder}: {parent} is not a folder")
        _probe(parent, f"{option} {folder}: cannot create it in {parent}")
    return folder


def check_file_option(path: Path | str | None, option: str, overwrite: bool = True, create_parents: bool = False) -> Path | None:
    """Refuse an output file that cannot be written, before any work starts."""
    if path is None:
        return None
    text = os.fspath(path)
    if not text.strip():
        raise RunFolderError(f"{option} {text!r}: expected a file path")
    target = Path(text).expanduser()
    if target.is_dir():
        raise RunFolderError(f"{option} {target}: is a folder; expected a file path")
    if target.is_symlink() and not target.exists():
        raise RunFolderError(f"{option} {target}: a symbolic link to {os.readlink(target)}, which does not exist; refusing to write through it")
    if target.exists():
        if not is_stream(target) and not overwrite:
            raise RunFolderError(f"{option} {target}: exists; add --overwrite to replace it")
        if not os.access(target, os.W_OK):
            raise RunFolderError(f"{option} {target}: not writable")
        return target
    parent = target.parent if target.parent.exists() else _existing_parent(target)
    if not parent.is_dir():
        raise RunFolderError(f"{option} {target}: {parent} is not a folder")
    _probe(parent, f"{option} {target}: cannot write in {parent}")
    if not create_parents and parent != target.parent:
        raise RunFolderError(f"{option} {target}: no folder {target.parent}")
    return target


def _probe(folder: Path, message: str) -> None:
    """Whether a file can be created in ``folder``, by creating one (permission bits say nothing
    for root, nor for a read-only or special file system)."""
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        raise RunFolderError(f"{message}: {exc.strerror or exc}") from None


def _existing_parent(path: Path) -> Path:
    for parent in path.absolute().parents:
        if parent.exists():
            return parent
    return Path("/")


def _entries(folder: Path) -> list[str]:
    return [name for name in os.listdir(folder) if name != LOCK]


def looks_like_run_folder(folder: Path) -> bool:
    """A folder pneumo wrote: only names of the run folder layout (and sub-run folders of those)."""
    return (folder / PROFILE).is_file() or (folder / LOG).is_file() or (folder / METRICS).is_file()


def _check_reusable(folder: Path, option: str, overwrite: bool | None) -> None:
    entries = _entries(folder)
    if not entries:
        return
    if not overwrite:
        hint = "" if overwrite is None else ", or add --overwrite to empty it first"
        raise RunFolderError(f"{option} {folder}: exists and is not empty; choose a new folder{hint}")
    if not looks_like_run_folder(folder):
        raise RunFolderError(f"{option} {folder}: not a pneumo run folder (no {PROFILE}, {LOG} or {METRICS}); refusing to empty it")


# ----------------------------------------------------------------------------- the claim


def _lock_owner(folder: Path) -> str:
    try:
        text = (folder / LOCK).read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        return "unknown process"
    return text.splitlines()[0] if text else "unknown process"


def is_locked(folder: Path) -> bool:
    """True while a live process holds the folder's lock."""
    import fcntl

    try:
        fd = os.open(folder / LOCK, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError as exc:
        if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EACCES):
            return True
        return os.fstat(fd).st_size > 0  # no flock here: a lock file with an owner line is a claim
    finally:
        os.close(fd)
    return False


@dataclass
class RunFolder:
    """A claimed run folder: ours until :meth:`release` (or the process ends)."""

    path: Path
    _fd: int | None = field(default=None, repr=False)

    def file(self, name: str) -> Path:
        return self.path / name

    def release(self) -> None:
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.path / LOCK)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> "RunFolder":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def claim(path: Path, option: str = "--out", overwrite: bool = False) -> RunFolder:
    """Create (or take) ``path`` as this process's run folder, exclusively.

    Refused with one line when another live process holds it, when it is not empty (unless
    ``overwrite``: then it is emptied first, only if it is a run folder), or when it cannot be made.
    """
    import fcntl

    folder = Path(path)
    check_folder_option(folder, option, overwrite)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunFolderError(f"{option} {folder}: cannot create the run folder: {exc.strerror or exc}") from None
    lock_path = folder / LOCK
    for _ in range(5):
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
        except OSError as exc:
            raise RunFolderError(f"{option} {folder}: cannot lock the run folder: {exc.strerror or exc}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EACCES):
                # A file system without flock (some network mounts): create-only is the claim.
                return _claim_create_only(folder, option, overwrite)
            raise RunFolderError(f"{option} {folder}: in use by another pneumo process ({_lock_owner(folder)}); choose another {option}") from None
        # The holder before us may have unlinked the lock file between our open and our flock:
        # only the lock file still at the path counts.
        try:
            same = os.stat(lock_path, follow_symlinks=False).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    else:
        raise RunFolderError(f"{option} {folder}: cannot lock the run folder (it keeps changing)")
    claimed = RunFolder(folder, fd)
    try:
        entries = _entries(folder)
        if entries:
            _check_reusable(folder, option, overwrite)
            _empty(folder, entries)
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()} on {socket.gethostname()} since {_dt.datetime.now():%Y-%m-%d %H:%M:%S}\n".encode())
    except BaseException:
        claimed.release()
        raise
    return claimed


def _claim_create_only(folder: Path, option: str, overwrite: bool) -> RunFolder:
    """The claim where ``flock`` is not supported: the lock file is created exclusively (a lock
    left by a crash must then be removed by hand, as the message says)."""
    lock_path = folder / LOCK
    with contextlib.suppress(OSError):
        if lock_path.stat().st_size == 0:  # the empty file our flock attempt created
            lock_path.unlink()
    try:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o644)
    except FileExistsError:
        raise RunFolderError(f"{option} {folder}: in use by another pneumo process ({_lock_owner(folder)}); "
                             f"if none is running, remove {lock_path}") from None
    except OSError as exc:
        raise RunFolderError(f"{option} {folder}: cannot lock the run folder: {exc.strerror or exc}") from None
    claimed = RunFolder(folder, fd)
    try:
        entries = _entries(folder)
        if entries:
            _check_reusable(folder, option, overwrite)
            _empty(folder, entries)
        os.write(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode())
    except BaseException:
        claimed.release()
        raise
    return claimed


def _empty(folder: Path, entries: list[str]) -> None:
    import shutil

    for name in entries:
        entry = folder / name
        try:
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
        except OSError as exc:
            raise RunFolderError(f"--overwrite {folder}: cannot remove {name}: {exc.strerror or exc}") from None


# ------------------------------------------------------------------------------ safe writes


def is_stream(path: Path) -> bool:
    """/dev/stdout, /dev/null, /proc/self/fd/N...: written through, whatever they point to (the
    shell may have opened the regular file behind /dev/stdout: replacing it would lose the output)."""
    text = os.path.abspath(os.fspath(path))
    return text.startswith(("/dev/", "/proc/")) or (Path(text).exists() and not _is_regular(Path(text)))


def _is_regular(path: Path) -> bool:
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except OSError:
        return False


def check_output(path: Path | str, option: str = "", overwrite: bool = True, inside: bool = False) -> Path:
    """Refuse, before anything is written, what :func:`open_output` would refuse: a folder, a
    broken symlink, an existing regular file without ``overwrite``, and (``inside``: a name the
    command chose within a folder) any symlink."""
    target = Path(path)
    where = f"{option} {target}" if option else str(target)
    if target.is_symlink() and inside:
        raise RunFolderError(f"{where}: a symbolic link (to {os.readlink(target)}) inside the folder; refusing to write "
                             "through it (remove it, or choose another output)")
    if target.is_dir():
        raise RunFolderError(f"{where}: is a folder; expected a file path")
    if target.is_symlink() and not target.exists():
        raise RunFolderError(f"{where}: a symbolic link to {os.readlink(target)}, which does not exist; refusing to write through it")
    if target.exists() and not is_stream(target) and not overwrite:
        raise RunFolderError(f"{where}: exists; add --overwrite to replace it")
    return target


@contextlib.contextmanager
def open_output(path: Path | str, mode: str = "w", encoding: str | None = "utf-8", newline: str | None = None,
                option: str = "", overwrite: bool = True, inside: bool = False) -> Iterator[IO]:
    """A file to write ``path`` through, all or nothing.

    A new path or a regular file (also behind a symlink the user named, which stays a symlink):
    written to a temporary file in the same folder, renamed over the target on success, removed on
    failure. Anything else that exists (a device such as /dev/null, a pipe, /dev/stdout): written
    through, never replaced. Refused (:func:`check_output`): a folder, an existing regular file
    without ``overwrite``, a symlink when ``inside`` (a name the command chose within a folder).
    """
    target = check_output(path, option, overwrite, inside)
    where = f"{option} {target}" if option else str(target)
    if "b" in mode:  # bytes: open() refuses an encoding or a newline
        encoding = newline = None
    if target.exists() and is_stream(target):
        try:
            handle = open(target, mode, encoding=encoding, newline=newline)
        except OSError as exc:
            raise RunFolderError(f"{where}: cannot write: {exc.strerror or exc}") from None
        with handle:
            yield handle
        return
    real = Path(os.path.realpath(target)) if target.is_symlink() else target
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{real.name}.", suffix=".tmp", dir=real.parent if str(real.parent) else ".")
    except OSError as exc:
        raise RunFolderError(f"{where}: cannot write: {exc.strerror or exc}") from None
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, mode, encoding=encoding, newline=newline) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        _replace(tmp, real)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _replace(tmp: Path, real: Path) -> None:
    """Put the finished temporary in place of ``real``, with ``real``'s permissions if it exists
    (else a new file's, under the umask)."""
    if real.exists():
        with contextlib.suppress(OSError):
            os.chmod(tmp, stat.S_IMODE(os.stat(real).st_mode))
    else:
        os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, real)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_output(path: Path | str, data: bytes | str, option: str = "", overwrite: bool = True, inside: bool = False,
                 check: Callable[[Path], None] | None = None, create_parents: bool = False) -> Path:
    """Write ``data`` to ``path`` by the rules of :func:`open_output`; returns the path written.

    ``check(file)``: called with a complete copy of the data before it replaces anything (e.g.
    load a profile overlay back); raising there leaves ``path`` as it was. ``create_parents``:
    make missing folders. Any failure (a full disk too) is one :class:`RunFolderError` line naming
    ``option`` and the path, with no temporary or partial file left behind."""
    target = Path(path)
    where = f"{option} {target}" if option else str(target)
    payload = data.encode("utf-8") if isinstance(data, str) else data
    check_output(target, option, overwrite, inside)
    try:
        if create_parents and not target.parent.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
        if check is not None:
            if target.exists() and is_stream(target):  # a device: check a copy elsewhere, then write through
                with tempfile.TemporaryDirectory() as scratch:
                    copy = Path(scratch) / (target.name or "output")
                    copy.write_bytes(payload)
                    check(copy)
            else:
                _write_checked(target, payload, option, overwrite, inside, check)
                return target
        with open_output(target, "wb", option=option, overwrite=overwrite, inside=inside) as handle:
            handle.write(payload)
    except OSError as exc:
        raise RunFolderError(f"{where}: cannot write: {exc.strerror or exc}") from None
    return target


def _write_checked(target: Path, payload: bytes, option: str, overwrite: bool, inside: bool, check: Callable[[Path], None]) -> None:
    """The temporary file of :func:`open_output` is complete (flushed) before ``check`` sees it."""
    real = Path(os.path.realpath(target)) if target.is_symlink() else target
    fd, tmp_name = tempfile.mkstemp(prefix=f".{real.name}.", suffix=real.suffix or ".tmp", dir=real.parent if str(real.parent) else ".")
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(payload)
            handle.flush()
            os.fsync(handle.fileno())
        check(tmp)
        check_output(target, option, overwrite, inside)  # again: nothing appeared there meanwhile
        _replace(tmp, real)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_bytes(path: Path | str, data: bytes, inside: bool = False) -> None:
    """A run folder's own file (replaced: the folder was claimed empty or with --overwrite)."""
    write_output(path, data, inside=inside)


def write_text(path: Path | str, text: str, inside: bool = False) -> None:
    write_bytes(path, text.encode("utf-8"), inside=inside)


def strict_json(data: Any, indent: int | None = 2) -> str:
    """JSON that every parser reads: NaN and infinities become null (``json.dumps`` would write the
    bare words ``NaN``/``Infinity``, which are not JSON)."""
    return json.dumps(_finite(data), indent=indent, allow_nan=False)


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if hasattr(value, "tolist") and callable(value.tolist):  # a numpy array or scalar
        return _finite(value.tolist())
    return value


# ------------------------------------------------------------------------- "repeat this run"

# Keys of a run's profile.yaml that hold file paths, stored absolute so that the folder repeats
# from any working directory.
PATH_KEYS = (("system", "backend", "replay", "run"),)


def absolute_paths(resolved: dict, base: Path | None = None) -> dict:
    base = Path.cwd() if base is None else base
    for keys in PATH_KEYS:
        node: object = resolved
        for key in keys[:-1]:
            node = node.get(key) if isinstance(node, dict) else None
            if node is None:
                break
        if isinstance(node, dict) and isinstance(node.get(keys[-1]), str):
            value = Path(node[keys[-1]]).expanduser()
            node[keys[-1]] = str(value if value.is_absolute() else (base / value).resolve())
    return resolved


def profile_file(ref: str | Path) -> Path:
    path = Path(ref)
    return path / PROFILE if path.is_dir() else path


def run_settings(ref: str) -> dict[str, Any] | None:
    """The ``run`` block when ``ref`` is a run folder (or its profile.yaml), else None: the run's
    controller, gain set, gains and duration, the defaults of a repeat."""
    from pneumo_cli.profiles import loader

    path = Path(ref)
    if not (path.is_dir() or path.is_file()):
        return None
    if path.is_dir() and not (path / PROFILE).is_file():
        return None
    data, _ = loader.read_yaml(str(profile_file(path)), loader.SYSTEMS)
    return data["run"] if loader.is_run_file(data) else None


# ------------------------------------------------------------------------------ reading back


@dataclass
class Run:
    """A run folder read back: its resolved profile, its metrics and where its tick log is."""

    folder: Path
    profile: dict
    metrics: dict | None
    log_path: Path

    @property
    def settings(self) -> dict:
        return self.profile.get("run", {})

    def log(self) -> dict:
        """The whole tick log as numpy columns (strict: a malformed row is an error)."""
        from pneumo_cli.recorder import read_csv

        return read_csv(self.log_path)

    def chunks(self, rows: int = 20000):
        from pneumo_cli.recorder import iter_csv

        return iter_csv(self.log_path, rows)


def load_metrics(path: Path) -> dict | None:
    """``metrics.json`` as a mapping, None when absent; one line when it is not a JSON object."""
    if not path.exists():
        return None
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RunFolderError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RunFolderError(f"{path}: not valid JSON: line {exc.lineno}, column {exc.colno}: {exc.msg}") from None
    except (ValueError, RecursionError) as exc:
        message = getattr(exc, "msg", None) or "nested too deeply"
        raise RunFolderError(f"{path}: not valid JSON: {message}") from None
    if not isinstance(data, dict):
        raise RunFolderError(f"{path}: expected a JSON object of metrics, got {type(data).__name__}")
    return data


def log_path(ref: Path) -> Path:
    """The tick log of a run folder (or a log CSV given directly); one line when there is none."""
    path = Path(ref)
    if path.is_dir():
        log = path / LOG
        if not log.exists():
            raise RunFolderError(f"{path}: no tick log ({LOG}) in this folder")
        path = log
    elif not path.exists():
        raise RunFolderError(f"{path}: no tick log: no such run folder or log file")
    if not _is_regular(path):
        raise RunFolderError(f"{path}: not a regular file")
    return path


def load_run(ref: Path | str, need_log: bool = True) -> Run:
    """A run folder read back, with one-line errors: no such folder, no or malformed profile.yaml,
    a profile.yaml that is not a run's, a corrupt metrics.json, no log.csv."""
    from pneumo_cli.errors import ProfileError
    from pneumo_cli.profiles import loader

    folder = Path(ref)
    if not folder.exists():
        raise RunFolderError(f"{folder}: no such run folder")
    if not folder.is_dir():
        raise RunFolderError(f"{folder}: not a folder; expected a run folder written by pneumo")
    profile_path = folder / PROFILE
    if not profile_path.is_file():
        raise RunFolderError(f"{folder}: not a run folder (no {PROFILE})")
    try:
        data, _ = loader.read_yaml(str(profile_path), loader.SYSTEMS)
    except ProfileError as err:
        raise RunFolderError(str(err)) from None
    if not loader.is_run_file(data):
        raise RunFolderError(f"{profile_path}: not a run's profile (expected 'system' and 'run' blocks)")
    metrics = load_metrics(folder / METRICS)
    log = folder / LOG
    if need_log:
        log = log_path(folder)
    return Run(folder, data, metrics, log)


def check_disk_space(folder: Path, needed_bytes: float, option: str = "--duration") -> None:
    """Refuse a run whose files (tick log, .mat, the scratch space to build it) would not fit on the
    disk that holds ``folder``."""
    import shutil

    probe = folder if folder.exists() else _existing_parent(folder)
    try:
        free = shutil.disk_usage(probe).free
    except OSError:
        return
    if needed_bytes > free:
        raise RunFolderError(
            f"{option}: the run's files would need about {_size(needed_bytes)}, more than the {_size(free)} free on "
            f"the disk of {probe}"
        )


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if n < 1000 or unit == "PB":
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} PB"


def is_enospc(exc: BaseException) -> bool:
    return isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT)
