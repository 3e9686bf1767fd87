"""The result store: one run directory that loses nothing.

Layout of a run directory::

    config.yaml         the resolved config (``extends`` applied, defaults filled in)
    provenance.json     package and solver versions, git commit, config hash, times
    manifest.jsonl      one line per committed case: its id, the sha256 and size of its file
    cases/<id>.npz      one optimal-control case: arrays and, under ``meta``, its row (JSON)
    results.csv         one row per case (rebuilt from cases/)
    fits.json           fitted gains per fit group and gamma
    certificates.json   stability certificates and expectation outcomes
    closed_loop.npz     simulations under the fitted regulator (Figs. 10, 11) and metrics
    recovery.json       largest recoverable impact per controller
    derived.json        the checksums of the cases and analysis files the analysis read/wrote
    figures/            PNG and PDF of every figure
    report.md           the report
    .lock               held by the process writing the run

Cases are committed atomically, one or a group at a time (:meth:`RunStore.commit_many`):
each file is written under a temporary name and flushed to disk, the manifest lines are
appended and flushed, then the files take their names (``os.replace`` is atomic on POSIX) and
the directory is flushed. A case counts only if its file has the checksum its manifest line
records, so a run killed at any moment, SIGKILL included, leaves every case whole or absent;
``--resume`` computes the missing ones. A case that failed is a committed answer too (its row
holds the status and the message) and is not retried by ``--resume`` without
``--retry-failed``.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import hashlib
import io
import json
import os
import platform
import secrets
import struct
import sys
import tempfile
import time
import zipfile
import zlib
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from importlib import metadata
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import yaml

from experiments.config import ExperimentConfig, parse_config
from ocp import from_jsonable, to_jsonable

__all__ = [
    "COLUMNS",
    "DERIVED_FILES",
    "CorruptRunError",
    "RunExistsError",
    "RunLockedError",
    "RunStore",
    "StagedCase",
    "decode_case",
    "encode_case",
    "provenance",
    "stage_case",
]

#: columns of results.csv, in order (model parameters that are swept are appended)
COLUMNS = (
    "case_id",
    "gamma",
    "qdot0",
    "delta",
    "status",
    "message",
    "cost",
    "cost_cop",
    "cost_com",
    "cost_power",
    "peak_torque",
    "peak_power",
    "t_switch",
    "iterations",
    "solve_time_s",
    "refinements",
    "fit_group",
    "K1",
    "D1",
    "K2",
    "D2",
)

#: files the analysis derives from the cases; ``derived.json`` records their checksums
DERIVED_FILES = (
    "results.csv",
    "fits.json",
    "certificates.json",
    "closed_loop.npz",
    "recovery.json",
    "lqr.npz",
)
MANIFEST = "manifest.jsonl"
DERIVED = "derived.json"
LOCK = ".lock"

_UMASK = os.umask(0)
os.umask(_UMASK)


class RunExistsError(ValueError):
    """The run directory exists already and ``resume`` was not asked for."""


class RunLockedError(RunExistsError):
    """Another process is writing the run directory (it holds the lock)."""


class CorruptRunError(ValueError):
    """A file of a run directory is not what was committed; the message names the file."""


def _fsync_dir(path: Path) -> None:
    # a rename is durable only once the directory entry is on disk
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some filesystems do not support fsync on directories
        pass
    finally:
        os.close(fd)


def _mkdir(path: Path) -> None:
    """``mkdir -p`` whose new entries are flushed to disk."""
    missing = []
    p = path
    while not p.exists():
        missing.append(p)
        p = p.parent
    path.mkdir(parents=True, exist_ok=True)
    for p in reversed(missing):
        _fsync_dir(p.parent)


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    _mkdir(path.parent)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; a run directory is for sharing
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


#: most files flushed at once by :func:`_fsync_all`
_FSYNC_THREADS = 8
#: most case files :meth:`RunStore.commit_many` holds open at once
_OPEN_FILES = 64


def _flush_and_release(fd: int) -> None:
    """``fsync`` a case file, then drop its pages from the page cache.

    Once on disk, a case need not stay in memory, where a dense sweep's gigabyte and a half
    of case files would only push out other data; on the 2-core VM of
    benchmarks/bench_sweep.py, keeping them cost the writer about a millisecond of kernel
    time per case after ~8,000 cases (reclaim). The analysis reads each case once, from disk.
    """
    os.fsync(fd)
    if _RELEASE_CACHE:
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)


_RELEASE_CACHE = hasattr(os, "posix_fadvise") and hasattr(os, "POSIX_FADV_DONTNEED")


def _flush_each(fds: list[int]) -> None:
    for fd in fds:
        _flush_and_release(fd)


def _fsync_all(fds: list[int]) -> None:
    """``fsync`` every file, several at a time: the file system commits concurrent flushes
    together, so a group costs about one flush rather than one per file. Each of at most
    :data:`_FSYNC_THREADS` threads flushes its share in turn (one task per thread, not per
    file: the same flushes in flight, a fraction of the hand-overs between threads)."""
    if len(fds) <= 1:
        _flush_each(fds)
        return
    k = min(_FSYNC_THREADS, len(fds))
    with ThreadPoolExecutor(k) as pool:
        list(pool.map(_flush_each, [fds[i::k] for i in range(k)]))


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


#: how a case file is created under its temporary name: exclusively, never through a link
_CREATE = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
_CREATE |= getattr(os, "O_NOFOLLOW", 0)


def _create_temporary(directory: str, case_id: str) -> tuple[str, int]:
    """A new, empty temporary file for the case file of ``case_id`` in ``directory``:
    ``(path, fd)``.

    The name ``.<id>.npz.<random>.tmp`` is one that :meth:`RunStore.clean_temporary` removes.
    Created with mode 0666 less the umask, as every file of a run directory (``mkstemp``
    would make it 0600 and cost a ``chmod``).
    """
    while True:
        path = os.path.join(directory, f".{case_id}.npz.{secrets.token_hex(6)}.tmp")
        try:
            return path, os.open(path, _CREATE, 0o666)
        except FileExistsError:  # pragma: no cover - 48 random bits
            continue


class StagedCase(NamedTuple):
    """A case file written under a temporary name in the cases directory of a run
    (:func:`stage_case`), for :meth:`RunStore.commit_many` to flush, record and name.

    Until it is committed it is no case: a kill leaves it as a temporary file, which
    :meth:`RunStore.clean_temporary` removes.
    """

    #: the temporary file
    path: str
    #: sha256 (hex) of its bytes
    sha256: str
    #: its size in bytes
    size: int


def _open_staged(cases_dir: str, case_id: str, staged: StagedCase) -> int:
    """A writable descriptor of a staged case file (to flush it), once it is found in
    ``cases_dir`` and of its recorded size."""
    if os.path.dirname(staged.path) != cases_dir:
        raise ValueError(
            f"commit_many: the staged file {staged.path} of case {case_id!r} is not in {cases_dir}"
        )
    fd = os.open(staged.path, os.O_WRONLY | getattr(os, "O_CLOEXEC", 0))
    size = os.fstat(fd).st_size
    if size != staged.size:
        os.close(fd)
        raise ValueError(
            f"commit_many: the staged file {staged.path} of case {case_id!r} has {size} "
            f"bytes, not the {staged.size} it was written with"
        )
    return fd


def stage_case(cases_dir: str | os.PathLike[str], case_id: str, data: bytes) -> StagedCase:
    """Write the case file ``data`` (:func:`encode_case`) under a temporary name in
    ``cases_dir`` (a run's :attr:`RunStore.cases_dir`), not flushed; returns what
    :meth:`RunStore.commit_many` needs to commit it.

    Where the case is solved, next to the run directory (a process-pool worker), the case's
    bytes are written once, where they are, instead of being sent to the process that
    commits them: the file system is the channel, and the commit flushes the file.
    """
    path, fd = _create_temporary(os.fspath(cases_dir), case_id)
    try:
        _write_all(fd, data)
    except BaseException:
        os.close(fd)
        Path(path).unlink(missing_ok=True)
        raise
    os.close(fd)
    return StagedCase(path, _sha256(data), len(data))


def _dumps(obj: Any) -> str:
    # strict JSON: NaN/inf as the strings "nan", "inf", "-inf" (ocp.to_jsonable); _loads
    # turns them back into floats
    return json.dumps(to_jsonable(obj), indent=2, sort_keys=True, allow_nan=False)


def _compact_json(obj: Any) -> str:
    """``obj`` as one line of strict JSON, in the encoding of :func:`_dumps` (NaN and ±inf as
    strings) but by the C encoder of the json module, which an indented dump does not use."""
    try:
        # most rows hold only Python numbers, strings and finite floats: no copy needed
        return json.dumps(obj, sort_keys=True, allow_nan=False, separators=(",", ":"))
    except (TypeError, ValueError):  # numpy scalars or arrays, NaN or ±inf
        return json.dumps(to_jsonable(obj), sort_keys=True, allow_nan=False, separators=(",", ":"))


def _loads(text: str) -> Any:
    return from_jsonable(json.loads(text))


def provenance(config: ExperimentConfig) -> dict:
    """Versions of everything that shapes the numbers, and where the code came from."""
    pkgs = {}
    for name in (
        "ankle-compliance",
        "casadi",
        "numpy",
        "scipy",
        "cvxpy",
        "clarabel",
        "matplotlib",
        "pydantic",
        "pyyaml",
        "dask",
        "distributed",
    ):
        try:
            pkgs[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    # the commit of this package's own checkout, never that of a repository around the working
    # directory or the environment (one implementation with 'ankle --version')
    from experiments.cli import package_commit

    state = package_commit()
    commit = None if state is None else state[0] + ("+dirty" if state[1] else "")
    return {
        "config_hash": config.digest(),
        "packages": pkgs,
        "solvers": {
            "nlp": f"IPOPT via CasADi {pkgs.get('casadi', '?')}",
            "lmi": f"Clarabel {pkgs.get('clarabel', '?')} via cvxpy {pkgs.get('cvxpy', '?')}",
            "bvp": "scipy.integrate.solve_bvp",
        },
        "version": pkgs.get("ankle-compliance"),
        "git_commit": commit,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def _check_empty(root: Path) -> None:
    if any(p.name != LOCK for p in root.iterdir()):
        raise RunExistsError(f"{root} exists and is not an empty run directory")


_ZIP_LOCAL = struct.Struct("<IHHHHHIIIHH")
_ZIP_CENTRAL = struct.Struct("<IHHHHHHIIIHHHHHII")
_ZIP_END = struct.Struct("<IHHHHIIH")
#: DOS date of 1980-01-01 (the zip epoch): a fixed date, so equal cases give equal bytes
_ZIP_DATE = (1 << 5) | 1
#: the most bytes an entry or archive may have without the zip64 extensions
_ZIP_MAX = 0xFFFFFFFF


@functools.lru_cache(maxsize=256)
def _npy_header(dtype: np.dtype, shape: tuple[int, ...]) -> bytes:
    # the arrays of a sweep's cases have a handful of shapes: the header is built once each
    head = io.BytesIO()
    descr = np.lib.format.dtype_to_descr(dtype)
    np.lib.format.write_array_header_1_0(
        head, {"descr": descr, "fortran_order": False, "shape": shape}
    )
    return head.getvalue()


def _npy_bytes(a: np.ndarray) -> bytes:
    """``a`` in the ``.npy`` format, as :func:`numpy.save` writes it."""
    a = np.asarray(a)
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)  # (0-d arrays are contiguous: their shape is kept)
    if a.dtype.hasobject:
        raise TypeError("case arrays hold numbers or text, not Python objects")
    return _npy_header(a.dtype, a.shape) + a.tobytes()


def _npy_text(text: str) -> bytes:
    """``numpy.array(text)`` in the ``.npy`` format (:func:`_npy_bytes` of it), without the
    array: a 0-d ``<U`` array holds the text's code points as UTF-32-LE, which ``str.encode``
    writes several times faster than numpy converts the text."""
    if not text or text.endswith("\x00"):  # numpy sizes these differently: let it
        return _npy_bytes(np.array(text))
    try:
        body = text.encode("utf-32-le")
    except UnicodeEncodeError:  # a lone surrogate: numpy's business
        return _npy_bytes(np.array(text))
    return _npy_header(np.dtype(f"<U{len(text)}"), ()) + body


def _npz_bytes(arrays: dict[str, np.ndarray | bytes]) -> bytes:
    """An uncompressed ``.npz`` archive of ``arrays`` (what :func:`numpy.savez` writes, read
    by :func:`numpy.load`), built in one pass: a zip of stored (not deflated) members
    ``<name>.npy``, each with its CRC-32, and a fixed date. A value that is ``bytes`` is a
    member already in the ``.npy`` format."""
    parts: list[bytes] = []
    central: list[bytes] = []
    offset = 0
    for key, a in arrays.items():
        name = f"{key}.npy".encode()
        data = a if isinstance(a, bytes) else _npy_bytes(a)
        crc, n = zlib.crc32(data), len(data)
        flags = 0 if name.isascii() else 0x800  # bit 11: the name is UTF-8
        head = _ZIP_LOCAL.pack(0x04034B50, 20, flags, 0, 0, _ZIP_DATE, crc, n, n, len(name), 0)
        central.append(
            _ZIP_CENTRAL.pack(
                0x02014B50,
                20,
                20,
                flags,
                0,
                0,
                _ZIP_DATE,
                crc,
                n,
                n,
                len(name),
                0,
                0,
                0,
                0,
                0o644 << 16,
                offset,
            )
            + name
        )
        parts += (head, name, data)
        offset += len(head) + len(name) + n
    cd = b"".join(central)
    if offset + len(cd) > _ZIP_MAX or len(central) > 0xFFFF:
        buf = io.BytesIO()  # beyond the plain zip format: numpy writes the zip64 extensions
        np.savez(
            buf,
            **{
                k: np.lib.format.read_array(io.BytesIO(a)) if isinstance(a, bytes) else a
                for k, a in arrays.items()
            },
        )
        return buf.getvalue()
    parts += (cd, _ZIP_END.pack(0x06054B50, 0, 0, len(central), len(central), len(cd), offset, 0))
    return b"".join(parts)


def encode_case(row: dict, arrays: dict[str, np.ndarray]) -> bytes:
    """The bytes of a case file: the arrays and, under ``meta``, the row as JSON.

    Built where the case is solved, so that only bytes cross the process boundary and the
    checksum the driver records is that of exactly these bytes. The same row and arrays give
    the same bytes.
    """
    payload: dict[str, np.ndarray | bytes] = dict(arrays)
    payload["meta"] = _npy_text(_compact_json(row))
    # stored, not deflated: the arrays are float64 trajectories that deflate by ~15 % only,
    # at ~10x the time of writing them (the cost of a case derived by similarity)
    return _npz_bytes(payload)


def decode_case(data: bytes, *, arrays: bool = True) -> tuple[dict, dict[str, np.ndarray]]:
    """Inverse of :func:`encode_case`: ``(row, arrays)``.

    Parameters
    ----------
    data : bytes
        The bytes of a case file.
    arrays : bool
        Read the arrays too; if false, only the row is read (``arrays`` is then ``{}``).

    Raises
    ------
    ValueError
        If the bytes are not a case file (what is wrong is in the message).
    """
    want_arrays = arrays
    if not data:
        raise ValueError("is empty (zero length)")
    if not zipfile.is_zipfile(io.BytesIO(data)):
        raise ValueError("is not an npz archive (truncated or garbage)")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            if "meta" not in z.files:
                raise ValueError("is an npz archive but not a case file (no meta)")
            row = _loads(str(z["meta"]))
            got = {k: z[k] for k in z.files if k != "meta"} if want_arrays else {}
    except ValueError:
        raise
    except Exception as exc:  # zlib/zip/json errors of a damaged archive
        raise ValueError(f"cannot be read ({type(exc).__name__}: {exc})") from None
    if not isinstance(row, dict) or "case_id" not in row:
        raise ValueError("is an npz archive but not a case file (its meta has no case_id)")
    return row, got


class RunStore:
    """A run directory (see the module docstring for its layout).

    Use :meth:`create` to start or resume a run (it takes the directory's lock; release it
    with :meth:`close` or a ``with`` block) and :meth:`open` to read one.
    """

    def __init__(self, root: str | Path, config: ExperimentConfig):
        self.root = Path(root)
        self.config = config
        self.cases_dir = self.root / "cases"
        self._lock = None
        #: temporary files of interrupted writes removed when the run was resumed
        self.cleaned: list[Path] = []
        self._manifest: dict[str, dict] | None = None
        self._manifest_problems: list[str] = []
        # (inode, size, mtime) of a case file -> its sha256, so that repeated checks of an
        # unchanged file do not hash it again
        self._hashes: dict[str, tuple[tuple[int, int, int], str]] = {}

    # -- opening -------------------------------------------------------------------------
    @classmethod
    def create(
        cls, root: str | Path, config: ExperimentConfig, *, resume: bool = False
    ) -> RunStore:
        """Start a run in ``root``, or continue one with ``resume=True``; takes the lock.

        On resume, temporary files left by a killed run are removed and the manifest is
        rewritten without the line a kill may have torn.

        Raises
        ------
        RunLockedError
            If another process holds the run directory's lock.
        RunExistsError
            If ``root`` holds a run and ``resume`` is false (nothing is overwritten silently),
            or if ``resume`` is asked for a run of a different config.
        """
        from filelock import FileLock, Timeout

        root = Path(root)
        if root.exists() and not root.is_dir():
            raise RunExistsError(f"--out {root} exists and is not a directory")
        if root.is_dir() and not (root / "config.yaml").exists():
            _check_empty(root)  # before the lock file is put into somebody else's directory
        _mkdir(root)
        lock = FileLock(root / LOCK, timeout=0)
        try:
            lock.acquire()
        except Timeout:
            raise RunLockedError(
                f"{root} is being written by another 'ankle run' (it holds {root / LOCK}); "
                "wait for it to finish"
            ) from None
        try:
            store = cls._create_locked(root, config, resume)
        except BaseException:
            lock.release()
            raise
        store._lock = lock
        return store

    @classmethod
    def _create_locked(cls, root: Path, config: ExperimentConfig, resume: bool) -> RunStore:
        cfg_file = root / "config.yaml"
        if cfg_file.exists():
            if not resume:
                raise RunExistsError(
                    f"run directory {root} exists already; use --resume to continue it or "
                    "choose another --out"
                )
            stored = cls.open(root)
            if stored.config.digest() != config.digest():
                raise RunExistsError(
                    f"cannot resume {root}: it holds a run of another config (hash "
                    f"{stored.config.digest()} != {config.digest()})"
                )
            stored.config = config  # same numbers; the execution settings may differ
            stored.cleaned = stored.clean_temporary()
            stored._compact_manifest()
            if not (root / "provenance.json").is_file():
                stored.write_text("provenance.json", _dumps(provenance(config)))
            _mkdir(stored.cases_dir)
            return stored
        _check_empty(root)
        store = cls(root, config)
        # config.yaml marks a run directory: written before anything else, so that a run
        # killed at any later moment can be resumed (provenance is rewritten if missing)
        store.write_text(
            "config.yaml", yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)
        )
        store.write_text("provenance.json", _dumps(provenance(config)))
        _mkdir(store.cases_dir)
        store._manifest = {}
        return store

    @classmethod
    def open(cls, root: str | Path) -> RunStore:
        """Open an existing run for reading (the stored, resolved config is used).

        Raises
        ------
        ValueError
            If ``root`` is not a run directory; :class:`CorruptRunError` if its config.yaml
            is not valid YAML.
        """
        root = Path(root)
        cfg_file = root / "config.yaml"
        if not cfg_file.is_file():
            raise ValueError(f"{root} is not a run directory (no config.yaml)")
        try:
            data = yaml.safe_load(cfg_file.read_text())
        except (yaml.YAMLError, UnicodeDecodeError) as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise CorruptRunError(f"{cfg_file}: not valid YAML ({first})") from None
        if not isinstance(data, dict):
            raise CorruptRunError(
                f"{cfg_file}: not a config (a mapping), got {type(data).__name__}"
            )
        config = parse_config(data, source=str(cfg_file))
        return cls(root, config)

    def close(self) -> None:
        """Release the run directory's lock (if this store holds it)."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> RunStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def clean_temporary(self) -> list[Path]:
        """Remove the temporary files of interrupted writes; returns what was removed."""
        removed = []
        for d in (self.root, self.cases_dir, self.root / "figures"):
            if d.is_dir():
                for p in d.glob(".*.tmp"):
                    p.unlink(missing_ok=True)
                    removed.append(p)
        return removed

    # -- generic files -------------------------------------------------------------------
    def write_text(self, name: str, text: str) -> Path:
        path = self.root / name
        _atomic_write_bytes(path, text.encode())
        return path

    def write_json(self, name: str, obj: Any) -> Path:
        return self.write_text(name, _dumps(obj))

    def read_json(self, name: str) -> Any:
        """A JSON file of the run, or None if it does not exist.

        Raises
        ------
        CorruptRunError
            Naming the file, if it is not valid JSON.
        """
        path = self.root / name
        if not path.is_file():
            return None
        try:
            return _loads(path.read_bytes().decode())
        except UnicodeDecodeError:
            raise CorruptRunError(f"{path}: not valid JSON (not UTF-8 text)") from None
        except json.JSONDecodeError as exc:
            raise CorruptRunError(
                f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})"
            ) from None

    def write_arrays(self, name: str, arrays: dict[str, np.ndarray], meta: Any = None) -> Path:
        buf = io.BytesIO()
        payload = dict(arrays)
        payload["meta"] = np.array(_dumps(meta if meta is not None else {}))
        np.savez_compressed(buf, **payload)
        path = self.root / name
        _atomic_write_bytes(path, buf.getvalue())
        return path

    def read_arrays(self, name: str) -> tuple[dict[str, np.ndarray], Any] | None:
        """Arrays and meta of an npz file of the run, or None if it does not exist.

        Raises
        ------
        CorruptRunError
            Naming the file, if it cannot be read.
        """
        path = self.root / name
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files if k != "meta"}
                meta = _loads(str(z["meta"])) if "meta" in z.files else None
        except Exception as exc:  # a damaged archive raises zip, zlib, OS or JSON errors
            raise CorruptRunError(
                f"{path}: cannot be read as an npz archive ({type(exc).__name__}: {exc})"
            ) from None
        return arrays, meta

    # -- the manifest --------------------------------------------------------------------
    @property
    def manifest_path(self) -> Path:
        return self.root / MANIFEST

    def _load_manifest(self) -> dict[str, dict]:
        if self._manifest is None:
            entries: dict[str, dict] = {}
            problems = []
            path = self.manifest_path
            text = path.read_bytes().decode(errors="replace") if path.is_file() else ""
            lines = text.split("\n")
            for n, line in enumerate(lines, 1):
                if not line.strip():
                    continue
                try:
                    e = json.loads(line)
                    ok = (
                        isinstance(e, dict)
                        and isinstance(e.get("case_id"), str)
                        and isinstance(e.get("sha256"), str)
                    )
                except json.JSONDecodeError:
                    ok = False
                if not ok:
                    # the last line may be torn by a kill while it was appended
                    torn = n == len(lines) and not text.endswith("\n")
                    problems.append(
                        f"{path}: line {n} is not a manifest entry"
                        + (" (torn by an interrupted commit)" if torn else "")
                    )
                    continue
                entries[e["case_id"]] = e  # the last line of a case wins (it was recommitted)
            self._manifest, self._manifest_problems = entries, problems
        return self._manifest

    def _compact_manifest(self) -> None:
        """Rewrite the manifest with one valid line per case (drops a torn last line)."""
        entries = self._load_manifest()
        if not self._manifest_problems and self.manifest_path.is_file():
            return
        text = "".join(json.dumps(e, sort_keys=True) + "\n" for e in entries.values())
        _atomic_write_bytes(self.manifest_path, text.encode())
        self._manifest_problems = []

    def _append_manifest(self, entries: list[dict]) -> None:
        """Append one line per entry, durable when this returns (one write, one flush)."""
        text = "".join(json.dumps(e, sort_keys=True) + "\n" for e in entries).encode()
        path = self.manifest_path
        new = not path.exists()
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
        try:
            _write_all(fd, text)
            os.fsync(fd)
        finally:
            os.close(fd)
        if new:
            _fsync_dir(self.root)
        manifest = self._load_manifest()
        for e in entries:
            manifest[e["case_id"]] = e

    # -- cases ---------------------------------------------------------------------------
    def case_path(self, case_id: str) -> Path:
        return self.cases_dir / f"{case_id}.npz"

    def commit_case(self, case_id: str, row: dict, arrays: dict[str, np.ndarray]) -> None:
        """Write one case atomically (arrays and row together in one file) and record it."""
        self.commit_encoded(case_id, encode_case(row, arrays))

    def commit_encoded(self, case_id: str, data: bytes) -> None:
        """Commit a case file built by :func:`encode_case` and record its checksum
        (:meth:`commit_many` of one case)."""
        self.commit_many([(case_id, data)])

    def commit_many(self, cases: Sequence[tuple[str, bytes | StagedCase]]) -> None:
        """Commit case files built by :func:`encode_case` as one group, and record their
        checksums.

        Each file is written under a temporary name (or was, by :func:`stage_case`) and
        flushed to disk, then the manifest lines of all of them are appended with one flush,
        then every file takes its name and the directory is flushed once. The manifest line of
        a case is durable before its file takes its name, so every case file in place has its
        line; a kill in between leaves lines without their files, and those cases are computed
        again. Whatever the moment of a kill, each case of the group is whole or absent: a file
        in place holds exactly the bytes whose checksum its line records. If the commit fails,
        the temporary files of the group, staged ones included, are removed.

        Parameters
        ----------
        cases : sequence of (str, bytes or StagedCase)
            ``(case_id, file bytes)``, or ``(case_id, staged file)`` of :func:`stage_case`
            in this run's cases directory; ids must be distinct.

        Raises
        ------
        ValueError
            If an id repeats, or a staged file is not in the cases directory or not of its
            recorded size (nothing of the group is committed then).
        """
        if not cases:
            return
        ids = [cid for cid, _ in cases]
        if len(set(ids)) != len(ids):
            raise ValueError(f"commit_many: repeated case ids {sorted(ids)[:5]}")
        _mkdir(self.cases_dir)
        cases_dir = str(self.cases_dir)
        # the staged files are the group's too: a failed commit removes them as its own
        # (those in the cases directory: a file elsewhere was never the store's)
        tmps: list[str] = [
            d.path
            for _, d in cases
            if isinstance(d, StagedCase) and os.path.dirname(d.path) == cases_dir
        ]
        tmps_of: list[str] = []
        entries: list[dict] = []
        keys: list[tuple[int, int, int]] = []
        try:
            # written (or opened) and flushed a slice at a time: a bounded number of open files
            for start in range(0, len(cases), _OPEN_FILES):
                fds: list[int] = []
                try:
                    for cid, data in cases[start : start + _OPEN_FILES]:
                        if isinstance(data, StagedCase):
                            fds.append(_open_staged(cases_dir, cid, data))
                            tmp, digest, size = data
                        else:
                            tmp, fd = _create_temporary(cases_dir, cid)
                            tmps.append(tmp)
                            fds.append(fd)
                            _write_all(fd, data)
                            digest, size = _sha256(data), len(data)
                        tmps_of.append(tmp)
                        entries.append({"case_id": cid, "sha256": digest, "size": size})
                    _fsync_all(fds)
                    # the key of the checksum cache: a rename changes neither inode nor mtime
                    for fd in fds:
                        st = os.fstat(fd)
                        keys.append((st.st_ino, st.st_size, st.st_mtime_ns))
                finally:
                    for fd in fds:
                        os.close(fd)
            self._append_manifest(entries)
            for tmp, cid in zip(tmps_of, ids, strict=True):
                os.replace(tmp, self.case_path(cid))
            tmps = []
        except BaseException:
            for tmp in tmps:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
            raise
        _fsync_dir(self.cases_dir)
        for e, key in zip(entries, keys, strict=True):
            self._hashes[e["case_id"]] = (key, e["sha256"])

    def _file_sha(self, case_id: str, path: Path) -> tuple[str, bytes | None]:
        st = path.stat()
        key = (st.st_ino, st.st_size, st.st_mtime_ns)
        cached = self._hashes.get(case_id)
        if cached is not None and cached[0] == key:
            return cached[1], None
        data = path.read_bytes()
        digest = _sha256(data)
        self._hashes[case_id] = (key, digest)
        return digest, data

    def case_problem(self, case_id: str) -> str | None:
        """What is wrong with a case file (one line naming it), or None if it verifies."""
        path = self.case_path(case_id)
        if not path.is_file():
            return f"{path}: missing"
        entry = self._load_manifest().get(case_id)
        digest, data = self._file_sha(case_id, path)
        if entry is not None and entry["sha256"] == digest:
            return None
        data = path.read_bytes() if data is None else data
        try:
            row, _ = decode_case(data)
        except ValueError as exc:
            return f"{path}: {exc}"
        if row["case_id"] != case_id:
            return (
                f"{path}: holds case {row['case_id']!r}, not {case_id!r} (another case's "
                "file was copied over it)"
            )
        if entry is None:
            return (
                f"{path}: not recorded in {MANIFEST} (its commit was interrupted, or the "
                "file comes from elsewhere)"
            )
        return f"{path}: does not match the checksum recorded when it was committed"

    def case_checksums(self) -> dict[str, str]:
        """``{case_id: sha256}`` of the committed cases whose file verifies."""
        out = {}
        if not self.cases_dir.is_dir():
            return out
        manifest = self._load_manifest()
        for p in sorted(self.cases_dir.glob("*.npz")):
            cid = p.stem
            entry = manifest.get(cid)
            if entry is None:
                continue
            if self._file_sha(cid, p)[0] == entry["sha256"]:
                out[cid] = entry["sha256"]
        return out

    def completed(self) -> set[str]:
        """Ids of the committed cases whose file has the checksum recorded in the manifest."""
        return set(self.case_checksums())

    def corrupt(self) -> dict[str, str]:
        """``{case_id: problem}`` of every case file that does not verify."""
        if not self.cases_dir.is_dir():
            return {}
        good = self.completed()
        return {
            p.stem: self.case_problem(p.stem) or ""
            for p in sorted(self.cases_dir.glob("*.npz"))
            if p.stem not in good
        }

    def count_committed(self) -> int:
        """Committed cases by the manifest (no checksums computed: cheap, for messages)."""
        manifest = self._load_manifest()
        if not self.cases_dir.is_dir():
            return 0
        return sum(1 for p in self.cases_dir.glob("*.npz") if p.stem in manifest)

    def load_case(self, case_id: str, *, arrays: bool = True) -> tuple[dict, dict[str, np.ndarray]]:
        """``(row, arrays)`` of a committed case.

        Parameters
        ----------
        case_id : str
            The case.
        arrays : bool
            Read the arrays too; if false, only the row (a fraction of the time), with
            ``arrays`` ``{}``. The whole file is verified either way.

        Raises
        ------
        KeyError
            If the case was not committed.
        CorruptRunError
            If its file does not verify (the message names the file and the problem).
        """
        path = self.case_path(case_id)
        if not path.is_file():
            raise KeyError(case_id)
        problem = self.case_problem(case_id)
        if problem is not None:
            raise CorruptRunError(problem)
        try:
            row, got = decode_case(path.read_bytes(), arrays=arrays)
        except ValueError as exc:
            raise CorruptRunError(f"{path}: {exc}") from None
        if row["case_id"] != case_id:  # a manifest edited to match the wrong file
            raise CorruptRunError(f"{path}: holds case {row['case_id']!r}, not {case_id!r}")
        return row, got

    def rows(self) -> list[dict]:
        """Rows of every verified case, sorted by (model, delta, qdot0, gamma)."""
        rows = [self.load_case(cid, arrays=False)[0] for cid in self.completed()]
        rows.sort(
            key=lambda r: (
                json.dumps(r.get("model", {}), sort_keys=True),
                r["delta"],
                -r["qdot0"],
                r["gamma"],
            )
        )
        return rows

    # -- what the analysis was derived from ----------------------------------------------
    def forget_derived(self) -> None:
        """Drop the record of the analysis (before the analysis files are rewritten)."""
        path = self.root / DERIVED
        if path.exists():
            path.unlink()
            _fsync_dir(self.root)

    def record_derived(self) -> Path:
        """Record the checksums of the cases and of the analysis files derived from them."""
        files = {}
        for name in DERIVED_FILES:
            p = self.root / name
            if p.is_file():
                files[name] = _sha256(p.read_bytes())
        return self.write_json(DERIVED, {"cases": self.case_checksums(), "files": files})

    def derived_problems(self) -> list[str]:
        """Analysis files that are garbage, changed, or stale for the cases now stored."""
        present = [n for n in DERIVED_FILES if (self.root / n).is_file()]
        if not present:
            return []
        rec = self.read_json(DERIVED)
        if (
            not isinstance(rec, dict)
            or not isinstance(rec.get("files"), dict)
            or not isinstance(rec.get("cases"), dict)
        ):
            names = ", ".join(str(self.root / n) for n in present)
            why = "has no record" if rec is None else f"{self.root / DERIVED} is not a record"
            return [
                f"{names}: {why} of the cases they were derived from (the analysis did "
                "not finish); resume the run to redo it"
            ]
        problems = []
        for name in present:
            p = self.root / name
            if rec["files"].get(name) != _sha256(p.read_bytes()):
                problems.append(f"{p}: changed since the analysis wrote it")
        now, then = self.case_checksums(), rec["cases"]
        gone = sorted(set(then) - set(now))
        changed = sorted(c for c in set(then) & set(now) if then[c] != now[c])
        added = sorted(set(now) - set(then))
        if gone or changed or added:
            what = [
                f"{label} {', '.join(ids[:3])}"
                + (f" and {len(ids) - 3} more" if len(ids) > 3 else "")
                for label, ids in (("gone:", gone), ("changed:", changed), ("new:", added))
                if ids
            ]
            names = ", ".join(
                str(self.root / n)
                for n in present
                if n in ("results.csv", "fits.json", "certificates.json")
            )
            problems.append(
                f"{names or self.root / DERIVED}: stale, the cases they were "
                f"derived from changed ({'; '.join(what)}); resume the run to "
                "redo the analysis"
            )
        return problems

    def problems(self) -> list[str]:
        """Every problem :meth:`verify` would raise for, one line each."""
        self._load_manifest()
        out = list(self._manifest_problems)
        out += [p for p in self.corrupt().values() if p]
        for name in ("provenance.json", "fits.json", "certificates.json", "recovery.json", DERIVED):
            try:
                self.read_json(name)
            except CorruptRunError as exc:
                out.append(str(exc))
        for name in ("closed_loop.npz", "lqr.npz"):
            try:
                self.read_arrays(name)
            except CorruptRunError as exc:
                out.append(str(exc))
        if not any(p.startswith(str(self.root / DERIVED)) for p in out):
            out += self.derived_problems()
        return out

    def verify(self) -> None:
        """Check every case and analysis file of the run against what was committed.

        Raises
        ------
        CorruptRunError
            On the first problem found, one line naming the file (and how many more there
            are), e.g. a truncated case, another case's file copied over one, garbage JSON,
            or fits derived from cases that have changed since.
        """
        found = self.problems()
        if found:
            n = len(found) - 1
            more = f" (and {n} more problem{'s' if n > 1 else ''})" if n else ""
            raise CorruptRunError(found[0] + more)

    def write_table(self, rows: Iterable[dict], extra_columns: Iterable[str] = ()) -> Path:
        """``results.csv``: one row per case."""
        cols = list(COLUMNS) + list(extra_columns)
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        for r in rows:
            flat = dict(r)
            for k, v in (r.get("model") or {}).items():
                flat[f"model.{k}"] = v
            w.writerow({k: ("" if flat.get(k) is None else flat.get(k)) for k in cols})
        return self.write_text("results.csv", buf.getvalue())
