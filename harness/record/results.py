"""The results layout: one directory per run, named by its grid coordinates.

    <out>/<task>/<algo>[@<variant>]/seed<N>/
        config.json       resolved settings, versions, code revision, result hash
        status.json       state (running | finished | failed | interrupted), steps, last return
        checkpoint.pt     everything needed to continue (a finished run keeps it to grow from; --drop-checkpoint)
        eval.csv          one tidy row per evaluation
        diagnostics.csv   one row per algorithm iteration (losses, KL, model error, ...)
        run.log           the worker's output

status.json and config.json are written atomically (temp file + rename); CSV rows are appended
and flushed as they come. A finished run's status records a checksum of its eval.csv, so a file
damaged later is flagged rather than read as data.

A results directory may be shared with other users: every file is opened without following a
symbolic link at its name, and temp files get unpredictable names created exclusively, so a link
planted in a run directory never makes a run write to the file it points to.
"""

from __future__ import annotations

import contextlib
import csv
import enum
import errno
import hashlib
import json
import os
import stat
import tempfile
import time
from pathlib import Path
from typing import Any, Iterable

STATUS = "status.json"
# Where runs and the readers' outputs land unless an option says otherwise.
DEFAULT_OUT = "results"
CONFIG = "config.json"
EVAL_CSV = "eval.csv"
DIAGNOSTICS_CSV = "diagnostics.csv"
LOG = "run.log"
CHECKPOINT = "checkpoint.pt"
LOCK = ".lock"


def disk_full(e: BaseException | None) -> bool:
    """Whether an error is a full disk."""
    return isinstance(e, OSError) and e.errno == errno.ENOSPC


class State(str, enum.Enum):
    """A run's state, one vocabulary for status.json, `harness status`, the readers and the plan.
    The first five are written in status.json; the others are what a reader sees."""

    RUNNING = "running"
    FINISHED = "finished"
    FAILED = "failed"
    INTERRUPTED = "interrupted"  # Ctrl-C or SIGTERM: resumes from its checkpoint
    STALLED = "stalled"  # no progress for --stall-timeout: its worker was stopped
    STOPPED = "stopped"  # status.json says running, but no process holds its lock (killed mid-way)
    DAMAGED = "damaged"  # finished, but eval.csv is not what its checksum says
    UNKNOWN = "unknown"  # no usable status.json
    BUSY = "busy"  # running in another process (a second command on the same grid): left to it

    __str__ = str.__str__
    __format__ = str.__format__


EVAL_COLUMNS = [
    "algo",
    "task",
    "seed",
    "variant",
    "steps",
    "wall_time",
    "return_mean",
    "return_std",
    "det_return_mean",
    "det_return_std",
    "episodes",
]


class NoResults(ValueError):
    """A directory without results, or a request the results cannot answer (CLI: exit 2)."""


class UnsafeFile(OSError):
    """A run file that is a symbolic link or not a regular file: refused, never followed."""


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# mkstemp creates files readable by their owner only; results are meant to be shared as the
# user's umask allows, like files that open() creates.
_FILE_MODE = 0o666 & ~_read_umask()


def open_nofollow(path: Path, mode: str = "a", **kwargs: Any):
    """open() for writing a run file: refuses a symbolic link at `path` (ELOOP) instead of writing
    to its target, anything but a regular file (a FIFO planted as run.log would block the run),
    and a file with other hard links (appending to it would write into a file elsewhere)."""
    return open_regular(path, mode, single_link=True, **kwargs)


