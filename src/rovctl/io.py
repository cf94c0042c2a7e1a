"""Reading configuration and writing results atomically.

Results are written to a temporary file beside the target and renamed into place, so a crash or a
bad input never leaves a half-written file and never destroys an earlier result.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import math
import os
import signal
import tempfile
import threading
import warnings
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

try:  # Ryu (shortest round-trip digits) in compiled code: ≈ 20× Python's repr (benchmarks/bench_io.py)
    import orjson as _orjson
except ModuleNotFoundError:  # pragma: no cover - the plain-Python path of write_csv gives the same values
    _orjson = None

from .errors import InputError

__all__ = [
    "read_toml",
    "atomic_write",
    "write_json",
    "write_text",
    "write_csv",
    "read_csv_table",
    "to_jsonable",
    "dump_toml",
    "check_output_dir",
    "check_output_file",
    "check_input_file",
]


#: longest file or folder name an output may have: the file system allows 255 bytes, and results are
#: staged under the name with a prefix and a suffix of 25 characters
MAX_NAME = 200


def _nearest_existing(path: Path, key) -> Path:
    """``path`` itself or its closest ancestor that exists (a symbolic link counts, broken or not)."""
    p = path.absolute()
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    if p.is_symlink() and not p.exists():
        raise InputError(f"{str(p)!r} is a broken symbolic link (or a loop of them)", path, key)
    return p


def _probe_writable(folder: Path, path: Path, key: str) -> None:
    """Raise unless a file can be created in the existing folder ``folder`` (a real probe: root
    passes every ``os.access`` check, but not a read-only file system)."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".rovctl-probe.", dir=folder)
    except OSError as exc:
        raise InputError(f"cannot write there ({exc.strerror or exc})", path, key) from None
    os.close(fd)
    os.unlink(tmp)


def _os_guard(fn):
    """An operating-system refusal while checking a path (a name too long, a loop of links) is
    bad input, said in one line, not a traceback."""
    def checked(path, *args, **kwargs):
        try:
            return fn(path, *args, **kwargs)
        except OSError as exc:
            key = kwargs.get("key", args[0] if args else None)
            raise InputError(f"unusable path ({exc.strerror or exc})", str(path)[:200], key) from None
    checked.__doc__, checked.__name__ = fn.__doc__, fn.__name__
    return checked


@_os_guard
def check_output_dir(path, key: str = "--out") -> Path:
    """Check, before any work, that ``path`` can be (or already is) a writable output folder.

    Nothing is created. Raises :class:`InputError` naming the path and ``key`` when ``path`` is an
    existing file, lies below a file, is a broken link, or cannot be written to.
    """
    path = Path(path)
    if any(len(part) > MAX_NAME for part in path.parts):  # staged as ".NAME.staging-XXXXXXXX" beside it
        raise InputError(f"a name in the path is longer than {MAX_NAME} characters", str(path)[:200] + "…", key)
    if os.path.lexists(path) and not path.is_dir():
        raise InputError("exists and is not a folder", path, key)
    base = _nearest_existing(path, key)
    if not base.is_dir():
        raise InputError(f"lies below {str(base)!r}, which is a file, not a folder", path, key)
    _probe_writable(base, path, key)
    return path


@_os_guard
def check_output_file(path, key: str) -> Path:
    """Check, before any work, that the file ``path`` can be written (atomically, beside itself):
    a new name, or an existing regular file — never a folder, a device, a FIFO or a symbolic link,
    which the atomic rename would replace by a plain file."""
    path = Path(path)
    if path.is_dir():
        raise InputError("is a folder, expected a file name", path, key)
    if os.path.lexists(path) and (path.is_symlink() or not path.is_file()):
        raise InputError("is not a regular file (a device, a FIFO or a link); name a plain file", path, key)
    base = _nearest_existing(path.parent, key)
    if not base.is_dir():
        raise InputError(f"lies below {str(base)!r}, which is a file, not a folder", path, key)
    _probe_writable(base, path, key)
    return path


