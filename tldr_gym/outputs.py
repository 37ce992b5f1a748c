"""Output folders: one configuration per folder.

Every command that writes an output folder (``--out``) records in it the configuration that
defines its results (its *identity*: what a result depends on, not how it was run: worker
counts, backends, progress bars) and compares on a rerun:

- the same configuration resumes or reuses what is there (each command says which);
- another configuration is refused, a ``ValueError`` naming every field that differs with both
  values, unless ``overwrite`` (``--overwrite``): the folder's previous results, the files that
  command writes and nothing else, are deleted first, so nothing of the old configuration is
  left beside the new one.

Files are written to a temporary name and renamed into place (:func:`write_json`,
:func:`write_text`), so an interrupted write never leaves a half file under the real name.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

#: how a refusal ends: the two ways out
HINT = "use another --out, or --overwrite to replace its results on purpose"
#: at most this many differences are listed in a refusal
MAX_LISTED = 6


def _tmp(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


#: the errors that mean a folder cannot be written (rather than a bug)
_READ_ONLY = (errno.EROFS, errno.EACCES, errno.EPERM)
_FULL = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


def cannot_write(folder: str | Path, exc: OSError, what: str = "") -> ValueError:
    """The error of a write into ``folder`` that failed with ``exc``: names the folder, the reason
    and the way out (not a raw ``OSError`` traceback)."""
    reason = os.strerror(exc.errno) if exc.errno else str(exc)
    if exc.errno in _FULL:
        advice = "free space on its disk or use another --out"
    elif exc.errno in _READ_ONLY:
        advice = "make it writable or use another --out"
    else:
        advice = "check the folder or use another --out"
    doing = f" (writing {what})" if what else ""
    return ValueError(f"--out {folder} cannot be written{doing}: {reason}; {advice}")


def _put(tmp: Path, data: bytes) -> None:
    with open(tmp, "wb") as f:
        f.write(data)


def write_bytes(path: str | Path, data: bytes) -> None:
    """``data`` into ``path`` through a temporary file renamed into place; a failed write (a full
    disk, a read-only folder) is a ``ValueError`` naming the folder (:func:`cannot_write`) and
    leaves no temporary file."""
    path = Path(path)
    tmp = _tmp(path)
    try:
        _put(tmp, data)
        os.replace(tmp, path)
    except OSError as exc:
        raise cannot_write(path.parent, exc, path.name) from None
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)


def write_text(path: str | Path, text: str) -> None:
    """``text`` into ``path`` through a temporary file renamed into place (:func:`write_bytes`)."""
    write_bytes(path, text.encode("utf-8"))


#: the temporary name of :func:`_tmp` (and the older ``name.tmpPID``): ``(pid)``
_TMP_NAME = re.compile(r"^.+\.tmp(\d+)$")


def save_figure(fig: Any, path: str | Path, **savefig: Any) -> Path:
    """A Matplotlib figure into ``path`` (its format from the suffix), rendered in memory and
    written through :func:`write_bytes`: a failed save leaves the previous file."""
    import io

    path = Path(path)
    buffer = io.BytesIO()
    fig.savefig(buffer, format=path.suffix.lstrip(".") or "png", **savefig)
    write_bytes(path, buffer.getvalue())
    return path


def write_csv(path: str | Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    """A CSV of ``header`` and ``rows`` into ``path`` through :func:`write_text`."""
    import csv
    import io

    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer)
    writer.writerow(header)
    writer.writerows(rows)
    write_text(path, buffer.getvalue())


def remove_stale_temporaries(folder: str | Path) -> list[str]:
    """Delete the temporaries in ``folder`` left by a process that died mid-write (killed, or the
    machine lost power; :func:`clean_temporaries`), and this process's own temporary files of a
    write that failed. Call it holding the folder's lock (:func:`exclusive`). Returns the names
    deleted or restored."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    gone = clean_temporaries(folder)
    for p in sorted(folder.iterdir()):
        m = _TMP_NAME.match(p.name)
        if m and p.is_file() and (int(m.group(1)) == os.getpid() or not _alive(int(m.group(1)))):
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
            gone.append(p.name)
    return gone


def _open_lock(path: Path) -> Any:
    return open(path, "a")