def open_regular(path: Path, mode: str = "r", single_link: bool = False, **kwargs: Any):
    """open() for a run file that may hold anything a user planted: only a regular file, never
    through a symbolic link at its name (ELOOP), and never blocking on a FIFO or device planted
    there (opened O_NONBLOCK, then fstat). FileNotFoundError when there is none, UnsafeFile for
    anything else, so every reader of run files says why instead of hanging."""

    def opener(p: str, flags: int) -> int:
        try:
            fd = os.open(p, flags | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC, 0o666)
        except OSError as e:
            if e.errno == errno.ELOOP:
                raise UnsafeFile(errno.ELOOP, "is a symbolic link; refusing to follow it", p) from None
            if e.errno in (errno.ENXIO, errno.EWOULDBLOCK):  # a FIFO opened for writing, a socket
                raise UnsafeFile(errno.EPERM, "is not a regular file; refusing to open it", p) from None
            raise
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            os.close(fd)
            raise UnsafeFile(errno.EPERM, "is not a regular file (a FIFO, device or directory); refusing to open it", p)
        if single_link and info.st_nlink > 1:
            os.close(fd)
            raise UnsafeFile(
                errno.EMLINK, "has other hard links (writing it would change a file elsewhere); refusing to write it", p
            )
        os.set_blocking(fd, True)
        return fd

    return open(path, mode, opener=opener, **kwargs)


def shown(path: Path | str) -> str:
    """A path as text that can be printed and written as UTF-8: bytes that are not UTF-8 (a
    directory named on another system) as backslash escapes, `bad\\xff`, instead of the lone
    surrogates Python keeps them as, which no UTF-8 file or terminal takes."""
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def read_bytes(path: Path) -> bytes:
    """A run file's bytes, through `open_regular`."""
    with open_regular(path, "rb") as f:
        return f.read()


def unsafe_run_path(out: Path, run_name: str) -> str | None:
    """Why a run directory must not be written, or None: a directory on the way from `out` to it
    (task, algorithm, seed) that is a symbolic link or not a directory, or an entry in it that is a
    symbolic link. Any of these would make the run read or write outside the results directory."""
    path = Path(out)
    for part in Path(run_name).parts:
        path = path / part
        try:
            info = os.lstat(path)
        except FileNotFoundError:
            return None  # made by the run itself
        if stat.S_ISLNK(info.st_mode):
            return f"{path} is a symbolic link"
        if not stat.S_ISDIR(info.st_mode):
            return f"{path} is not a directory"
    try:
        with os.scandir(path) as entries:
            for entry in entries:
                if entry.is_symlink():
                    return f"{entry.path} is a symbolic link"
    except OSError as e:
        return f"{path} cannot be listed ({e.strerror})"
    return None


@contextlib.contextmanager
def atomic_file(path: Path, mode: str = "w", fsync: bool = False, **kwargs: Any):
    """A temp file beside `path`, renamed over it when the block succeeds and removed when it fails
    (a full disk leaves no partial temp file behind). mkstemp gives it a random name, created with
    O_EXCL, so a file or link planted at a guessable name is never opened."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, _FILE_MODE)
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    with atomic_file(path, "w", fsync=True) as f:
        json.dump(data, f, indent=2, sort_keys=True, default=str)


def set_aside(path: Path, tag: str = "bad") -> Path:
    """Keep a damaged or replaced file or directory under a new name (`<name>.<tag>-<time>`): never
    delete what a user may still want. rename() does not follow a link at `path`."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    target = path.with_name(f"{path.name}.{tag}-{stamp}")
    n = 1
    while os.path.lexists(target):
        n += 1
        target = path.with_name(f"{path.name}.{tag}-{stamp}-{n}")
    os.rename(path, target)
    return target


def read_json(path: Path) -> dict[str, Any] | None:
    try:
        with open_regular(path) as f:
            return json.load(f)
    except (OSError, ValueError):  # none, unreadable, not a regular file, not JSON
        return None


# What each known status field must hold; a status.json that breaks this (damaged, edited by
# hand) is reported as unknown instead of crashing every command that reads the grid.
_NUMBER = (int, float)
_OPTIONAL_STR = (str, type(None))
STATUS_TYPES: dict[str, tuple[type, ...]] = {
    "state": (str,),
    "steps": (int,),
    "pid": (int, type(None)),
    "eval_rows": (int,),
    "last_return": _NUMBER + (type(None),),
    "last_det_return": _NUMBER + (type(None),),
    "wall_time": _NUMBER + (type(None),),
    "started": _NUMBER,
    "updated": _NUMBER,
    "samples_per_second": _NUMBER + (type(None),),
    "hash": (str,),
    "host": _OPTIONAL_STR,
    "error": _OPTIONAL_STR,
    "traceback": _OPTIONAL_STR,
    "eval_sha256": (str,),
    "checkpoint_steps": (int,),
    "notes": (list,),
}


