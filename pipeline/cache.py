"""Content-addressed stage cache with atomic, checksummed entries.

Layout under the cache root::

    <root>/entries/<key>/            one committed entry: the stage's files + ENTRY.json
    <root>/tmp/<key>.<pid>.<random>/ entries being written by process <pid> (never served)
    <root>/inputs/<sha256>.json      memo: input-file bytes -> geometry key, with its own checksum

An entry is built in a private temporary directory, its files' SHA-256 sums are written to
``ENTRY.json`` last, and the directory is renamed into ``entries/`` in one ``os.rename``. A crash or
SIGINT before the rename leaves only a temp directory; a rename that loses a race to another writer
(same key, same content by construction) is discarded — first writer wins. Reading re-verifies every
checksum, so a truncated or edited entry is detected, removed and recomputed, never served. The input
memo names the file digest it belongs to and carries a checksum, so a memo copied over another is
ignored. Temporary folders of processes that no longer run (a killed run) are removed by
:meth:`Cache.clean_stale`.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import uuid
from pathlib import Path
from typing import Callable

ENTRY_FILE = "ENTRY.json"


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def _tree_files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file() and p.name != ENTRY_FILE)


class Cache:
    """A content-addressed store of stage outputs rooted at ``root`` (safe for concurrent writers)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.entries = self.root / "entries"
        self.tmp = self.root / "tmp"

    # -- reading -------------------------------------------------------------------------------
    def entry_dir(self, key: str) -> Path:
        return self.entries / key

    def get(self, key: str) -> Path | None:
        """Directory of a verified entry, or None. A corrupt entry is removed and reported as absent."""
        path = self.entry_dir(key)
        if not path.is_dir():
            return None
        if self.verify(path):
            return path
        self.discard(path)
        return None

    @staticmethod
    def verify(path: Path) -> bool:
        """True when ENTRY.json exists and lists exactly the files present, with matching checksums."""
        try:
            meta = json.loads((path / ENTRY_FILE).read_text())
            listed = meta["files"]
        except (OSError, ValueError, KeyError, TypeError):
            return False
        present = {p.relative_to(path).as_posix() for p in _tree_files(path)}
        if present != set(listed):
            return False
        return all(sha256_file(path / rel) == digest for rel, digest in listed.items())

    # -- writing -------------------------------------------------------------------------------
    def put(self, key: str, build: Callable[[Path], dict | None]) -> Path:
        """Build an entry with ``build(tmpdir)`` (which fills tmpdir and may return extra metadata),
        checksum it and atomically publish it under ``key``. Returns the published directory."""
        self.tmp.mkdir(parents=True, exist_ok=True)
        self.entries.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=f"{key[:16]}.{os.getpid()}.", dir=self.tmp))
        try:
            extra = build(work) or {}
            files = {p.relative_to(work).as_posix(): sha256_file(p) for p in _tree_files(work)}
            meta = {"key": key, "files": files, **extra}
            (work / ENTRY_FILE).write_text(json.dumps(meta, sort_keys=True, indent=1))
            final = self.entry_dir(key)
            try:
                os.rename(work, final)
            except OSError:
                # Another writer published the same key first (non-empty target): keep theirs if valid.
                if self.verify(final):
                    shutil.rmtree(work, ignore_errors=True)
                    return final
                self.discard(final)
                os.rename(work, final)
            return final
        except BaseException:
            shutil.rmtree(work, ignore_errors=True)
            raise

    def discard(self, path: Path) -> None:
        """Remove an entry by first renaming it aside, so no reader sees it half-deleted."""
        trash = self.tmp / f"trash.{os.getpid()}.{uuid.uuid4().hex}"
        self.tmp.mkdir(parents=True, exist_ok=True)
        try:
            os.rename(path, trash)
        except OSError:
            return
        shutil.rmtree(trash, ignore_errors=True)

    def clean_stale(self) -> int:
        """Remove temporary folders left by processes that are gone (a run killed mid-stage); a folder
        of a process still running (a concurrent run or sweep worker) is kept. Returns how many went."""
        removed = 0
        for path in self.tmp.glob("*") if self.tmp.is_dir() else ():
            parts = path.name.split(".")
            owner = int(parts[1]) if len(parts) >= 3 and parts[1].isdigit() else None
            if owner is not None and _process_alive(owner):
                continue
            shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
            removed += 1
        return removed

    def discard_by(self, pid: int) -> None:
        """Remove the temporary folders of process ``pid`` (a stage process this one has stopped)."""
        for path in self.tmp.glob(f"*.{pid}.*") if self.tmp.is_dir() else ():
            shutil.rmtree(path, ignore_errors=True)

    # -- input memo ----------------------------------------------------------------------------
    def input_key_memo(self, file_digest: str) -> str | None:
        """The geometry key remembered for an input file with SHA-256 ``file_digest``, or None when
        there is none or the memo is not this file's or fails its checksum."""
        try:
            memo = json.loads((self.root / "inputs" / f"{file_digest}.json").read_text())
            if memo["file_sha256"] != file_digest or memo["checksum"] != _memo_checksum(file_digest, memo["geometry_key"]):
                return None
            return memo["geometry_key"]
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def remember_input_key(self, file_digest: str, geometry_key: str) -> None:
        folder = self.root / "inputs"
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".{file_digest}.{uuid.uuid4().hex}"
        tmp.write_text(json.dumps({"file_sha256": file_digest, "geometry_key": geometry_key,
                                   "checksum": _memo_checksum(file_digest, geometry_key)}))
        os.replace(tmp, folder / f"{file_digest}.json")


def _memo_checksum(file_digest: str, geometry_key: str) -> str:
    return hashlib.sha256(f"devfab-input-memo\0{file_digest}\0{geometry_key}".encode()).hexdigest()


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