@contextlib.contextmanager
def exclusive(
    directory: str | Path, command: str, lock_name: str | None = None, may_read_only: bool = False
) -> Iterator[bool]:
    """One ``tldr-gym COMMAND`` per output folder at a time: holds an ``flock`` on
    ``DIR/<command>.lock`` (``lock_name`` replaces the name); a second process is refused with
    ``ValueError("another tldr-gym COMMAND is running on DIR")``. Yields True; with
    ``may_read_only``, False when the folder cannot be written (read-only: no lock file can be
    made, nor anything else; the caller then only reads), otherwise that is a ``ValueError``
    naming the folder (:func:`cannot_write`)."""
    import fcntl

    directory = Path(directory)
    path = directory / (lock_name or f"{command}.lock")
    try:
        lock = _open_lock(path)
    except OSError as exc:
        if may_read_only and exc.errno in _READ_ONLY:
            yield False
            return
        raise cannot_write(directory, exc, path.name) from None
    with lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ValueError(f"another tldr-gym {command} is running on {directory}") from None
        yield _can_create(directory) if may_read_only else True


def _can_create(directory: Path) -> bool:
    """Whether a file can be created in ``directory`` (an existing lock file opens in a folder
    that is otherwise read-only)."""
    probe = _tmp(directory / ".probe")
    try:
        probe.touch(exist_ok=False)
    except FileExistsError:
        return True
    except OSError as exc:
        if exc.errno in _READ_ONLY:
            return False
        raise cannot_write(directory, exc) from None
    probe.unlink()
    return True


def write_json(path: str | Path, data: Any, **dumps: Any) -> None:
    """``data`` as JSON (``json.dumps(data, **dumps)``, ``indent=1`` by default) into ``path``, atomically."""
    dumps.setdefault("indent", 1)
    write_text(path, json.dumps(data, **dumps) + "\n")


def plain(data: Any) -> Any:
    """``data`` as JSON would give it back (tuples as lists, keys as strings)."""
    return json.loads(json.dumps(data, default=str))


def read_json(path: str | Path) -> Any:
    """The JSON content of ``path``; None when there is no such file, ``ValueError`` naming the
    file when it is unreadable."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is unreadable ({exc}); {HINT}") from None


def _show(value: Any, width: int = 60) -> str:
    if isinstance(value, str) and len(value) > width // 2:  # a digest or a long path: its start
        return repr(value[: width // 4] + "...")
    text = repr(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def differences(held: Mapping[str, Any], wanted: Mapping[str, Any], prefix: str = "") -> list[str]:
    """One line per field whose value differs (``split = 'test' there, 'ood' here``); nested
    mappings are compared field by field (``config.lr``). A field missing on one side is None there."""
    held, wanted = plain(dict(held)), plain(dict(wanted))
    out = []
    for key in [*wanted, *(k for k in held if k not in wanted)]:
        a, b = held.get(key), wanted.get(key)
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            out += differences(a, b, f"{prefix}{key}.")
        else:
            out.append(f"{prefix}{key} = {_show(a)} there, {_show(b)} here")
    return out


def refusal(out: str | Path, what: str, diffs: list[str]) -> ValueError:
    """The error of a run refused because ``out`` holds ``what`` of another configuration. When a
    top-level field differs (``method``), the nested ones (``config.lr``) are only counted."""
    top = [d for d in diffs if "." not in d.split(" = ", 1)[0]]
    shown = (top or diffs)[:MAX_LISTED]
    rest = len(diffs) - len(shown)
    listed = "; ".join(shown) + (f"; and {rest} more" if rest else "")
    return ValueError(f"--out {out} holds {what} of another configuration ({listed}); {HINT}")


def check_same(out: str | Path, what: str, held: Mapping[str, Any], wanted: Mapping[str, Any]) -> None:
    """Raise :func:`refusal` when ``held`` and ``wanted`` (two identities) differ."""
    diffs = differences(held, wanted)
    if diffs:
        raise refusal(out, what, diffs)


def present(out: str | Path, names: Iterable[str]) -> list[str]:
    """Which of ``names`` (files or folders, glob patterns allowed) exist in ``out``."""
    out = Path(out)
    return sorted({p.name for name in names for p in out.glob(name)}) if out.is_dir() else []


def clear(out: str | Path, names: Iterable[str]) -> list[str]:
    """Delete ``names`` (files or folders, glob patterns allowed) from ``out``, and nothing else:
    what ``--overwrite`` removes before a run. Returns the names deleted."""
    out = Path(out)
    if not out.is_dir():
        return []
    gone = []
    for name in names:
        for p in sorted(out.glob(name)):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            gone.append(p.name)
    return gone


def claim_record(
    out: str | Path,
    record: str,
    key: str,
    wanted: Mapping[str, Any],
    files: Iterable[str],
    overwrite: bool,
    what: str,
) -> None:
    """For a command whose results in ``out`` are ``files``, its configuration kept under ``key`` in
    the JSON file ``record`` (one of ``files``): with ``overwrite`` delete ``files``; otherwise refuse
    when ``record`` holds another configuration than ``wanted``, or when some of ``files`` are there
    without ``record``. The same configuration passes (the command then resumes or redoes it)."""
    files = tuple(files)
    clean_temporaries(out)
    if overwrite:
        clear(out, files)
        return
    doc = read_json(Path(out) / record)
    if doc is None:
        stray = present(out, files)
        if stray:
            raise ValueError(f"--out {out} holds {', '.join(stray)} without their {record}; {HINT}")
        return
    held = doc.get(key) if isinstance(doc, dict) else None
    if not isinstance(held, dict):
        raise ValueError(f"--out {out} holds a {record} that is not {what}'s (no {key!r}); {HINT}")
    check_same(out, what, held, wanted)


# -- temporaries left by a crash, and folders replaced as a whole ------------------------------
#: the temporaries this module names: ``.NAME.tmpPID`` (a file), ``.NAME.newPID`` and
#: ``.NAME.oldPID`` (the two sides of a folder swap, :func:`replace_folder`)
_TEMPORARY = re.compile(r"\.(?P<name>.+)\.(?P<kind>tmp|new|old)(?P<pid>\d+)")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # someone else's process: leave its files alone
    return True


def clean_temporaries(folder: str | Path) -> list[str]:
    """Remove the temporaries a crashed write left in ``folder`` (those of processes no longer
    running); a folder swap cut between its two renames is undone: the old folder comes back when
    the new one never reached its name. Returns the names removed or restored. One directory
    listing: what a run does once per output folder, not per write."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    done = []
    for entry in sorted(folder.iterdir()):
        m = _TEMPORARY.fullmatch(entry.name)
        if m is None or _alive(int(m["pid"])):
            continue
        target = folder / m["name"]
        if m["kind"] == "old" and entry.is_dir() and not entry.is_symlink():
            if not target.exists():
                os.rename(entry, target)  # the swap stopped between its renames: the old folder is back
            else:
                _carry(entry, target)
                shutil.rmtree(entry)
        elif entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
        done.append(entry.name)
    return done