def load_status(run_dir: Path) -> tuple[dict[str, Any] | None, str | None]:
    """(status, None), (None, None) when there is none, or (None, why it is unusable)."""
    path = run_dir / STATUS
    try:
        with open_regular(path, "rb") as f:
            data = json.loads(f.read().decode("utf-8"))
    except FileNotFoundError:
        return None, None
    except UnicodeDecodeError:
        return None, "not UTF-8 text"
    except ValueError as e:
        return None, f"not valid JSON ({str(e).splitlines()[0][:80]})"
    except OSError as e:
        return None, f"unreadable ({e.strerror})"
    if not isinstance(data, dict):
        return None, f"a JSON {type(data).__name__}, not an object"
    for key, types_ in STATUS_TYPES.items():
        value = data.get(key)
        if key in data and (not isinstance(value, types_) or isinstance(value, bool)):
            return None, f"field {key!r} holds {value!r:.40}, not a {'/'.join(t.__name__ for t in types_)}"
    return data, None


def read_status(run_dir: Path) -> dict[str, Any] | None:
    """The run's status, or None when it has none or it is unusable (see `load_status`)."""
    return load_status(run_dir)[0]


def told_status(run_dir: Path) -> dict[str, Any]:
    """The run's status as every reader tells it: status.json's fields, its state one of `State`:
    unknown (no usable status.json, with why), damaged (finished, but eval.csv is not what its
    checksum says), stopped (says running, but no process holds its lock), else as recorded."""
    st, problem = load_status(run_dir)
    st = st or {}
    if problem:  # one damaged file must not hide the rest of the grid
        return {"state": State.UNKNOWN, "error": f"status.json unusable: {problem}"}
    damage = finished_damage(run_dir, st)
    if damage:
        return {**st, "state": State.DAMAGED, "error": damage}
    if st.get("state") == State.RUNNING and not is_locked(run_dir):
        return {**st, "state": State.STOPPED}
    return {"state": State.UNKNOWN, **st}


def write_status(run_dir: Path, state: str, **fields: Any) -> None:
    old = read_status(run_dir) or {}
    data = {**old, **fields, "state": state, "updated": time.time()}
    try:
        write_json_atomic(run_dir / STATUS, data)
    except OSError as e:
        if e.errno != errno.ENOSPC or state == "running":
            raise
        # The disk is full, so no temp file fits: overwrite the existing status in place, short
        # (no traceback), so that a failed run does not keep saying "running". The old file's
        # block is reused; a torn write at worst makes it unknown, which readers handle.
        small = {k: (v[:300] if isinstance(v, str) else v) for k, v in data.items() if k != "traceback"}
        with open_nofollow(run_dir / STATUS, "r+") as f:
            f.write(json.dumps(small, sort_keys=True, default=str))
            f.truncate()


def file_digest(path: Path) -> tuple[int, str]:
    """(data rows, sha256) of a CSV file as it is on disk."""
    data = read_bytes(path)
    return max(data.count(b"\n") - 1, 0), hashlib.sha256(data).hexdigest()


def eval_problem(run_dir: Path, status: dict[str, Any] | None) -> str | None:
    """Why a finished run's eval.csv cannot be trusted (it changed since the run finished, or its
    status records no checksum to check it by), or None."""
    if not status or status.get("state") != "finished":
        return None
    if "eval_sha256" not in status:
        return (
            f"its {STATUS} records no checksum of {EVAL_CSV} (a format older than today's; "
            "scripts/migrate_results.py --statuses adds it)"
        )
    try:
        rows, digest = file_digest(run_dir / EVAL_CSV)
    except OSError as e:
        return f"{EVAL_CSV} is unreadable ({e.strerror})"
    if digest != status["eval_sha256"]:
        return (
            f"{EVAL_CSV} changed since the run finished (checksum differs; {status.get('eval_rows', '?')} rows then, {rows} now)"
        )
    return None


