"""Crash-safe output folders: a manifest of what the tool wrote, a lock, one atomic swap.

Shared by ``servo-design run`` (workflow) and ``servo-design sweep``. The
guarantees (docs/hardening.md, section 6):

* **Nothing foreign is removed.** Every folder the tool writes carries a
  manifest (:data:`MANIFEST`) of its entries with their sizes and SHA-256. An
  existing ``out`` is replaced only when every entry in it is in its manifest,
  unchanged; otherwise :class:`OutputFolderError` names the foreign entries
  (exit 2), before any work starts.
* **Old or new, never neither.** The new folder is written aside
  (``.<name>.tmp-<pid>-<hex>``) and swapped in with one ``renameat2(2)``
  ``RENAME_EXCHANGE`` (Linux 3.15+, on ext4, XFS, Btrfs, tmpfs and most local
  file systems), so at every instant ``out`` is the complete previous folder or
  the complete new one. A first run is one ``rename(2)``. Where the exchange is
  not supported the swap falls back to two renames; a kill between them leaves
  ``out`` missing and the previous folder at ``.<name>.old-<pid>-<hex>``, which
  the next run puts back before it does anything else.
* **One writer.** ``.<name>.lock`` beside ``out`` is held with ``flock(2)``
  for the whole run; a second run exits 2 naming the holder's pid. Temporary
  and old folders left by a killed run are removed by the next run that holds
  the lock.
"""
from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import hashlib
import json
import os
import re
import secrets
import shutil
import stat
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Sequence


MANIFEST = ".servo-design-manifest.json"
MANIFEST_VERSION = 1
_MAX_LISTED = 5                     # foreign entries named in one error line
#: Fault injection for the crash-safety tests (tests/test_reliability_outputs.py), never set in
#: normal use: ``"KILL@1.5"`` sends this process SIGKILL 1.5 s after the write phase starts,
#: ``"TERM@after-swap"`` sends SIGTERM at that step of :func:`atomic_folder` (see :data:`FAULT_STAGES`).
FAULT_HOOK = "SERVO_DESIGN_TEST_SIGNAL"
FAULT_STAGES = ("before-manifest", "before-swap", "after-swap", "after-aside")


class OutputFolderError(ValueError):
    """An output folder the tool must not write or replace (one line; exit 2 in the CLI)."""


# =============================================================================
# Manifest
# =============================================================================
def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _walk(folder: Path) -> Iterator[tuple[str, Path]]:
    """(relative posix name, path) of every entry under ``folder``, symlinks not followed."""
    for root, dirs, files in os.walk(folder, followlinks=False):
        base = Path(root)
        for d in sorted(dirs):
            p = base / d
            rel = p.relative_to(folder).as_posix()
            yield (rel if p.is_symlink() else rel + "/"), p
        for f in sorted(files):
            p = base / f
            yield p.relative_to(folder).as_posix(), p


def write_manifest(folder: str | os.PathLike, kind: str) -> Path:
    """Record every entry of ``folder`` (sizes, SHA-256) in its manifest; returns the manifest path."""
    from .. import __version__
    folder = Path(folder)
    entries: dict[str, dict] = {}
    for rel, p in _walk(folder):
        if rel == MANIFEST:
            continue
        if rel.endswith("/"):
            entries[rel] = {"type": "dir"}
        else:
            entries[rel] = {"type": "file", "size": p.stat().st_size, "sha256": _digest(p)}
    doc = {"manifest_version": MANIFEST_VERSION, "tool": "servo-design", "version": __version__, "kind": kind,
           "entries": entries}
    path = folder / MANIFEST
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1)
        fh.flush()
        os.fsync(fh.fileno())
    return path