@_os_guard
def check_input_file(path, key: str | None = None) -> Path:
    """An existing, readable regular file, or :class:`InputError` saying which of those it is not."""
    path = Path(path)
    if path.is_dir():
        raise InputError("is a folder, expected a file", path, key)
    if path.is_symlink() and not path.exists():
        raise InputError("is a broken symbolic link (or a loop of them)", path, key)
    if not path.exists():
        raise InputError("file not found", path, key)
    if not path.is_file():
        raise InputError("is not a regular file", path, key)
    if not os.access(path, os.R_OK):
        raise InputError("cannot be read (permission denied)", path, key)
    return path


#: parsed TOML texts by their digest: a campaign loads the same scenario, model and MPC files once per run, in
#: the parent (validation) and in every worker — parsing them was half of a scenario's load
_TOML_CACHE: dict = {}
_TOML_CACHE_SIZE = 64


def read_toml(path) -> dict:
    """Read a TOML file, raising :class:`InputError` with the file name on any problem.

    A text parsed before in this process (the same bytes: a BLAKE2 digest, so an edited file is parsed
    again however quickly it changed) is not parsed again: the caller gets a deep copy of its tables."""
    return read_toml_digest(path)[0]


def file_digest(path) -> bytes:
    """The digest :func:`read_toml_digest` gives a file's bytes (BLAKE2b, 16 bytes); OSError if unreadable."""
    return hashlib.blake2b(Path(path).read_bytes(), digest_size=16).digest()