def _carry(old: Path, new: Path) -> None:
    """Move the entries of ``old`` that ``new`` lacks into ``new`` (renames, same file system)."""
    for entry in old.iterdir():
        if not (new / entry.name).exists() and not os.path.lexists(new / entry.name):
            os.rename(entry, new / entry.name)


def replace_folder(directory: str | Path, fill: Callable[[Path], None]) -> Path:
    """Replace the folder ``directory`` as a whole by what ``fill(folder)`` writes into a new folder
    beside it, ``.NAME.newPID``; then swap: the old folder is renamed aside (``.NAME.oldPID``),
    the new one into its place, the old folder's other files (those ``fill`` did not write) are
    moved over and the old folder deleted. A failure in ``fill`` (a full disk) leaves the old folder
    as it was; a crash leaves either folder under the name, and :func:`clean_temporaries` (which
    this calls first) puts the old one back when the swap was cut between its renames.

    When the working directory is ``directory`` or inside it, the folder cannot be renamed under
    the process: the files are then replaced one by one in place, each atomically."""
    directory = Path(os.path.abspath(directory))
    parent = directory.parent
    parent.mkdir(parents=True, exist_ok=True)
    clean_temporaries(parent)
    clean_temporaries(directory)
    cwd = Path.cwd()
    if cwd == directory or directory in cwd.parents:
        directory.mkdir(exist_ok=True)
        staged = parent / f".{directory.name}.new{os.getpid()}"
        try:
            staged.mkdir()
            fill(staged)
            for entry in sorted(staged.iterdir()):
                os.replace(entry, directory / entry.name)
        finally:
            shutil.rmtree(staged, ignore_errors=True)
        return directory
    new = parent / f".{directory.name}.new{os.getpid()}"
    old = parent / f".{directory.name}.old{os.getpid()}"
    try:
        new.mkdir()
        fill(new)
        if directory.exists():
            os.rename(directory, old)
            try:
                os.rename(new, directory)
            except OSError:
                os.rename(old, directory)
                raise
            _carry(old, directory)
            shutil.rmtree(old)
        else:
            os.rename(new, directory)
    finally:
        if new.exists():
            shutil.rmtree(new, ignore_errors=True)
    return directory
