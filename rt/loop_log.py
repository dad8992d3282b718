"""The loop's incremental logs: complete lines appended and flushed in one ``write`` (:class:`FlushedLines`), the
timing CSV's header and the atomic JSON sidecar (:func:`atomic_json`)."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any


def atomic_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as JSON to ``path`` through a temporary file and a rename: never half-written."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(json.dumps(obj, indent=2, default=str) + "\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class FlushedLines:
    """An append-only text file written in complete lines, one ``os.write`` per flush."""

    def __init__(self, path: Path, header: str) -> None:
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._buf: list[str] = []
        self._write(header + "\n")

    def _write(self, text: str) -> None:
        data = text.encode()
        while data:
            n = os.write(self._fd, data)
            data = data[n:]

    def add(self, line: str) -> None:
        self._buf.append(line + "\n")

    def flush(self) -> None:
        if self._buf:
            text, self._buf = "".join(self._buf), []
            self._write(text)

    def close(self) -> None:
        if self._fd >= 0:
            self.flush()
            os.close(self._fd)
            self._fd = -1


TIMING_HEADER = ("k,t_wake_s,wake_late_us,compute_us,slack_us,miss,fresh,acted,exit_code,primary_exit,primary_us,"
                  "safety,meas_seq")