def read_manifest(folder: str | os.PathLike) -> dict | None:
    """The manifest of ``folder``, or None when it has none (or one that is not a manifest)."""
    try:
        doc = json.loads((Path(folder) / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not (isinstance(doc, dict) and doc.get("tool") == "servo-design" and isinstance(doc.get("entries"), dict)):
        return None
    return doc


def foreign_entries(folder: str | os.PathLike) -> list[str]:
    """Entries of ``folder`` that its manifest does not hold unchanged (all of them without a manifest)."""
    folder = Path(folder)
    doc = read_manifest(folder)
    known = doc["entries"] if doc else {}
    out = []
    for rel, p in _walk(folder):
        if rel == MANIFEST and doc is not None:
            continue
        e = known.get(rel)
        if e is None:
            out.append(rel)
        elif e.get("type") == "file" and (p.is_symlink() or not p.is_file() or p.stat().st_size != e.get("size")
                                          or _digest(p) != e.get("sha256")):
            out.append(f"{rel} (changed)")
    return out


# =============================================================================
# Checks before the run
# =============================================================================
def _resolve(out: Path, option: str) -> Path:
    try:
        return out.resolve()
    except (RuntimeError, OSError) as e:    # a symlink loop: RuntimeError up to 3.12, OSError after
        raise OutputFolderError(f"{option}: {out} cannot be resolved ({e}), expected a folder path") from None


def _check_ancestors(out: Path, shown: Path, option: str) -> None:
    for a in out.parents:
        if a.exists() or a.is_symlink():
            if not a.is_dir():
                raise OutputFolderError(f"{option}: {shown}: {a} is a file, expected a folder to write into")
            return


def _listing(names: Sequence[str]) -> str:
    more = len(names) - _MAX_LISTED
    return ", ".join(names[:_MAX_LISTED]) + (f" and {more} more" if more > 0 else "")


def check_target(out_dir: str | os.PathLike, *, option: str = "--out", protect: Sequence[str | os.PathLike] = ()
                 ) -> Path:
    """Refuse an output folder whose replacement would lose anything the tool did not write.

    Parameters
    ----------
    out_dir : path
        The output folder (replaced as a whole by the run).
    option : str
        How the folder is named in messages (``"--out"``, ``"output folder (default)"``).
    protect : sequence of paths
        Files that must not lie inside it (the config).

    Returns
    -------
    Path
        The resolved folder.

    Raises
    ------
    OutputFolderError
        A file, a folder above the working folder or a protected file, a folder
        holding entries not in its manifest (or changed since), or a read-only one.
    """
    shown = Path(out_dir)
    out = _resolve(shown, option)
    _check_ancestors(out, shown, option)
    if out.exists() and not out.is_dir():
        raise OutputFolderError(f"{option}: {shown} is a file, expected a folder (it is replaced by the run)")
    cwd = Path.cwd().resolve()
    for f in protect:
        f = Path(f).resolve()
        if out in f.parents:
            raise OutputFolderError(f"{option}: {shown} holds the config file, expected a separate output folder "
                                    "(it is replaced by the run)")
    if out == cwd or out in cwd.parents:
        raise OutputFolderError(f"{option}: {shown} holds the current folder, expected a separate output folder "
                                "(it is replaced by the run)")
    if not out.is_dir():
        return out
    foreign = foreign_entries(out)
    if foreign:
        what = (f"entries servo-design did not write: {_listing(foreign)}" if read_manifest(out) else
                f"{_listing(foreign)} and no servo-design manifest ({MANIFEST})")
        raise OutputFolderError(f"{option}: {shown} holds {what}, expected a new or empty folder or an unchanged "
                                "earlier output of servo-design (it is replaced by the run; move those away or "
                                "choose another folder)")
    locked = [rel for rel, p in [("", out)] + list(_walk(out)) if (rel == "" or rel.endswith("/"))
              and not p.is_symlink() and not p.stat().st_mode & stat.S_IWUSR]
    if locked:
        raise OutputFolderError(f"{option}: {shown} is read-only ({_listing([r or '.' for r in locked])}), expected "
                                "a writable folder (make it writable to replace it, or choose another folder)")
    return out


# =============================================================================
# The lock
# =============================================================================
@dataclass
class _Held:
    fd: int
    path: Path
    count: int = 1
    created: list[Path] = field(default_factory=list)


_HELD: dict[Path, _Held] = {}
_HELD_GUARD = threading.Lock()


def lock_path(out: Path) -> Path:
    """The lock file of output folder ``out`` (beside it: it must survive the swap)."""
    return out.parent / f".{out.name}.lock"


def _make_parents(folder: Path) -> list[Path]:
    created = []
    for a in reversed([folder, *folder.parents]):
        if not a.exists():
            a.mkdir()
            created.append(a)
    return created


def _holder(path: Path) -> str:
    try:
        pid = path.read_text().strip()
    except OSError:
        pid = ""
    return f"pid {pid}" if pid.isdigit() else "another process"


def _acquire(lock: Path, shown: Path, option: str) -> int:
    """flock ``lock`` without waiting; retry when the file was replaced while we opened it."""
    for _ in range(20):
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise OutputFolderError(f"{option}: {shown} is being written by another servo-design run "
                                    f"({_holder(lock)}), expected one run per output folder (wait for it or choose "
                                    "another folder)") from None
        try:
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:                       # the holder before us unlinks the file while it still holds it
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            return fd
        os.close(fd)
    raise OutputFolderError(f"{option}: {shown}: could not take the lock {lock}, expected it to settle")


@contextlib.contextmanager
def output_lock(out_dir: str | os.PathLike, option: str = "output folder") -> Iterator[Path]:
    """Hold the lock of ``out_dir`` (re-entrant within a process); yields the resolved folder.

    Creates the missing parent folders (removed again on exit if still empty),
    then puts back a previous folder a fallback swap left aside and removes the
    temporary and old folders of runs that were killed.
    """
    shown = Path(out_dir)
    out = _resolve(shown, option)
    _check_ancestors(out, shown, option)
    with _HELD_GUARD:
        held = _HELD.get(out)
        if held is not None:
            held.count += 1
    if held is None:
        try:
            created = _make_parents(out.parent)
        except OSError as e:
            raise OutputFolderError(f"{option}: {shown}: cannot create {e.filename} ({e.strerror}), expected a "
                                    "folder that can be written") from None
        lock = lock_path(out)
        try:
            fd = _acquire(lock, shown, option)
        except OSError as e:
            _remove_empty(created)
            raise OutputFolderError(f"{option}: {shown}: cannot write the lock file {lock} ({e.strerror}), "
                                    "expected a folder that can be written") from None
        except BaseException:
            _remove_empty(created)
            raise
        held = _Held(fd, lock, created=created)
        with _HELD_GUARD:
            _HELD[out] = held
        recover_and_clean(out)
    try:
        yield out
    finally:
        with _HELD_GUARD:
            held.count -= 1
            last = held.count == 0
            if last:
                del _HELD[out]
        if last:
            with contextlib.suppress(OSError):
                os.unlink(held.path)   # while still holding it: see _acquire
            os.close(held.fd)
            _remove_empty(held.created)


def _remove_empty(created: list[Path]) -> None:
    for a in reversed(created):
        with contextlib.suppress(OSError):
            a.rmdir()


# =============================================================================
# Left-overs of killed runs
# =============================================================================
def _aside_re(out: Path) -> re.Pattern:
    return re.compile(rf"^\.{re.escape(out.name)}\.(tmp|old)-(\d+)-[0-9a-f]{{8}}$")


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _leftovers(out: Path) -> list[tuple[str, Path]]:
    """(tmp|old, path) of the aside folders of ``out`` whose owning process is gone."""
    pat = _aside_re(out)
    found = []
    with contextlib.suppress(OSError):
        for p in out.parent.iterdir():
            m = pat.match(p.name)
            if m and p.is_dir() and not p.is_symlink() and not _pid_alive(int(m.group(2))):
                found.append((m.group(1), p))
    return sorted(found, key=lambda t: t[1].stat().st_mtime)


def recover_and_clean(out: Path) -> list[str]:
    """Put back a previous folder a fallback swap left aside, then remove dead runs' folders.

    Called with the lock held. Returns one line per action (for a warning).
    """
    done = []
    left = _leftovers(out)
    olds = [p for kind, p in left if kind == "old" and read_manifest(p) is not None]
    if olds and not (out.exists() or out.is_symlink()):
        os.rename(olds[-1], out)
        done.append(f"restored {out} from {olds[-1].name} (a run was killed during its swap)")
        left = _leftovers(out)
    for _, p in left:
        shutil.rmtree(p, ignore_errors=True)
        if p.exists():
            done.append(f"could not remove {p}")
    return done


# =============================================================================
# The swap
# =============================================================================
_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
_SYS_RENAMEAT2 = {"x86_64": 316, "aarch64": 276, "arm64": 276}


def _renameat2_exchange(a: Path, b: Path) -> bool:
    """Atomically exchange ``a`` and ``b``; False where the platform or file system cannot."""
    if not hasattr(os, "uname") or os.uname().sysname != "Linux":
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    args = (ctypes.c_int(_AT_FDCWD), os.fsencode(a), ctypes.c_int(_AT_FDCWD), os.fsencode(b),
            ctypes.c_uint(_RENAME_EXCHANGE))
    fn = getattr(libc, "renameat2", None)
    if fn is not None:
        rc = fn(*args)
    else:
        nr = _SYS_RENAMEAT2.get(os.uname().machine)
        if nr is None:
            return False
        rc = libc.syscall(ctypes.c_long(nr), *args)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.EXDEV):
        return False
    raise OSError(err, os.strerror(err), str(a), None, str(b))


def _aside(out: Path, kind: str) -> Path:
    return out.parent / f".{out.name}.{kind}-{os.getpid()}-{secrets.token_hex(4)}"


def swap_in(tmp: Path, out: Path) -> Path | None:
    """Put the complete folder ``tmp`` at ``out``; returns where the previous folder now is (or None).

    ``rename(2)`` when ``out`` is missing or an empty folder; else
    ``RENAME_EXCHANGE``; else two renames (the window the next run repairs).
    """
    try:
        os.rename(tmp, out)
        return None
    except OSError as e:
        if e.errno not in (errno.ENOTEMPTY, errno.EEXIST):
            raise
    if _renameat2_exchange(tmp, out):
        return tmp
    old = _aside(out, "old")
    os.rename(out, old)
    os.rename(tmp, out)
    return old


#: Output folders this process has swapped in (the CLI tells an interruption before and after apart).
COMMITTED: set[Path] = set()
_critical_depth = 0
_pending: list[int] = []


def defer_signal(signum: int) -> bool:
    """For a signal handler: True (and the signal is kept for later) while a swap is under way."""
    if _critical_depth:
        _pending.append(signum)
        return True
    return False


@contextlib.contextmanager
def _critical() -> Iterator[None]:
    """Keep SIGINT/SIGTERM/SIGHUP (through handlers that call :func:`defer_signal`) out of the swap."""
    global _critical_depth
    _critical_depth += 1
    try:
        yield
    finally:
        _critical_depth -= 1
        if not _critical_depth and _pending:
            import signal
            signum = _pending[0]
            _pending.clear()
            signal.raise_signal(signum)


def _fault_hook() -> tuple[int, str] | None:
    text = os.environ.get(FAULT_HOOK)
    if not text:
        return None
    import signal
    name, _, when = text.partition("@")
    return int(getattr(signal, f"SIG{name.upper()}")), when


def _arm_fault_timer() -> None:
    hook = _fault_hook()
    if hook is None or hook[1] in FAULT_STAGES:
        return
    t = threading.Timer(float(hook[1]), lambda: os.kill(os.getpid(), hook[0]))
    t.daemon = True
    t.start()


def _fault(stage: str) -> None:
    hook = _fault_hook()
    if hook is not None and hook[1] == stage:
        os.kill(os.getpid(), hook[0])


@contextlib.contextmanager
def atomic_folder(out: str | os.PathLike, kind: str = "run", option: str = "output folder") -> Iterator[Path]:
    """Yield a temporary sibling of ``out``; on success it replaces ``out`` in one step.

    The lock is taken (or re-entered) and ``out`` checked again with
    :func:`check_target` just before the swap. The temporary folder gets the
    usual mode from the umask (``mkdtemp`` makes 0700) and the manifest of
    everything written into it. On any exception the temporary folder is
    removed and ``out`` is untouched.
    """
    with output_lock(out, option) as target:
        _arm_fault_timer()
        tmp = _aside(target, "tmp")
        umask = os.umask(0)
        os.umask(umask)
        tmp.mkdir(mode=0o777 & ~umask)
        try:
            yield tmp
            _fault("before-manifest")
            write_manifest(tmp, kind)
            with _critical():                   # a SIGTERM now is raised once the old folder is gone
                _fault("before-swap")
                check_target(target, option=option)
                old = swap_in(tmp, target)
                COMMITTED.add(target)
                _fault("after-swap")
                if old == tmp:                  # exchanged: the previous folder sits at tmp's name
                    aside = _aside(target, "old")
                    os.rename(tmp, aside)
                    old = aside
                if old is not None:
                    _fault("after-aside")
                    shutil.rmtree(old, ignore_errors=True)   # a kill here leaves it to the next run's clean-up
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