def read_toml_digest(path) -> tuple[dict, bytes]:
    """:func:`read_toml`, and the digest of the bytes it parsed (:func:`file_digest`): a caller that keeps
    what it derived from the file can tell later whether the file still holds the same text."""
    path = check_input_file(path)
    raw = path.read_bytes()
    key = hashlib.blake2b(raw, digest_size=16).digest()
    if key in _TOML_CACHE:
        return _copy_tables(_TOML_CACHE[key]), key
    try:
        # utf-8-sig: a byte-order mark (which some editors write) is not part of the TOML
        data = tomllib.loads(raw.decode("utf-8-sig"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML ({exc})", path) from None
    except RecursionError:
        raise InputError("not valid TOML here (arrays or tables nested too deeply)", path) from None
    except UnicodeDecodeError:
        raise InputError("not a text file", path) from None
    if len(_TOML_CACHE) >= _TOML_CACHE_SIZE:
        _TOML_CACHE.pop(next(iter(_TOML_CACHE)))  # the oldest entry
    _TOML_CACHE[key] = _copy_tables(data)
    return data, key


def _copy_tables(v):
    """A copy of parsed TOML: its tables and arrays new, the values (str, numbers, bool, dates: all immutable)
    shared — what ``copy.deepcopy`` gives, in a fifth of its time."""
    if isinstance(v, dict):
        return {k: _copy_tables(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_copy_tables(x) for x in v]
    return v


@contextlib.contextmanager
def atomic_write(path, mode: str = "w", **kwargs):
    """Open a temporary file beside ``path``; rename it onto ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; results are ordinary readable files
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def to_jsonable(obj):
    """Convert numpy scalars/arrays (and NaN/inf, as ``null``) into plain JSON types."""
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path, data, indent: int = 2) -> Path:
    """Write ``data`` as JSON atomically (NaN and inf become ``null``)."""
    with atomic_write(path) as fh:
        json.dump(to_jsonable(data), fh, indent=indent)
        fh.write("\n")
    return Path(path)


def write_text(path, text: str) -> Path:
    """Write text atomically."""
    with atomic_write(path) as fh:
        fh.write(text)
    return Path(path)


#: values per block of :func:`write_csv`: the text of one block (≈ 20 bytes a value) is all the
#: writer holds besides the array
_CSV_WRITE_BLOCK = 1 << 19

def _exact_block(block: np.ndarray) -> bytes:
    """CSV rows of a C-contiguous float64 block, each value in the shortest form that reads back as
    the same float64 (``0.1``, ``1e-7``, ``0.00001``, ``-0.0``, ``nan``, ``inf``, ``-inf``).

    orjson formats the values (the shortest round-trip digits, its own choice of notation: ``0.00001``
    and ``1e-7`` where ``repr`` writes ``1e-05`` and ``1e-07``) as one flat JSON array, ``[a,b,c,d]``;
    every m-th comma then becomes the newline, in place — a flat array and a byte per row changed, where
    the rows as nested arrays (``[[a,b],[c,d]]``) needed ``bytes.replace`` of ``"],["`` by ``"\n"`` over
    the whole text, which took longer than the formatting (the thesis log's 97 594 × 106 values in 20
    blocks: 0.78 s of replace against 0.66 s of orjson; all its blocks now take 1.56 s against 2.28 s,
    medians of 5 alternated in one process, load ≈ 2.8). JSON has neither NaN nor ±∞ (orjson writes
    ``null``): a NaN or +∞ is formatted as ``0.5``, a −∞ as ``-0.5``, and their bytes are overwritten
    with ``nan``, ``inf``, ``-inf``, found by the value's index among the commas. So every block of a table
    is written in the one notation, whatever it holds and wherever the table is cut into blocks (or
    shares of :func:`_write_rows_parallel`). ``repr``'s notation is only the fallback without orjson.
    """
    if block.shape[0] == 0:
        return b""
    if _orjson is None or block.size == 0:
        return ("\n".join([",".join(map(repr, row)) for row in block.tolist()]) + "\n").encode()
    m = block.shape[1]
    words = {}
    if not np.isfinite(block).all():
        words = {b"nan": np.isnan(block), b"inf": block == np.inf, b"-inf": block == -np.inf}
        block = np.where(words[b"-inf"], -0.5, np.where(np.isfinite(block), block, 0.5))
    text = np.frombuffer(_orjson.dumps(block.ravel(), option=_orjson.OPT_SERIALIZE_NUMPY), np.uint8).copy()
    commas = np.flatnonzero(text == _COMMA)
    for word, where in words.items():
        k = np.flatnonzero(where.ravel())  # value k starts after comma k − 1 (the first after the "[")
        if k.size:
            start = commas[np.maximum(k - 1, 0)] + 1 if commas.size else np.ones(k.size, np.intp)
            start[k == 0] = 1
            for i, c in enumerate(word):
                text[start + i] = c
    text[commas[m - 1::m]] = _NEWLINE
    text[-1] = _NEWLINE  # the closing "]"
    return text[1:].tobytes()


_COMMA, _NEWLINE = ord(","), ord("\n")


def _printf_block(block: np.ndarray, fmt: str) -> bytes:
    if block.shape[0] == 0:
        return b""
    row = ",".join([fmt] * block.shape[1])
    return ("\n".join([row % tuple(r) for r in block.tolist()]) + "\n").encode()


def write_csv(path, columns: Sequence[str], data, fmt: str | None = None) -> Path:
    """Write a labelled table atomically (a temporary file renamed into place).

    Every value is written with the fewest digits that read back as the same float64 (``repr``'s
    digits in orjson's notation: ``0.1``, ``0.00001``, ``1e-7``, ``0.30000000000000004``; one notation
    for the whole table, :func:`_exact_block`), so :func:`read_csv_table`,
    ``np.loadtxt`` or pandas give back the array bit for bit — a log replays to the states it
    logged. NaN is written ``nan``, ±∞ ``inf`` / ``-inf`` (numpy and pandas read both). The rows
    are formatted in blocks (:data:`_CSV_WRITE_BLOCK` values), so memory beyond the array stays
    bounded. A large table (≥ :data:`_CSV_PARALLEL_VALUES` values) is formatted and written by this
    process and forked copies of it at once, in a ring of chunks (:func:`_write_rows_parallel`): the
    same bytes, whatever the number of processes.

    Parameters
    ----------
    path : path-like
        Target file.
    columns : sequence of str
        Column names, the header row.
    data : array_like, shape (n_rows, n_columns)
        Values.
    fmt : str, optional
        A printf format for every value (e.g. ``"%.12g"``) instead of the exact digits: for a table
        meant for a person, or a log deliberately rounded.
    """
    arr = np.ascontiguousarray(data, dtype=float)
    if arr.ndim == 1:
        arr = arr.reshape(-1, len(columns))
    if arr.shape[1] != len(columns):
        raise ValueError(f"{len(columns)} columns named but data has {arr.shape[1]}")
    with atomic_write(path, "wb") as fh:
        fh.write((",".join(columns) + "\n").encode())
        if arr.size >= _CSV_PARALLEL_VALUES and _write_processes() > 1:
            _write_rows_parallel(fh, arr, fmt, _write_processes())
        else:
            _write_rows(fh, arr, fmt)
    return Path(path)


#: values from which :func:`write_csv` formats the rows in several processes. Measured here (2 cores, load ≈ 3,
#: median of 7, one process against the ring of two, 2026-12-17): 2.6 e5 values 31 against 34 ms, 1.0 e6 105 against
#: 136 ms (the fork and the ring's hand-overs cost what the second core saves), 2.5 e6 312 against 299 ms, the
#: thesis log's 1.0 e7 1.23 against 0.89 s (the fsync stays serial)
_CSV_PARALLEL_VALUES = 1 << 21


def _write_processes() -> int:
    """How many processes may format one table: the cores this process may run on, at most 4; 1 where
    there is no ``fork``."""
    if not hasattr(os, "fork"):
        return 1
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(cores, 4))


def _rows_text(block: np.ndarray, fmt: str | None) -> bytes:
    """The CSV text of a block of rows: the exact digits, or ``fmt``."""
    return _exact_block(block) if fmt is None else _printf_block(block, fmt)


def _write_rows(fh, arr: np.ndarray, fmt: str | None) -> None:
    """The CSV rows of ``arr`` (n, m) into the binary file ``fh``, a block of :data:`_CSV_WRITE_BLOCK` values at a time."""
    rows = max(1, _CSV_WRITE_BLOCK // max(arr.shape[1], 1))
    for a in range(0, arr.shape[0], rows):
        fh.write(_rows_text(arr[a:a + rows], fmt))


def _write_rows_parallel(fh, arr: np.ndarray, fmt: str | None, processes: int) -> None:
    """:func:`_write_rows` by ``processes`` processes at once, this one and forked children, in a ring.

    The rows are cut into chunks of about :data:`_CSV_WRITE_BLOCK` values, as many as a multiple of the
    process count; process j formats chunks j, j + P, j + 2P, … . A chunk's text goes straight to its place
    in the file (``os.pwrite``) once the end of the chunk before it is known: each process passes the file
    offset after its chunk to the next one through a pipe (j → j + 1, the last back to this process, which
    so learns where the table ends). The bytes are written once — no share file, no copy of one into the
    other (the 2-process thesis log: ≈ 0.15 s of ``copy_file_range`` less) — no process is ever more than
    one chunk ahead of the ring, and memory beyond the array is one chunk's text per process.

    A child that fails or dies breaks the ring: whoever reads from it sees the end of its pipe (or, writing
    to it, a broken pipe) and leaves, down to this process, which then stops the children and writes every
    row itself — the same bytes whatever happens to the children. An interrupted writer stops its children.
    The children only format and write (orjson, numpy's elementwise loops, ``pwrite``) and leave with
    ``os._exit``: they run no Python cleanup, no atexit handler and no thread of the parent.
    """
    fh.flush()
    fd, start, n = fh.fileno(), fh.tell(), arr.shape[0]
    per = max(1, _CSV_WRITE_BLOCK // max(arr.shape[1], 1))
    chunks = -(-max(-(-n // per), 1) // processes) * processes
    cuts = np.linspace(0, n, chunks + 1).astype(int).tolist()
    pipes, children, end = [], [], None
    with _RING_LOCK:  # one ring at a time per process: another thread's ring must not inherit this one's pipes
        try:
            for _ in range(processes):  # pipe j: process j → process j + 1 (mod P)
                pipes.append(os.pipe())
            for j in range(1, processes):
                if not _fork_ring_child(children, fd, arr, fmt, cuts, j, processes, pipes, start):
                    break  # no fork (no memory, no process left): this process writes every row
            else:
                _close_pipes(pipes, keep=(pipes[-1][0], pipes[0][1]))
                with contextlib.suppress(BrokenPipeError):  # a child left: the ring is broken
                    end = _ring_share(fd, arr, fmt, cuts, 0, processes, pipes[-1][0], pipes[0][1], start)
            if end is None:  # write every row here
                _stop_children(children)
                os.ftruncate(fd, start)
                fh.seek(start)
                _write_rows(fh, arr, fmt)
            else:
                while children:
                    os.waitpid(children[0], 0)
                    children.pop(0)
                fh.seek(end)  # the writer takes up the table's end (pwrite moves no file position)
        finally:
            _stop_children(children)
            _close_pipes(pipes, keep=())


#: held while a ring of :func:`_write_rows_parallel` runs
_RING_LOCK = threading.Lock()


def _fork_ring_child(children: list, fd: int, arr: np.ndarray, fmt: str | None, cuts: list, j: int, processes: int,
                     pipes: list, start: int) -> bool:
    """Fork process ``j`` of the ring (its pid appended to ``children``); False if the fork failed. SIGINT and
    SIGTERM are blocked across the fork, so that an interrupt cannot reach the child before it is inside its
    ``try`` (where it would run the caller's code on) nor the parent before it has recorded the child; the child
    dies of SIGTERM at once (the default action, whatever handler the caller set)."""
    blocked = {signal.SIGINT, signal.SIGTERM}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, blocked) if hasattr(signal, "pthread_sigmask") else None
    try:
        try:
            pid = os.fork()
        except OSError:
            return False
        if pid == 0:  # the child: its chunks of the ring, then leave at once
            code = 1
            try:
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                if mask is not None:
                    signal.pthread_sigmask(signal.SIG_SETMASK, mask)
                _close_pipes(pipes, keep=(pipes[j - 1][0], pipes[j][1]))
                _ring_share(fd, arr, fmt, cuts, j, processes, pipes[j - 1][0], pipes[j][1], start)
                code = 0
            finally:
                os._exit(code)
        children.append(pid)
        return True
    finally:
        if mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def _ring_share(fd: int, arr: np.ndarray, fmt: str | None, cuts: list, j: int, processes: int, prev: int,
                nxt: int, start: int) -> int | None:
    """Process ``j``'s chunks of :func:`_write_rows_parallel`'s ring: each formatted, then written at the
    offset read from ``prev`` (``start`` for the first chunk), the offset after it passed on to ``nxt``.
    Returns, for j = 0, the offset after the last chunk (the table's end), read from ``prev``; None where
    the ring broke (the end of ``prev``: a process before this one left)."""
    for c in range(j, len(cuts) - 1, processes):
        text = _rows_text(arr[cuts[c]:cuts[c + 1]], fmt)
        at = start if c == 0 else _read_offset(prev)
        if at is None:
            return None
        done = 0
        while done < len(text):
            done += os.pwrite(fd, memoryview(text)[done:], at + done)
        os.write(nxt, (at + len(text)).to_bytes(8, "little"))  # ≤ PIPE_BUF bytes: one atomic write
    return _read_offset(prev) if j == 0 else None


def _read_offset(r: int) -> int | None:
    """The next file offset from the ring's pipe ``r``; None at its end (its writer left)."""
    data = b""
    while len(data) < 8:
        part = os.read(r, 8 - len(data))
        if not part:
            return None
        data += part
    return int.from_bytes(data, "little")


def _close_pipes(pipes: list, keep: tuple) -> None:
    """Close every end of ``pipes`` but those in ``keep`` (each closed once: a closed end is set to -1)."""
    for i, ends in enumerate(pipes):
        pipes[i] = tuple(e if e in keep or e < 0 else _closed(e) for e in ends)


def _closed(fd: int) -> int:
    with contextlib.suppress(OSError):
        os.close(fd)
    return -1


def _stop_children(children: list) -> None:
    """Kill and reap the forked writers left, each taken off ``children`` once reaped (never signalled twice)."""
    while children:
        pid = children[-1]
        with contextlib.suppress(OSError):
            os.kill(pid, 9)
        with contextlib.suppress(OSError):
            os.waitpid(pid, 0)
        children.pop()


def _csv_rows(path: Path):
    """(file line number, row) of the non-blank rows of a CSV file, streamed."""
    try:
        # utf-8-sig: a spreadsheet's byte-order mark must not become part of the first column name
        with path.open(newline="", encoding="utf-8-sig") as fh:
            for i, r in enumerate(csv.reader(fh), start=1):
                if "\0" in "".join(r):
                    raise InputError("not a text CSV file (it holds NUL bytes)", path, f"row {i}")
                if any(c.strip() for c in r):
                    yield i, r
    except UnicodeDecodeError:
        raise InputError("not a text CSV file", path) from None
    except csv.Error as exc:
        raise InputError(f"not a CSV file ({exc})", path) from None


#: rows per block of the row-by-row reader (memory ∝ the file, never more than one block extra)
_CSV_BLOCK = 8192


def read_csv_table(path) -> tuple[list[str], np.ndarray]:
    """Read a numeric CSV with a header row.

    The file is read in bounded memory: numpy's C parser first (the array and nothing else), and
    only if that fails a streamed row-by-row pass that finds the first bad row. An empty cell is NaN
    (callers decide whether a column may hold one); a UTF-8 byte-order mark is ignored.

    Returns
    -------
    columns : list of str
    data : ndarray, shape (n_rows, n_columns)

    Raises
    ------
    InputError
        The file is missing, a folder, empty, not CSV, has a ragged or non-numeric row; the message
        names the row (the file's line number, 1-based; the header is the first non-blank line) and
        the column.
    """
    path = check_input_file(path)
    rows = _csv_rows(path)
    try:
        header_line, first = next(rows)
    except StopIteration:
        raise InputError("empty file, expected a header row and data rows", path) from None
    hkey = f"row {header_line}"
    header = [c.strip() for c in first]
    if len(header) < 2 or any(not c for c in header):
        raise InputError("not a CSV file with a header row of column names", path, hkey)
    if len(set(header)) != len(header):
        dup = sorted({c for c in header if header.count(c) > 1})
        raise InputError(f"duplicate column(s) {', '.join(dup)}", path, hkey)
    try:
        float(header[0])
        raise InputError("the first row must be a header of column names, found numbers", path, hkey)
    except ValueError:
        pass
    try:  # fast path: numpy's C parser; any problem falls through to the row-by-row check
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # loadtxt warns (not raises) on a file without data rows
            data = np.loadtxt(path, delimiter=",", skiprows=header_line, comments=None, quotechar='"',
                              encoding="utf-8-sig", ndmin=2, dtype=float)
        if data.shape[0] > 0 and data.shape[1] == len(header):
            return header, data
    except (ValueError, UserWarning, UnicodeDecodeError):
        pass
    blocks, block, k = [], np.empty((_CSV_BLOCK, len(header))), 0
    for line, row in rows:
        if len(row) != len(header):
            raise InputError(f"has {len(row)} fields, the header has {len(header)}", path, f"row {line}")
        try:
            block[k] = [float(cell) if cell.strip() != "" else np.nan for cell in row]
        except ValueError:
            for j, cell in enumerate(row):
                try:
                    float(cell) if cell.strip() != "" else None
                except ValueError:
                    raise InputError(f"column {header[j]!r} holds {cell[:40]!r}, not a number", path,
                                     f"row {line}") from None
        k += 1
        if k == _CSV_BLOCK:
            blocks.append(block)
            block, k = np.empty((_CSV_BLOCK, len(header))), 0
    blocks.append(block[:k])
    data = np.concatenate(blocks) if len(blocks) > 1 else blocks[0]
    if data.shape[0] == 0:
        raise InputError("no data rows after the header", path)
    return header, data


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return repr(f)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, Path):
        return json.dumps(str(v))
    if isinstance(v, np.ndarray):
        return _toml_value(v.tolist())
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_toml(data: Mapping, _prefix: str = "") -> str:
    """Serialise nested dicts (and lists of dicts, as arrays of tables) to TOML text."""
    lines: list[str] = []
    tables: list[tuple[str, Mapping]] = []
    arrays: list[tuple[str, list]] = []
    for k, v in data.items():
        if isinstance(v, Mapping):
            tables.append((k, v))
        elif isinstance(v, (list, tuple)) and v and all(isinstance(x, Mapping) for x in v):
            arrays.append((k, list(v)))
        elif v is None:
            continue
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v in tables:
        name = f"{_prefix}{k}"
        lines.append("")
        lines.append(f"[{name}]")
        lines.append(dump_toml(v, _prefix=f"{name}.").strip("\n"))
    for k, items in arrays:
        name = f"{_prefix}{k}"
        for item in items:
            lines.append("")
            lines.append(f"[[{name}]]")
            lines.append(dump_toml(item, _prefix=f"{name}.").strip("\n"))
    return "\n".join(l for l in lines if l is not None).strip("\n") + "\n"


def iter_nonempty(values: Iterable[str]) -> list[str]:
    """Split helper for comma-separated CLI lists."""
    return [v.strip() for v in values if v.strip()]
