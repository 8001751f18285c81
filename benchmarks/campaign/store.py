"""``DIR/results.jsonl``: one JSON line per run, appended whole, read back tolerantly.

Only the campaign's parent process writes (workers return rows to it), and a lock file
(``DIR/.lock``, ``fcntl.flock``) keeps a second campaign out of the directory while one
runs, so no line is written twice. Each row is one ``write`` of a whole line on a file
opened for appending, then ``flush`` and ``fsync``: a kill can leave at most the last line
torn, which :meth:`ResultsFile.load` cuts off (that run is then done again).
"""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path


class CampaignDirectoryError(RuntimeError):
    """The output directory is locked by another campaign or holds unreadable results."""


def row_key(row: dict) -> tuple[int, str]:
    """The identity of a row: ``(index, method)``."""
    return int(row["index"]), str(row["method"])


def dumps(row: dict) -> str:
    """A row as one JSON line (sorted keys, no NaN: the same row gives the same text)."""
    return json.dumps(row, sort_keys=True, allow_nan=False)


class ResultsFile:
    """The rows of a campaign on disk.

    Attributes:
        path: ``DIR/results.jsonl``.
        torn: The bytes of a torn last line cut off by :meth:`load` (empty if none).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.torn = b""

    def load(self) -> dict[tuple[int, str], dict]:
        """The rows on disk by key; a torn last line (no newline) is cut off the file.

        Raises:
            CampaignDirectoryError: A complete line that is not a JSON row.
        """
        if not self.path.exists():
            return {}
        data = self.path.read_bytes()
        end = data.rfind(b"\n") + 1
        if end < len(data):
            self.torn = data[end:]
            with open(self.path, "r+b") as handle:
                handle.truncate(end)
                handle.flush()
                os.fsync(handle.fileno())
        rows: dict[tuple[int, str], dict] = {}
        for number, line in enumerate(data[:end].splitlines(), start=1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
                key = row_key(row)
            except (ValueError, KeyError, TypeError) as error:
                raise CampaignDirectoryError(
                    f"{self.path}: line {number} is not a result row ({error}); "
                    "only a torn last line is repaired"
                ) from None
            rows.setdefault(key, row)
        return rows

    def append(self, row: dict) -> None:
        """Append one row as a whole line, then flush and fsync."""
        line = (dumps(row) + "\n").encode()
        with open(self.path, "ab") as handle:
            handle.write(line)
            handle.flush()
            os.fsync(handle.fileno())


class DirectoryLock:
    """An exclusive lock on a campaign directory for the life of a campaign."""

    def __init__(self, directory: str | Path) -> None:
        self.path = Path(directory) / ".lock"
        self._handle = None

    def __enter__(self) -> DirectoryLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(self.path, "a")  # noqa: SIM115 - held until __exit__
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            raise CampaignDirectoryError(
                f"{self.path.parent}: another campaign is running there (lock {self.path})"
            ) from None
        self._handle = handle
        return self

    def __exit__(self, *exc: object) -> None:
        if self._handle is not None:
            fcntl.flock(self._handle.fileno(), fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None