# What fixes a damaged finished run, said the same way by `status`, `run` and the readers.
DAMAGED_FIX = "left as it is: compare, plot and collect leave it out; delete the run directory to run it again"
NO_HASH_FIX = "nothing says which settings made it: `harness run` with the same grid and --force sets it aside and runs it again"


def finished_damage(run_dir: Path, status: dict[str, Any] | None) -> str | None:
    """Why a finished run is damaged, with the one command that fixes it, or None: a status that
    records no result hash, or an eval.csv its checksum does not vouch for."""
    if not status or status.get("state") != State.FINISHED:
        return None
    if not status.get("hash"):
        return f"finished, but its {STATUS} records no result hash; {NO_HASH_FIX}"
    problem = eval_problem(run_dir, status)
    return f"{problem}; {DAMAGED_FIX}" if problem else None


class CsvAppender:
    """Append dict rows to a CSV, flushing each; a row with new keys rewrites the header."""

    def __init__(self, path: Path, columns: list[str] | None = None) -> None:
        self.path = path
        self.columns = list(columns) if columns else []
        self.rows_written = 0

    def keep_first(self, n_rows: int) -> None:
        """Resuming from a checkpoint: drop rows written after it."""
        rows = read_csv(self.path)[:n_rows] if self.path.exists() else []
        if rows and not self.columns:
            self.columns = list(rows[0])
        if self.columns:
            self._rewrite(rows)
        self.rows_written = len(rows)

    def snapshot(self) -> dict[str, Any]:
        """What a checkpoint keeps of this file: its rows, checksum and text (a few kB per evaluation
        row), so a resume can check the file against it and restore it if it was damaged."""
        data = read_bytes(self.path) if self.path.exists() else b""
        return {"rows": self.rows_written, "sha256": hashlib.sha256(data).hexdigest(), "text": data.decode()}

    def restore(self, snap: dict[str, Any]) -> str | None:
        """Resuming: make the file exactly what it was at the checkpoint. Rows appended after it are
        dropped (they are redone); a file that no longer starts with what the checkpoint wrote is
        set aside and rewritten from the checkpoint. Returns a message when it was damaged."""
        text = snap["text"].encode()
        if hashlib.sha256(text).hexdigest() != snap["sha256"]:
            raise ValueError(f"the checkpoint's copy of {self.path.name} does not match its own checksum")
        current = read_bytes(self.path) if self.path.exists() else None
        message = None
        if (current is None and text) or (current is not None and not current.startswith(text)):
            aside = set_aside(self.path) if current is not None else None
            rows_now = max(current.count(b"\n") - 1, 0) if current is not None else 0
            have = "missing" if current is None else f"{rows_now} rows, not the checkpoint's first {snap['rows']}"
            message = (
                f"{self.path.name} did not match its checkpoint ({have}); restored its {snap['rows']} rows from "
                "the checkpoint" + (f", the damaged file is kept as {aside.name}" if aside else "")
            )
        if current != text:
            with atomic_file(self.path, "wb") as f:
                f.write(text)
        header = snap["text"].split("\n", 1)[0]
        self.columns = next(csv.reader([header])) if header else list(self.columns)
        self.rows_written = snap["rows"]
        return message

    def _rewrite(self, rows: list[dict[str, Any]]) -> None:
        with atomic_file(self.path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)

    def append(self, rows: Iterable[dict[str, Any]]) -> None:
        rows = list(rows)
        if not rows:
            return
        new = [k for r in rows for k in r if k not in self.columns]
        if new or not self.path.exists():
            old = read_csv(self.path) if self.path.exists() else []
            self.columns += list(dict.fromkeys(new))
            self._rewrite(old)
        size = self.path.stat().st_size
        try:
            with open_nofollow(self.path, "a", newline="") as f:
                w = csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore")
                w.writerows(rows)
                f.flush()
        except OSError:
            # A full disk can leave half a row: cut it off (truncating needs no space).
            with contextlib.suppress(OSError), open_nofollow(self.path, "r+") as f:
                f.truncate(size)
            raise
        self.rows_written += len(rows)


