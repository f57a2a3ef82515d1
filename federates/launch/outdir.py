"""What a local launch owns on disk: its output folder (one run at a time), its private temporary folder, files
written whole or not at all.

- `claim_output`: ``flock`` on ``<out>/.cosim.lock`` for the whole run. A second ``cosim run`` into the same
  folder refuses (``ScenarioError``, exit 2) instead of writing the same ``run.mcap``; the OS releases the lock
  when the owning process ends, however it ends. A folder that cannot be created or written is bad input too.
- `link_dir` / `clean_stale_link_dirs`: the temporary folder of a launch's unix sockets is named
  ``cosim-<pid>-*`` after the launching process, so that the next launch can remove those of processes that
  no longer exist (a ``cosim run`` killed with SIGKILL cannot remove its own). Folders of live processes, of
  other users, or not named that way are never touched.
- `write_atomically`: a temporary file beside the target, then ``os.replace``: a reader sees the old file, the
  new one or none, never half of one (a full disk leaves no file rather than a truncated one).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from federates.errors import ScenarioError

__all__ = ["LOCK_NAME", "claim_output", "clean_stale_link_dirs", "link_dir", "write_atomically"]

LOCK_NAME = ".cosim.lock"
_LINK_PREFIX = "cosim-"
_LINK_RE = re.compile(r"cosim-(\d+)-[A-Za-z0-9_]+$")


def _lock_file(fh: IO[str]) -> bool:
    import fcntl

    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


@contextlib.contextmanager
def claim_output(out_dir: Path) -> Iterator[Path]:
    """Create ``out_dir`` if needed and hold it for one run (see the module docstring)."""
    hint = "choose another folder with --out"
    if out_dir.exists() and not out_dir.is_dir():
        raise ScenarioError(f"--out {out_dir}: is a file, not a folder; {hint}")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        fh = open(out_dir / LOCK_NAME, "a+", encoding="utf-8")  # noqa: SIM115 (held for the run)
    except OSError as exc:
        raise ScenarioError(f"--out {out_dir}: cannot write there ({exc.strerror or exc}); {hint}") from None
    try:
        if os.name == "posix" and not _lock_file(fh):
            fh.seek(0)
            owner = fh.read().strip() or "?"
            raise ScenarioError(
                f"--out {out_dir}: another cosim run (pid {owner}) is writing into this folder; wait for it "
                f"to end or {hint}"
            )
        try:
            fh.seek(0)
            fh.truncate()
            fh.write(f"{os.getpid()}\n")
            fh.flush()
        except OSError as exc:
            raise ScenarioError(f"--out {out_dir}: cannot write there ({exc.strerror or exc}); {hint}") from None
        yield out_dir
    finally:
        fh.close()  # (releases the lock; the file stays: removing it would race with the next run's claim)


def write_atomically(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (see the module docstring); raises ``OSError``."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


def clean_stale_link_dirs(tmp: Path | None = None) -> list[Path]:
    """Remove this user's ``cosim-<pid>-*`` folders whose launching process is gone; returns them."""
    base = Path(tmp or tempfile.gettempdir())
    removed: list[Path] = []
    try:
        entries = list(base.iterdir())
    except OSError:
        return removed
    uid = os.getuid() if hasattr(os, "getuid") else None
    for entry in entries:
        m = _LINK_RE.match(entry.name)
        if m is None or int(m.group(1)) == os.getpid():
            continue
        try:
            st = entry.lstat()
        except OSError:
            continue
        if not entry.is_dir() or entry.is_symlink() or (uid is not None and st.st_uid != uid):
            continue
        if not _pid_alive(int(m.group(1))):
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


def link_dir() -> str | None:
    """A new private folder ``cosim-<pid>-*`` in the temporary folder, or None where none can be made."""
    clean_stale_link_dirs()
    try:
        return tempfile.mkdtemp(prefix=f"{_LINK_PREFIX}{os.getpid()}-")  # (short: a socket path has ~100 chars)
    except OSError:
        return None
