"""Output folders written safely: validation up front, staging, an atomic swap, a lock.

Every command writes its outputs the same way: check the location before any work
(``check_output_dir``/``check_output_file``), build the result in a staging folder beside the
target (``new_staging``), swap it in at the end (``swap_in``). A failed or killed run leaves the
previous output as it was; its staging folder is removed by the next run (``clean_stale``).
``output_lock`` keeps two runs from writing one folder at the same time. OSError while writing
becomes one ``OutputError`` line naming the path and the cause (``writing``).

The swap is ``renameat2(RENAME_EXCHANGE)`` (Linux ≥ 3.15), not a symlink flip: it exchanges the
two folders in one step, so ``--out`` is at every moment either the old or the new report, and it
stays a plain folder (a symlink flip would turn ``--out`` into a link to a hidden versioned
folder, which ``cp -r``, ``rsync`` and archive tools treat differently, and would break the marker
rule for folders written before). Where the call is missing (macOS, old kernels, some file
systems) two renames are used; a kill between them leaves the old report under
``.<name>.old-<pid>-…``, and ``clean_stale`` puts it back.
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from fahex_analysis.errors import ConfigError, OutputError

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
_STAGING_RE = re.compile(r"^\.(?P<name>.+)\.(?P<kind>tmp|old)-(?P<pid>\d+)-[^/]*$")

_CAUSES = {
    errno.ENOSPC: "disk full",
    errno.EDQUOT: "disk quota exceeded",
    errno.EFBIG: "file size limit reached (ulimit -f)",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.ENOTDIR: "a path component is a file, not a folder",
    errno.EISDIR: "is a folder, not a file",
    errno.EEXIST: "already exists",
}


def describe_os_error(exc: OSError) -> str:
    """The cause of an OSError in a few words (``disk full``, ``read-only file system`` …)."""
    strerror = exc.strerror or str(exc) or type(exc).__name__
    cause = _CAUSES.get(exc.errno or 0)
    return f"{cause}: {strerror}" if cause and cause.lower() != strerror.lower() else strerror


def output_error(path: Path | str, exc: OSError, what: str = "cannot write") -> OutputError:
    """An OutputError naming the file the OS complained about (else ``path``) and the cause."""
    where = exc.filename if isinstance(exc.filename, str | os.PathLike) else path
    return OutputError(Path(where), f"{what} ({describe_os_error(exc)})")


@contextmanager
def writing(path: Path | str, what: str = "cannot write") -> Iterator[None]:
    """Turn an OSError raised inside into one OutputError line (``path: what (cause)``)."""
    try:
        yield
    except OutputError:
        raise
    except OSError as exc:
        raise output_error(path, exc, what) from exc


# --- validation before any work -----------------------------------------------------------------


def _existing_ancestor(path: Path) -> Path:
    for parent in (path, *path.parents):
        if os.path.lexists(parent):
            return parent
    return Path(path.anchor or ".")


def probe_writable(folder: Path) -> None:
    """Create and remove a file in ``folder``; OutputError when that fails.

    A real attempt rather than ``os.access``: root passes ``os.access`` on a read-only mode, and
    network file systems can refuse what the mode bits allow.
    """
    try:
        fd, name = tempfile.mkstemp(prefix=".fahex-probe-", dir=folder)
    except OSError as exc:
        raise output_error(folder, exc, "cannot write into this folder") from exc
    os.close(fd)
    os.unlink(name)


def _check_parent(path: Path) -> None:
    base = _existing_ancestor(path.parent)
    if not base.is_dir():
        raise ConfigError(f"{base}: is not a folder, so {path} cannot be created there")
    probe_writable(base)


def check_output_dir(target: Path, *, marker: str | None = None, tool: str = "fahex") -> None:
    """Refuse an output folder that cannot be written, before any work is done.

    ``marker``: the file that proves a folder was written by ``tool``; an existing non-empty
    folder without it is refused (it is the user's, not ours to replace).
    """
    target = Path(target)
    # A wrong choice of folder is a ConfigError (as before); what the OS refuses, OutputError.
    if os.path.lexists(target) and not target.is_dir():
        raise ConfigError(f"{target}: exists and is not a folder; choose another output folder")
    if target.is_dir():
        if marker is not None and not (target / marker).exists():
            try:
                non_empty = any(target.iterdir())
            except OSError as exc:
                raise output_error(target, exc, "cannot list this folder") from exc
            if non_empty:
                raise ConfigError(
                    f"{target}: folder exists, is not empty and was not written by {tool} "
                    f"(no {marker} marker); choose another output folder or remove it"
                )
        if marker is None:
            probe_writable(target)  # outputs are staged and written inside it
            return
    _check_parent(target)  # the staging folder goes beside the target


def check_output_file(path: Path, what: str = "output file") -> None:
    """Refuse an output file path that is a folder or whose folder cannot be written."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder; the {what} must be a file path")
    if os.path.lexists(path) and not path.is_file():
        raise ConfigError(f"{path}: exists and is not a regular file; choose another {what}")
    _check_parent(path)