class RunLock:
    """An exclusive lock on a run directory (flock): two `harness run` processes never run one run
    at once, and a process that dies releases it (the kernel drops the lock with the process)."""

    def __init__(self, run_dir: Path) -> None:
        self.path = run_dir / LOCK
        self.file = None

    def acquire(self) -> bool:
        """Raises UnsafeFile when .lock is a link or not a plain file of its own (never followed)."""
        import fcntl

        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)
        except OSError as e:
            if e.errno == errno.ELOOP:
                raise UnsafeFile(errno.ELOOP, "is a symbolic link; refusing to follow it (remove it)", str(self.path)) from None
            raise
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:  # a hard link to someone's file
            os.close(fd)
            raise UnsafeFile(errno.EPERM, "is not a plain file of its own; refusing to write to it (remove it)", str(self.path))
        self.file = os.fdopen(fd, "r+")
        try:
            fcntl.flock(self.file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.file.close()
            self.file = None
            return False
        # The pid is for people reading the directory; the flock is the lock. Written unbuffered, so
        # that a full disk cannot fail the release (a close that flushes).
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        return True

    def touch(self) -> None:
        """Mark progress: the lock's mtime is the run's heartbeat (see `last_progress`)."""
        if self.file is not None:
            with contextlib.suppress(OSError):
                os.utime(self.file.fileno())

    def release(self) -> None:
        if self.file is not None:
            with contextlib.suppress(OSError):
                self.file.close()  # closing drops the flock
            self.file = None


def last_progress(run_dir: Path, status: dict[str, Any] | None) -> float:
    """When the run last moved: its status's last update, or the heartbeat its worker gives while
    the algorithm takes samples or logs diagnostics (the lock's mtime), whichever is later."""
    times = [float((status or {}).get("updated") or 0.0), float((status or {}).get("started") or 0.0)]
    with contextlib.suppress(OSError):
        times.append(os.lstat(run_dir / LOCK).st_mtime)
    return max(times)


def is_locked(run_dir: Path) -> bool:
    """Whether a live process holds the run's lock (without taking it or writing anything)."""
    import fcntl

    try:
        fd = os.open(run_dir / LOCK, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:  # none, or a planted link: no run of ours holds it
        return False
    with os.fdopen(fd) as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
        return False


def read_csv(path: Path) -> list[dict[str, str]]:
    with open_regular(path, newline="") as f:
        return list(csv.DictReader(f))


def find_runs(out: Path) -> list[Path]:
    """Every run directory (one holding a config.json) below `out`, sorted."""
    return sorted(p.parent for p in Path(out).glob(f"**/{CONFIG}"))


def kept_checkpoints(run_dirs: Iterable[Path]) -> list[tuple[Path, int]]:
    """(run directory, bytes) of each finished run among `run_dirs` that keeps its whole final
    checkpoint (what a larger budget grows it from). Unfinished runs' checkpoints are not among
    them: those are what they resume from."""
    kept = []
    for run_dir in run_dirs:
        path = Path(run_dir) / CHECKPOINT
        status = read_status(Path(run_dir))
        if status and status.get("state") == State.FINISHED and path.is_file() and not path.is_symlink():
            kept.append((Path(run_dir), path.stat().st_size))
    return kept


def size_text(n: int) -> str:
    """Bytes as a person reads them: 812 kB, 4.3 MB, 21.0 GB."""
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}" if unit != "kB" else f"{n / scale:.0f} kB"
    return f"{n} B"
