"""The resumable on-disk store of a study, and a deterministic NPZ writer.

Layout of a study directory ``DIR``::

    DIR/study.json                  configuration, seed, resolved factories, versions (written first)
    DIR/runs/<controller>/run_<i>.npz   one finished run (atomic: temporary file + os.replace)
    DIR/runs/<controller>/pack_<i>_<n>.npz  n finished runs from i on, stored together (the batch,
                                    process and Dask runners: one file per task); each field
                                    stacked over the runs, ``index`` says which runs
    DIR/results.npz                 the final results file (assembled from the runs, in index order)
    DIR/timings.npz                 wall-clock solve times (not deterministic, so not in results.npz)
    DIR/summary.json                estimates (violation, exit codes, metrics, solve times)

A run or pack file exists only once complete (``os.replace`` is atomic on POSIX and
Windows), so after a crash, a Ctrl-C or a SIGKILL the finished runs are exactly
those of the files present; left-over ``*.tmp`` files are removed on restart. Packs exist
because a file per run costs about 3 ms to write and 4 ms to read back (eleven zip
members each), more than a batched run of 250 steps takes to compute.

Why NPZ
-------
The results are a handful of dense float/int arrays per controller (R x K x n),
which NPZ holds natively, readable by ``numpy.load`` with no new dependency (HDF5
would need h5py, Parquet pyarrow, and both store tables of scalars less
naturally than N-d arrays). Crucially the file can be made *byte-deterministic*:
:func:`write_npz` fixes every zip member's timestamp and writes the members in
sorted order, so a resumed study produces a file bit-identical to an
uninterrupted one, which is how resumption is tested. (HDF5 embeds object
timestamps and allocation order; byte-identity would depend on library
versions and flags.) Strings (configuration JSON, versions, error messages) are
stored as numpy unicode arrays, so ``allow_pickle=False`` suffices to read it.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from smpc.errors import ValidationError

__all__ = ["write_npz", "write_json", "StudyStore"]

_EPOCH = (1980, 1, 1, 0, 0, 0)


def write_npz(path: str | Path, arrays: Mapping[str, Any], *, compress: bool = True, durable: bool = True) -> None:
    """Write ``arrays`` as an ``.npz`` atomically and deterministically.

    Members are written in sorted name order with a fixed timestamp; the file
    appears at ``path`` only when complete (temporary file, ``fsync``, ``os.replace``).

    Parameters
    ----------
    path : path
    arrays : mapping name -> array_like
        Names may contain ``/``. Object arrays are refused (``allow_pickle=False``).
    compress : bool
        ``ZIP_DEFLATED`` at level 1 (deterministic for a given zlib) or ``ZIP_STORED``.
    durable : bool
        ``fsync`` before the rename (survives an operating-system crash or power loss). Without
        it the file is still atomic for any crash or kill of *this process* (the rename happens
        only after the last byte was handed to the kernel); per-run files use that: an fsync per
        run costs milliseconds, more than a run of a batched controller.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    try:
        with open(tmp, "wb") as fh:
            with zipfile.ZipFile(fh, "w", compression=method, allowZip64=True) as zf:
                for name in sorted(arrays):
                    arr = np.asanyarray(arrays[name])
                    if arr.dtype == object:
                        raise ValidationError(name, "object arrays cannot be stored (allow_pickle=False)")
                    info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
                    info.compress_type = method
                    if compress:  # the member's own level (ZipFile's compresslevel only reaches str names)
                        setattr(info, "compress_level" if hasattr(info, "compress_level") else "_compresslevel", 1)
                    info.external_attr = 0o644 << 16
                    with zf.open(info, "w", force_zip64=True) as member:
                        np.lib.format.write_array(member, arr, allow_pickle=False)
            fh.flush()
            if durable:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_json(path: str | Path, data: Any) -> None:
    """Write JSON atomically (temporary file + ``os.replace``), keys sorted, NaN as null."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    text = json.dumps(_nan_to_none(data), indent=1, sort_keys=True, allow_nan=False)
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _nan_to_none(o: Any) -> Any:
    if isinstance(o, float):
        if o != o:
            return None
        if o in (float("inf"), float("-inf")):
            return "inf" if o > 0 else "-inf"
        return o
    if isinstance(o, (np.floating,)):
        return _nan_to_none(float(o))
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, np.ndarray):
        return _nan_to_none(o.tolist())
    if isinstance(o, Mapping):
        return {str(k): _nan_to_none(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_nan_to_none(v) for v in o]
    return o


class StudyStore:
    """A study's directory (module docstring).

    Parameters
    ----------
    root : path
        The study directory (created when missing).
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    @property
    def meta_path(self) -> Path:
        return self.root / "study.json"

    @property
    def results_path(self) -> Path:
        return self.root / "results.npz"

    @property
    def timings_path(self) -> Path:
        return self.root / "timings.npz"

    @property
    def summary_path(self) -> Path:
        return self.root / "summary.json"

    def run_dir(self, controller: str) -> Path:
        return self.root / "runs" / controller

    def run_path(self, controller: str, index: int) -> Path:
        return self.run_dir(controller) / f"run_{index:07d}.npz"

    def previous_meta(self) -> dict[str, Any] | None:
        """The stored ``study.json`` (None for a new directory)."""
        if not self.meta_path.exists():
            return None
        return json.loads(self.meta_path.read_text(encoding="utf-8"))

    def open(self, meta: dict[str, Any]) -> None:
        """Create the directory or check that it holds the same study.

        ``meta["identity"]`` (the study without ``runs``) must equal the stored one; ``runs``
        may grow (child seeds do not depend on it). Left-over temporary files are removed.

        Raises
        ------
        ValidationError
            Field ``out``: the directory holds a different study.
        """
        self.root.mkdir(parents=True, exist_ok=True)
        if self.meta_path.exists():
            old = json.loads(self.meta_path.read_text(encoding="utf-8"))
            if old.get("identity") != meta["identity"]:
                raise ValidationError("out", f"{self.root} holds a different study (configuration or seed differs); "
                                             "use another directory")
        write_json(self.meta_path, meta)
        for tmp in self.root.rglob(".*.tmp"):
            tmp.unlink(missing_ok=True)

    def finished(self, controller: str) -> set[int]:
        """Indices of the runs already stored for ``controller`` (run files and packs)."""
        d = self.run_dir(controller)
        if not d.is_dir():
            return set()
        out = set(self._packs(controller))
        for f in d.glob("run_*.npz"):
            try:
                out.add(int(f.stem.split("_", 1)[1]))
            except ValueError:
                continue
        return out

    def write_run(self, controller: str, index: int, arrays: Mapping[str, NDArray[Any]]) -> None:
        """Store one finished run atomically."""
        d = self.run_dir(controller)
        d.mkdir(parents=True, exist_ok=True)
        write_npz(self.run_path(controller, index), arrays, compress=False, durable=False)

    def write_runs(self, controller: str, runs: Sequence[Mapping[str, NDArray[Any]]]) -> None:
        """Store several finished runs atomically as one pack (one run: a run file).

        The runs must have the same fields and shapes (one controller of one study); each field is
        stacked over the runs (strings to a common width), ``index`` holds their indices.
        """
        if not runs:
            return
        if len(runs) == 1:
            self.write_run(controller, int(runs[0]["index"]), runs[0])
            return
        d = self.run_dir(controller)
        d.mkdir(parents=True, exist_ok=True)
        keys = sorted(runs[0])
        packed = {k: np.stack([np.asarray(r[k]) for r in runs]) for k in keys}
        first = int(packed["index"][0])
        write_npz(d / f"pack_{first:07d}_{len(runs)}.npz", packed, compress=False, durable=False)

    def _packs(self, controller: str) -> dict[int, Path]:
        """Run index -> the pack file that holds it."""
        out: dict[int, Path] = {}
        d = self.run_dir(controller)
        if not d.is_dir():
            return out
        for f in sorted(d.glob("pack_*.npz")):
            with np.load(f, allow_pickle=False) as z:
                for i in z["index"].tolist():
                    out[int(i)] = f
        return out

    def read_stacked(self, controller: str, runs: int) -> dict[str, NDArray[Any]]:
        """Runs ``0..runs-1`` stacked field by field (what ``np.stack`` of :meth:`read_runs` gives, with
        the same values, order and dtypes), each file opened once and without per-run copies: the
        study's assembly reads every run, and for 8192 short runs the per-run path took 2 s.

        A run file takes precedence over a pack holding the same run, and of two packs the later one
        in name order (as in :meth:`read_runs`).
        String fields (``error``) are returned as they are stored; callers convert them with ``str``.

        Raises
        ------
        FileNotFoundError
            A run in ``0..runs-1`` is not stored.
        """
        d = self.run_dir(controller)
        blocks: list[tuple[NDArray[np.intp], dict[str, NDArray[Any]]]] = []
        have = np.zeros(runs, dtype=bool)
        files: list[tuple[int, Path]] = []
        packs: list[Path] = []
        if d.is_dir():
            for e in os.scandir(d):
                name = e.name
                if name.startswith("run_") and name.endswith(".npz"):
                    try:
                        files.append((int(name[4:-4]), Path(e.path)))
                    except ValueError:
                        continue
                elif name.startswith("pack_") and name.endswith(".npz"):
                    packs.append(Path(e.path))
        for i, f in sorted(files):
            if 0 <= i < runs:
                with np.load(f, allow_pickle=False) as z:
                    blocks.append((np.array([i], dtype=np.intp), {k: z[k][None] for k in z.files}))
                have[i] = True
        for f in sorted(packs, reverse=True):  # of two packs holding a run, the later one wins (as in _packs)
            with np.load(f, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
            idx = data["index"].astype(np.intp).reshape(-1)
            keep = (idx >= 0) & (idx < runs)
            keep[keep] = ~have[idx[keep]]  # run files win
            if np.any(keep):
                blocks.append((idx[keep], {k: v[keep] for k, v in data.items()}))
                have[idx[keep]] = True
        if not np.all(have):
            i = int(np.flatnonzero(~have)[0])
            raise FileNotFoundError(f"run {i} of {controller!r} is not stored in {d}")
        out: dict[str, NDArray[Any]] = {}
        if not blocks:
            return out
        keys = list(blocks[0][1])
        for _, b in blocks[1:]:  # a field added in a later version: older files lack it (filled with zeros / "")
            keys += [k for k in b if k not in keys]
        for k in keys:
            like = next(b[k] for _, b in blocks if k in b)
            parts = [b[k] if k in b else np.zeros((len(idx), *like.shape[1:]), dtype=like.dtype) for idx, b in blocks]
            dtype = np.result_type(*[p.dtype for p in parts])
            arr = np.empty((runs, *parts[0].shape[1:]), dtype=dtype)
            for (idx, _), part in zip(blocks, parts):
                arr[idx] = part
            out[k] = arr
        return out

    def read_run(self, controller: str, index: int) -> dict[str, NDArray[Any]]:
        """One stored run (from its run file or its pack)."""
        (run,) = self.read_runs(controller, [index])
        return run

    def read_runs(self, controller: str, indices: Iterable[int]) -> list[dict[str, NDArray[Any]]]:
        """Stored runs in the order of ``indices`` (each pack opened once)."""
        idx = [int(i) for i in indices]
        packs = self._packs(controller)
        got: dict[int, dict[str, NDArray[Any]]] = {}
        from_packs = {i for i in idx if i in packs and not self.run_path(controller, i).exists()}  # run files win
        for f in sorted({packs[i] for i in from_packs}):
            with np.load(f, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
            for j, i in enumerate(data["index"].tolist()):
                if int(i) in from_packs:
                    got[int(i)] = {k: v[j].copy() if v.ndim > 1 else np.array(v[j]) for k, v in data.items()}
        out = []
        for i in idx:
            if i in got:
                out.append(got[i])
                continue
            path = self.run_path(controller, i)
            if not path.exists():
                raise FileNotFoundError(f"run {i} of {controller!r} is not stored in {self.run_dir(controller)}")
            with np.load(path, allow_pickle=False) as z:
                out.append({k: z[k] for k in z.files})
        return out