# --- staging and the swap -----------------------------------------------------------------------


def new_staging(target: Path) -> Path:
    """A fresh folder beside ``target`` (same file system, so the swap is a rename), mode 0755.

    Its name carries the process id so that ``clean_stale`` can tell a dead run's leftovers
    from a live run's work.
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-{os.getpid()}-", dir=target.parent))
    staging.chmod(0o755)  # mkdtemp creates 0700; outputs are for sharing
    return staging


def _exchange(a: Path, b: Path) -> bool:
    """Exchange two paths atomically with renameat2; False when the system cannot."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p)
    renameat2.restype = ctypes.c_int
    rc = renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False  # no kernel or file-system support: use the two renames
    raise OSError(err, os.strerror(err), str(b))


def swap_in(staging: Path, target: Path) -> None:
    """Put the finished folder ``staging`` at ``target``, replacing an older one atomically."""
    if not os.path.lexists(target):
        os.replace(staging, target)
        return
    if _exchange(staging, target):
        shutil.rmtree(staging, ignore_errors=True)  # now holds the previous output
        return
    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-{os.getpid()}-", dir=target.parent))
    old.rmdir()
    os.replace(target, old)
    try:
        os.replace(staging, target)
    except BaseException:
        os.replace(old, target)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    return True


def clean_stale(target: Path) -> list[Path]:
    """Remove staging folders of dead runs beside ``target``; restore a target lost mid-swap.

    Returns what was removed or restored. Folders of live processes are left alone.
    """
    parent = target.parent
    done: list[Path] = []
    try:
        entries = list(parent.iterdir())
    except OSError:
        return done
    for entry in sorted(entries):
        m = _STAGING_RE.match(entry.name)
        if m is None or m["name"] != target.name or _alive(int(m["pid"])):
            continue
        if not entry.is_dir() or entry.is_symlink():
            continue
        if m["kind"] == "old" and not os.path.lexists(target):
            os.replace(entry, target)  # killed between the two renames of the fallback swap
        else:
            shutil.rmtree(entry, ignore_errors=True)
        done.append(entry)
    return done


@contextmanager
def output_lock(target: Path, tool: str = "fahex") -> Iterator[Path]:
    """Hold an exclusive lock on ``target`` (a ``.<name>.lock`` file beside it) while inside.

    A second run on the same target gets an OutputError at once instead of both writing it.
    The lock file is left in place: deleting it would let a third run lock a different file.
    """
    target = Path(target).absolute()
    lock = target.parent / f".{target.name}.lock"
    with writing(lock, "cannot create the lock file"):
        target.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise OutputError(
                target,
                f"another {tool} run is writing this folder (lock {lock.name} held); "
                "wait for it to finish or choose another output folder",
            ) from None
        yield lock
    finally:
        os.close(fd)


__all__ = [
    "check_output_dir",
    "check_output_file",
    "clean_stale",
    "describe_os_error",
    "new_staging",
    "output_error",
    "output_lock",
    "probe_writable",
    "swap_in",
    "writing",
]
