"""C code generation and compiled-code caching for CasADi Functions.

:func:`generate` writes ``<name>.c`` and ``<name>.h`` for a list of Functions (the embedded-user
path); :func:`compile_functions` compiles them to a shared library cached by a hash of the C source
and the compiler flags, and loads them back with ``ca.external``; :class:`NativeFunction` calls a
compiled function through ctypes with preallocated buffers, for the sub-10-µs calls that a Python
loop needs; :func:`chunk_loop` compiles a closed loop's period step with a C loop over a chunk of samples
around it (the compiled engine, :mod:`rovctl.mission.compiled`).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Sequence

import casadi as ca
import numpy as np

from ..errors import InputError

__all__ = [
    "CFLAGS",
    "generate",
    "compile_c",
    "compile_functions",
    "cache_dir",
    "NativeFunction",
    "cached_native",
    "compile_seconds",
    "write_model_code",
    "compile_with_solver",
    "check_code_name",
    "LOOP_CFLAGS",
    "loop_cflags",
    "chunk_loop",
]

#: flags the generated code must compile with (issue #2)
CFLAGS = ("-std=c99", "-Wall", "-Werror", "-O2", "-shared", "-fPIC")

#: flags of the compiled closed loops (:func:`chunk_loop`). ISO C99 mode keeps GCC from contracting a·b + c
#: into an FMA (``-ffp-contract=off``) and nothing here reassociates, so the arithmetic is the generated C's
#: own, operation for operation, as with ``compile_functions``' flags. ``-fvisibility=hidden``: only the
#: loop's two entry points are exported, so CasADi's helpers (``casadi_fmin``, ``casadi_hypot``, …) and the
#: step itself are calls GCC may inline; ``-fno-math-errno``: libm calls are pure (no errno to set), so
#: GCC may share them — same values, errno is never read. ``-fno-plt``: a libm call goes through the GOT
#: directly, not a PLT stub (one jump less per call, ~26 calls a thesis sample). ``-fno-tree-vectorize``: no
#: SIMD code at all, so no operation can be regrouped into lanes (GCC does not reassociate without
#: ``-ffast-math`` anyway; the thesis step runs 0.3 % fewer instructions without it).
LOOP_CFLAGS = ("-std=c99", "-O2", "-shared", "-fPIC", "-fvisibility=hidden", "-fno-math-errno", "-fno-plt",
               "-fno-tree-vectorize", "-ffp-contract=off")


@functools.lru_cache(maxsize=1)
def _loop_isa_flags() -> tuple[str, ...]:
    """``("-mavx",)`` where the CPU reports AVX (x86-64, ``/proc/cpuinfo``), else ``()``: added to
    :data:`LOOP_CFLAGS` and to the loops' cache key, so a library built with it is never loaded on a CPU
    without it (that CPU computes another key).

    AVX changes the encoding, not the arithmetic: the VEX forms of the scalar double instructions (``vmulsd``,
    ``vaddsd``, …) round exactly as their SSE2 forms under the same MXCSR; AVX brings no FMA (that is
    ``-mfma``, never given; ISO C mode forbids contraction anyway), the loop's code has no vectors
    (``-fno-tree-vectorize``), and libm is the same library, which picks its own code by the CPU whatever
    the caller was built with. What it buys is the three-operand form — a register copy less before most
    operations — and SSE4.1's ``roundsd`` for ``floor`` (the angle wraps): 12 % fewer instructions per
    thesis sample. The logs of the thesis simulation, the survey, the thesis experiment and the AUV survey are
    byte-identical to those of loops built without it.
    """
    import platform

    if platform.machine().lower() not in ("x86_64", "amd64"):
        return ()
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return ()
    for line in text.splitlines():
        if line.startswith("flags"):
            return ("-mavx",) if "avx" in line.split(":", 1)[1].split() else ()
    return ()


def loop_cflags() -> tuple[str, ...]:
    """The flags :func:`chunk_loop` compiles with on this machine: :data:`LOOP_CFLAGS` and the CPU's
    (:func:`_loop_isa_flags`)."""
    return LOOP_CFLAGS + _loop_isa_flags()


#: seconds spent on cache misses (building a Function to compile, generating and compiling its C),
#: for the whole process and per thread; see :func:`compile_seconds`
_BUILD_TIME = {"process": 0.0}
_BUILD_LOCK = threading.Lock()
_THREAD = threading.local()


@contextlib.contextmanager
def _one_off_build():
    """Add the block's wall time to the compile record; a block nested in another counts once."""
    depth = getattr(_THREAD, "depth", 0)
    _THREAD.depth = depth + 1
    t0 = time.perf_counter()
    try:
        yield
    finally:
        _THREAD.depth = depth
        if depth == 0:
            dt = time.perf_counter() - t0
            _THREAD.seconds = getattr(_THREAD, "seconds", 0.0) + dt
            with _BUILD_LOCK:
                _BUILD_TIME["process"] += dt


@contextlib.contextmanager
def _build_lock(so_path: Path):
    """Hold an exclusive lock on ``<library>.lock`` in the cache while the block builds that library: processes
    that miss the same library at once (two test workers, a campaign's workers on a shared cache) build it once
    — the others wait, then find it built. Where ``fcntl`` is missing the block runs unlocked (the builds stay
    safe, each renames a finished file into place; only the work is repeated)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(Path(so_path).with_suffix(".lock"), "a") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def compile_seconds(thread: bool = False) -> float:
    """Wall seconds this process (``thread=True``: the calling thread) has spent on compiled code's
    one-off cost so far: on a cache miss, building the Function, generating its C and compiling it.

    A run reports this apart from its loop time (``compile_time_s``): it is paid once per machine and
    rovctl version, not per run.
    """
    return getattr(_THREAD, "seconds", 0.0) if thread else _BUILD_TIME["process"]


def cache_dir() -> Path:
    """The compiled-code cache: ``$ROVCTL_CACHE`` or ``~/.cache/rovctl``."""
    root = os.environ.get("ROVCTL_CACHE")
    path = Path(root) if root else Path.home() / ".cache" / "rovctl"
    path.mkdir(parents=True, exist_ok=True)
    return path


def generate(functions: Sequence[ca.Function], name: str, out_dir) -> tuple[Path, Path]:
    """Write ``out_dir/name.c`` and ``out_dir/name.h`` with the given Functions.

    Returns the paths of the source and the header. Files are written to a temporary folder and
    moved into place, so a failure leaves nothing half-written.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_real": "double", "casadi_int": "long long int"})
        for f in functions:
            cg.add(f)
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            cg.generate()
        finally:
            os.chdir(cwd)
        c_path, h_path = out_dir / f"{name}.c", out_dir / f"{name}.h"
        os.replace(Path(tmp) / f"{name}.c", c_path)
        os.replace(Path(tmp) / f"{name}.h", h_path)
    return c_path, h_path


def compile_c(c_path, so_path, flags: Sequence[str] = CFLAGS, compiler: str | None = None) -> Path:
    """Compile a C file to a shared library with ``flags``; raises RuntimeError with gcc's output."""
    compiler = compiler or os.environ.get("CC", "gcc")
    if shutil.which(compiler) is None:
        raise RuntimeError(f"C compiler {compiler!r} not found")
    so_path = Path(so_path)
    tmp = so_path.with_name(f".{so_path.name}.{os.getpid()}.tmp")
    cmd = [compiler, *flags, str(c_path), "-o", str(tmp), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    os.replace(tmp, so_path)
    return so_path


def compile_functions(functions: Sequence[ca.Function], name: str = "rovctl_fn",
                      flags: Sequence[str] = ("-std=c99", "-O2", "-shared", "-fPIC"), patch=None) -> Path:
    """Generate, compile and cache a shared library holding ``functions``; return its path.

    The cache key is the SHA-256 of the generated C source and the flags, so the same Functions
    compile once per machine. ``patch(source: str) -> str``, if given, edits the generated C before it
    is hashed and compiled (see :func:`compile_with_solver`).
    """
    with tempfile.TemporaryDirectory() as tmp:
        c_path, _ = generate(functions, name, tmp)
        if patch is not None:
            c_path.write_text(patch(c_path.read_text()))
        src = c_path.read_bytes()
        key = hashlib.sha256(src + json.dumps(list(flags)).encode()).hexdigest()[:20]
        so_path = cache_dir() / f"{name}_{key}.so"
        if not so_path.exists():
            with _one_off_build(), _build_lock(so_path):
                if not so_path.exists():  # not built by another process while this one waited
                    compile_c(c_path, so_path, flags)
    return so_path


@functools.lru_cache(maxsize=1)
def _source_digest() -> str:
    """A digest of rovctl's own source: cached code built from an older rovctl is never reused.

    Read once per process (the source this process imported; a campaign worker does not re-hash the
    package for every run)."""
    h = hashlib.sha256(ca.__version__.encode())
    package = Path(__file__).resolve().parent.parent
    for f in sorted(package.rglob("*.py")):
        h.update(str(f.relative_to(package)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def load_native(so_path) -> "NativeFunction | None":
    """A library of :func:`cached_native` from its path (the signature read beside it), or None if it or
    its signature is not in the cache."""
    so_path = Path(so_path)
    meta_path = so_path.with_suffix(".json")
    if not (so_path.exists() and meta_path.exists()):
        return None
    return NativeFunction(so_path, signature=json.loads(meta_path.read_text()))


def cached_native(name: str, key: dict, build, exact: bool = False) -> "NativeFunction":
    """A compiled Function keyed by a description of the problem, built only on a cache miss.

    Parameters
    ----------
    name : str
        Stem of the library in the cache.
    key : dict
        JSON-serialisable data that determine the Function (sizes, parameters, step sizes …);
        rovctl's source digest and the CasADi version are added.
    build : callable
        ``build() -> ca.Function``, called only when the library is not cached. Constructing a large
        CasADi graph (e.g. a ``mapaccum`` of a closed loop) costs more than running it, so a hit
        skips it entirely: the signature is read from a JSON file beside the library.
    exact : bool
        ``key`` determines the Function completely (it holds the digest of a serialised Function that
        ``build`` only wraps): then rovctl's source digest is not added, and an edit elsewhere in the
        package does not invalidate the library (the CasADi version and this module — how code is generated
        and compiled — still do).
    """
    if exact:
        source = hashlib.sha256(ca.__version__.encode() + Path(__file__).read_bytes()).hexdigest()
    else:
        source = _source_digest()
    blob = json.dumps({"key": key, "source": source}, sort_keys=True, default=str).encode()
    digest = hashlib.sha256(blob).hexdigest()[:20]
    so_path = cache_dir() / f"{name}_{digest}.so"
    meta_path = so_path.with_suffix(".json")
    native = load_native(so_path)
    if native is not None:
        return native
    with _one_off_build(), _build_lock(so_path):
        native = load_native(so_path)  # built by another process while this one waited
        if native is not None:
            return native
        fn = build()
        so = compile_functions([fn], name)
        meta = {"name": fn.name(), "in_nnz": [fn.sparsity_in(i).nnz() for i in range(fn.n_in())],
                "out_shape": [list(fn.size_out(i)) for i in range(fn.n_out())],
                "out_dense": [fn.sparsity_out(i).is_dense() for i in range(fn.n_out())]}
        os.replace(so, so_path) if so != so_path else None
        tmp = meta_path.with_name(f".{meta_path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(meta))
        os.replace(tmp, meta_path)
    return NativeFunction(so_path, signature=meta)


class NativeFunction:
    """Call one compiled CasADi function through ctypes, with preallocated buffers.

    Parameters
    ----------
    so_path : path-like
        Shared library from :func:`compile_functions`.
    fn : ca.Function
        The Function that was compiled (for names and sparsities); its outputs should be dense.

    Notes
    -----
    ``__call__`` returns views into internal buffers that the next call overwrites; copy them to
    keep them. Matrices are column-major (CasADi's layout); outputs are returned as numpy arrays of
    the Function's output shapes.
    """

    def __init__(self, so_path, fn: ca.Function | None = None, signature: dict | None = None):
        self._lib = ctypes.CDLL(str(so_path))
        self.library = Path(so_path)
        if fn is not None:
            signature = {"name": fn.name(), "in_nnz": [fn.sparsity_in(i).nnz() for i in range(fn.n_in())],
                         "out_shape": [list(fn.size_out(i)) for i in range(fn.n_out())],
                         "out_dense": [fn.sparsity_out(i).is_dense() for i in range(fn.n_out())]}
        if signature is None:
            raise ValueError("NativeFunction needs the Function or its signature")
        name = signature["name"]
        self._fn = getattr(self._lib, name)
        work = getattr(self._lib, f"{name}_work")
        sz = [ctypes.c_longlong() for _ in range(4)]
        work(*[ctypes.byref(s) for s in sz])
        n_arg, n_res, n_iw, n_w = (int(s.value) for s in sz)
        if not all(signature["out_dense"]):
            raise ValueError(f"every output of {name} must be dense for NativeFunction")
        self.n_in, self.n_out = len(signature["in_nnz"]), len(signature["out_shape"])
        self._in = [np.zeros(n) for n in signature["in_nnz"]]
        self._out = [np.zeros(tuple(shape), order="F") for shape in signature["out_shape"]]
        dp = ctypes.POINTER(ctypes.c_double)
        self._arg = (dp * max(n_arg, 1))(*[a.ctypes.data_as(dp) for a in self._in])
        self._res = (dp * max(n_res, 1))(*[o.ctypes.data_as(dp) for o in self._out])
        self._iw = (ctypes.c_longlong * max(n_iw, 1))()
        self._w = (ctypes.c_double * max(n_w, 1))()
        self._fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        self._fn.restype = ctypes.c_int
        self._ptrs = (ctypes.addressof(self._arg), ctypes.addressof(self._res), ctypes.addressof(self._iw),
                      ctypes.addressof(self._w))
        self.name = name

    def __call__(self, *args):
        for buf, a in zip(self._in, args):
            buf[:] = np.ravel(a, order="F")
        if self._fn(*self._ptrs, 0) != 0:
            raise RuntimeError(f"{self.name} returned an error")
        return self._out[0] if self.n_out == 1 else tuple(self._out)

    def set_input(self, i: int, value) -> None:
        """Set input ``i`` once, for inputs that stay constant across :meth:`call_first` calls."""
        self._in[i][:] = np.ravel(value, order="F")

    def call_first(self, *args):
        """Call with only the first ``len(args)`` inputs given; the rest keep their last values."""
        for buf, a in zip(self._in, args):
            buf[:] = a
        if self._fn(*self._ptrs, 0) != 0:
            raise RuntimeError(f"{self.name} returned an error")
        return self._out[0] if self.n_out == 1 else tuple(self._out)

    def set_output(self, i: int, array: np.ndarray) -> None:
        """Write output ``i`` into ``array`` from the next call on (C-contiguous float64 of the output's
        size, kept alive here): the caller's buffer instead of a copy out of this object's."""
        if array.dtype != np.float64 or not array.flags.c_contiguous or array.size != self._out[i].size:
            raise ValueError(f"output {i} of {self.name} needs a C-contiguous float64 array of {self._out[i].size}")
        self._out[i] = array
        self._res[i] = array.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


# ------------------------------------------------------------------------------------ closed loops in C
def _exact_minmax(src: str) -> str:
    """CasADi's ``casadi_fmin``/``casadi_fmax`` helpers as inline comparisons that return what glibc's
    ``fmin``/``fmax`` return for every pair of doubles, instead of a libm call per use.

    glibc's x86-64 ``fmin(x, y)`` (``sysdeps/x86_64/fpu/s_fmin.S``) is ``minsd``: x if x < y, else y (so
    y for equal values, ±0 included); if exactly one is NaN, the other; if both are, x. ``x < y ? x : (y != y
    ? x : y)`` is that case for case (``fmax`` likewise with >). A loop calls them ~100 times per sample (τ
    limits, saturations), each an out-of-line call that GCC cannot inline without ``-ffinite-math-only``.
    """
    patches = {"return fmin(x, y);": "return x < y ? x : (y != y ? x : y);",
               "return fmax(x, y);": "return x > y ? x : (y != y ? x : y);"}
    for old, new in patches.items():
        if src.count(old) > 1:
            raise RuntimeError(f"unexpected C from CasADi: {old!r} more than once")
        src = src.replace(old, new)
    return src


def _unchecked_pointers(src: str) -> str:
    """CasADi's C of SX Functions without its NULL test of a pointer at every nonzero read or written.

    SX code reads each input nonzero as ``arg[i]? arg[i][k] : 0`` and writes each output nonzero under
    ``if (res[i]!=0)``, for callers that pass NULL for an input of zeros or an output they do not want: a
    test and a branch per nonzero — 365 reads and 160 writes a thesis sample, 9 % of its instructions.
    :func:`_chunk_driver` never passes NULL to the step (its own caller's NULL becomes a buffer of zeros or
    a scratch row, which is what CasADi's convention means), so the tests go: the same reads and writes, the
    same values. SX code only: MX code passes NULL between its own calls (structural zeros), so a chunk loop
    of an MX step keeps its tests, and so does C in which one generated function passes NULL to another
    (``arg[k]=0;``). C of another shape (a test left after the edit: a CasADi this was not written for) is
    returned as it was — slower, never wrong.
    """
    import re

    if re.search(r"\b(arg|res)1\b", src) or re.search(r"\b(arg|res)\[\d+\]=0;", src):
        return src  # MX code, or functions that pass NULL to one another
    out = re.sub(r"arg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0", r"arg[\1][\2]", src)
    out = re.sub(r"if \(res\[(\d+)\]!=0\) (res\[\1\]\[\d+\]=)", r"\2", out)
    if re.search(r"arg\[\d+\] *\?|res\[\d+\] *!= *0", out):
        return src
    return out


def _hoist_invariants(step: ca.Function, pre: ca.Function | None, n_p: int):
    """The SX step (and ``pre``) with what depends on the run's constants alone computed once per chunk call:
    ``(step', pre', invariant)``, or ``(step, pre, None)`` if nothing does (or the steps are not SX).

    ``invariant(*P) -> k`` stacks every subexpression of the outputs that depends only on the constants P
    (CasADi's ``extract_parametric``; in the thesis step the MRAC's σ·γ and the clip's −τ_max, 55 entries),
    and ``step'(z, u, *P, k[, carry])``, ``pre'(z, u, *P, k)`` read them from k instead of computing them every
    sample. Each is the same operation on the same operands, done once instead of every sample: the same
    values. The compiler cannot move them out of the loop itself: the step is a function the loop calls, and
    every sample's stores may alias the constants.
    """
    if not all(f.is_a("SXFunction") for f in [step] + ([pre] if pre is not None else [])) \
            or not hasattr(ca, "extract_parametric"):
        return step, pre, None
    if pre is not None and any(pre.sparsity_in(i) != step.sparsity_in(i) for i in range(2 + n_p)):
        return step, pre, None
    ins = step.sx_in()
    head, params, carry = ins[:2], ins[2:2 + n_p], ins[2 + n_p:]
    outs = step.call(ins)
    n_step = len(outs)
    if pre is not None:
        outs = outs + pre.call(head + params)
    ret, symbols, values = ca.extract_parametric(outs, params)
    if not symbols:
        return step, pre, None
    k = ca.vertcat(*symbols)
    names = [step.name_in(i) for i in range(2 + n_p)]
    invariant = ca.Function(f"{step.name()}_invariant", params, [ca.vertcat(*values)], names[2:], ["invariant"])
    step_k = ca.Function(step.name(), head + params + [k] + carry, ret[:n_step],
                         names + ["invariant"] + [step.name_in(i) for i in range(2 + n_p, step.n_in())],
                         [step.name_out(i) for i in range(step.n_out())])
    pre_k = None if pre is None else ca.Function(pre.name(), head + params + [k], ret[n_step:], names + ["invariant"],
                                                 [pre.name_out(i) for i in range(pre.n_out())])
    return step_k, pre_k, invariant


def _chunk_driver(name: str, step: ca.Function, pre: ca.Function | None, chunk: int, n_p: int,
                  invariant: ca.Function | None = None) -> str:
    """C of the chunk entry points ``<name>_chunk`` and ``<name>_chunk_work`` (CasADi's calling convention,
    so :class:`NativeFunction` calls them as it calls a generated Function): a ``for`` loop over the samples
    that calls the generated step with pointers into the caller's buffers — sample i reads ``u + i·nu`` and
    writes its row at ``rows + i·nr``; z goes back and forth between two work vectors.

    Without ``pre``: ``chunk(z0, u[nu×chunk], *P) -> (z_end, rows[nr×chunk])``, ``step(z, u, *P) -> (z_next,
    row)``. With ``pre`` (a step split where Python calls a controller): ``pre(z, u, *P) -> carry`` is the
    sample up to the controller's call and ``step(z, u, *P, carry) -> (z_next, row)`` the rest, and
    ``chunk(z0, u[nu×(chunk+1)], *P, carry0, first) -> (z_end, rows, carry_end)``: sample 0 continues from
    ``carry0`` (what the previous call ended with: its ``pre`` is not evaluated twice), samples 1 … chunk − 1
    are ``step(pre(·))``, and ``carry_end`` is ``pre`` at the sample after the chunk (u's last column).
    ``first`` = 1: only ``carry_end = pre(z0, u[:, 0])``, nothing advanced (the run's first sample).

    With ``invariant`` (:func:`_hoist_invariants`), the call first evaluates ``k = invariant(*P)`` and the
    step and ``pre`` take it after P. The step never sees a NULL pointer (:func:`_unchecked_pointers`): a
    NULL input of the caller is read as zeros, a NULL output is written to a scratch row and dropped.
    """
    s_name = step.name()
    nz, nu, nr = step.nnz_in(0), step.nnz_in(1), step.nnz_out(1)
    nk = invariant.nnz_out(0) if invariant is not None else 0
    nc = pre.nnz_out(0) if pre is not None else 0
    n_in, n_out = 2 + n_p + (2 if pre is not None else 0), 2 + (pre is not None)
    fns = [step] + ([pre] if pre is not None else []) + ([invariant] if invariant is not None else [])
    n_zero = max([1] + [f.nnz_in(i) for f in fns for i in range(f.n_in())])
    sz = "\n".join(f"  {f.name()}_work(&a, &r, &i, &w); if (a > *sz_arg) *sz_arg = a; if (r > *sz_res) *sz_res = r;"
                   f" if (i > *sz_iw) *sz_iw = i; if (w > *sz_w) *sz_w = w;" for f in fns)
    ci = 2 + n_p + (invariant is not None)  # the carry's place among the step's inputs
    head = f"""
/* rovctl: the chunk of samples, a loop over the step (rovctl.vessel.codegen.chunk_loop) */
#define ROVCTL_EXPORT __attribute__((visibility("default")))
#define NZ {nz}
#define NU {nu}
#define NR {nr}
#define NP {n_p}
#define NC {nc}
#define NK {nk}
#define NS {max(nr, nc)}
#define CHUNK {chunk}

/* what a NULL input of the caller reads: CasADi's convention, an input of zeros */
static const casadi_real rovctl_zeros[{n_zero}] = {{0}};

ROVCTL_EXPORT int {name}_chunk_work(casadi_int *sz_arg, casadi_int* sz_res, casadi_int *sz_iw, casadi_int *sz_w) {{
  casadi_int a, r, i, w;
  *sz_arg = 0; *sz_res = 0; *sz_iw = 0; *sz_w = 0;
{sz}
  *sz_arg += {n_in} + 2; *sz_res += {n_out}; *sz_w += 2 * NZ + NC + NK + NS;  /* + 2: the invariant reads from a + 2 */
  return 0;
}}

ROVCTL_EXPORT int {name}_chunk(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{
  const casadi_real** a = arg + {n_in};
  casadi_real** r = res + {n_out};
  casadi_real *zn = w, *zo = w + NZ, *kv = w + 2 * NZ + NC, *sink = w + 2 * NZ + NC + NK;
  casadi_real *ws = w + 2 * NZ + NC + NK + NS, *t;
  const casadi_real *z = arg[0] ? arg[0] : rovctl_zeros;
  casadi_int i, k;
  (void) mem; (void) kv; (void) sink;
  for (k = 0; k < NP; ++k) a[2 + k] = arg[2 + k] ? arg[2 + k] : rovctl_zeros;
"""
    if invariant is not None:
        head += f"""  /* what depends on the constants alone, once per call */
  r[0] = kv;
  if ({invariant.name()}(a + 2, r, iw, ws, 0)) return 1;
  a[2 + NP] = kv;
"""
    if pre is None:
        body = f"""  for (i = 0; i < CHUNK; ++i) {{
    a[0] = z; a[1] = arg[1] ? arg[1] + i * NU : rovctl_zeros;
    r[0] = zn; r[1] = res[1] ? res[1] + i * NR : sink;
    if ({s_name}(a, r, iw, ws, 0)) return 1;
    z = zn; t = zn; zn = zo; zo = t;
  }}
  if (res[0]) for (k = 0; k < NZ; ++k) res[0][k] = z[k];
  return 0;
}}
"""
    else:
        body = f"""  casadi_real *c = w + 2 * NZ;
  const casadi_real *u;
  int first = arg[{n_in - 1}] && arg[{n_in - 1}][0] > 0.5;
  for (i = 0; i < (first ? 0 : CHUNK); ++i) {{
    u = arg[1] ? arg[1] + i * NU : rovctl_zeros;
    a[0] = z; a[1] = u;
    if (i == 0) {{
      a[{ci}] = arg[{n_in - 2}] ? arg[{n_in - 2}] : rovctl_zeros;
    }} else {{
      r[0] = c;
      if ({pre.name()}(a, r, iw, ws, 0)) return 1;
      a[{ci}] = c;
    }}
    r[0] = zn; r[1] = res[1] ? res[1] + i * NR : sink;
    if ({s_name}(a, r, iw, ws, 0)) return 1;
    z = zn; t = zn; zn = zo; zo = t;
  }}
  a[0] = z; a[1] = arg[1] ? arg[1] + (first ? 0 : CHUNK) * NU : rovctl_zeros;
  r[0] = res[2] ? res[2] : sink;
  if ({pre.name()}(a, r, iw, ws, 0)) return 1;
  if (res[0]) for (k = 0; k < NZ; ++k) res[0][k] = z[k];
  return 0;
}}
"""
    return head + body


def chunk_loop(name: str, step: ca.Function, chunk: int, pre: ca.Function | None = None) -> NativeFunction:
    """A controller-period ``step`` run ``chunk`` times per call, as a C loop: generated, compiled and cached.

    CasADi generates the step (and ``pre``) once; :func:`_chunk_driver` adds the loop over the samples (its
    signature there). Unlike a chain of ``chunk`` calls in one CasADi Function (a ``mapaccum``), the C holds
    one copy of the step's code and work vector, and every sample writes its row straight into the output:
    no per-sample copies, nothing larger than the step's own work vector to keep in cache. The values are
    the step's, operation for operation (:func:`loop_cflags`). An SX step (the thesis family's) is also
    rid of what the loop makes redundant, keeping every operation and its operands: what depends on the
    constants alone is computed once per call (:func:`_hoist_invariants`), and the step's C does not test
    its pointers (:func:`_unchecked_pointers`).

    The library is cached under the digest of the serialised step(s), ``chunk``, the CasADi version, this
    module's source (the driver, the C's edits) and the flags (the CPU's among them), with its signature beside
    it (:func:`load_native`).
    """
    if step.n_out() != 2 or (pre is not None and pre.n_out() != 1):
        raise ValueError(f"chunk_loop needs step -> (z_next, row) and pre -> carry; {step.name()} has {step.n_out()} "
                         f"outputs" + (f", {pre.name()} {pre.n_out()}" if pre is not None else ""))
    flags = loop_cflags()
    key = {"step": hashlib.sha256(step.serialize().encode()).hexdigest(), "chunk": int(chunk),
           "pre": hashlib.sha256(pre.serialize().encode()).hexdigest() if pre is not None else None,
           "casadi": ca.__version__, "source": hashlib.sha256(Path(__file__).read_bytes()).hexdigest(),
           "flags": list(flags)}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:20]
    so_path = cache_dir() / f"{name}_{digest}.so"
    native = load_native(so_path)
    if native is not None:
        return native
    n_p = step.n_in() - 2 - (pre is not None)
    params = [step.nnz_in(2 + k) for k in range(n_p)]
    in_nnz = [step.nnz_in(0), step.nnz_in(1) * (chunk + (pre is not None))] + params
    out_shape = [[step.nnz_out(0), 1], [step.nnz_out(1), int(chunk)]]
    if pre is not None:
        in_nnz += [pre.nnz_out(0), 1]
        out_shape += [[pre.nnz_out(0), 1]]
    meta = {"name": f"{name}_chunk", "in_nnz": in_nnz, "out_shape": out_shape, "out_dense": [True] * len(out_shape)}
    with _one_off_build(), _build_lock(so_path):
        native = load_native(so_path)  # built by another process while this one waited
        if native is not None:
            return native
        sx = all(f.is_a("SXFunction") for f in [step] + ([pre] if pre is not None else []))
        step_c, pre_c, invariant = _hoist_invariants(step, pre, n_p)
        fns = [step_c] + ([pre_c] if pre_c is not None else []) + ([invariant] if invariant is not None else [])
        with tempfile.TemporaryDirectory() as tmp:
            c_path, _ = generate(fns, name, tmp)
            src = _exact_minmax(c_path.read_text())
            if sx:
                src = _unchecked_pointers(src)
            c_path.write_text(src + _chunk_driver(name, step_c, pre_c, int(chunk), n_p, invariant))
            compile_c(c_path, so_path, flags)
        meta_path = so_path.with_suffix(".json")
        tmp = meta_path.with_name(f".{meta_path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(meta))
        os.replace(tmp, meta_path)
    return NativeFunction(so_path, signature=meta)


def check_code_name(name, source=None, key: str = "--name") -> str:
    """``name`` if it can be the stem of C files and the prefix of C symbols, else InputError.

    An ASCII C identifier of at most 64 characters: CasADi prefixes it to every generated symbol
    and the file system limits the file name.
    """
    name = str(name)
    if not (name.isascii() and name.isidentifier() and len(name) <= 64):
        raise InputError(f"code name must be a C identifier (ASCII letters, digits, _; at most 64 characters), "
                         f"got {name[:80]!r}", source, key)
    return name


def write_model_code(model, out_dir, name: str | None = None, compile_check: bool = False) -> dict:
    """Write the model's C code for embedded use: ``regressor``, ``inverse_dynamics``, ``dynamics``.

    Writes ``out_dir/<name>.c``, ``out_dir/<name>.h`` and ``out_dir/theta.json`` (θ's names and
    nominal values in Φ's column order). Φ is written dense, column-major, 6 × nθ.

    Returns a dict with the written paths.
    """
    name = check_code_name(name, key="--name") if name else check_code_name(model.name, model.params.source,
                                                                             "vessel.name")
    fns = [model.regressor, model.inverse_dynamics, model.dynamics]
    c_path, h_path = generate(fns, name, out_dir)
    from ..io import write_json

    theta_path = write_json(
        Path(out_dir) / "theta.json",
        {
            "model": model.name,
            "form": model.form,
            "layout": "Phi is 6 x n_theta, dense, column-major; tau = Phi @ theta",
            "names": list(model.theta_names),
            "nominal": [float(v) for v in model.theta_nominal],
        },
    )
    out = {"c": c_path, "h": h_path, "theta": theta_path}
    if compile_check:
        out["so"] = compile_c(c_path, Path(out_dir) / f"lib{name}.so")
    return out


# ---------------------------------------------------------------------------------------- solvers in C
#: QP plugins whose ``ca.conic`` code generation links against a library shipped in CasADi's wheel
_SOLVER_LIBRARIES = {"hpipm": ("hpipm", "blasfeo"), "daqp": ("daqp",), "qrqp": (), "osqp": ()}


def _patch_hpipm_defaults(src: str) -> str:
    """Give every field of HPIPM's ``d_ocp_qp_ipm_arg`` a value in CasADi-generated C.

    CasADi 3.8's generated HPIPM code fills the options struct field by field and leaves the fields it
    does not know (``dual_gap_max``, ``lam0_min``, ``t0_min``, ``t0_init``, ``update_fact_exit``) as
    stack garbage, which HPIPM then reads: a 2-variable QP that the runtime interface solves in 4
    iterations stopped at the iteration limit. The fix is HPIPM's own ``d_ocp_qp_ipm_arg_set_default``
    for the same mode before CasADi's assignments, which then override it exactly as the runtime
    interface does (it starts from the same defaults).
    """
    import re

    modes = set(re.findall(r"(\w+)\.hpipm_options\.mode = (\d+);", src))
    for struct, mode in modes:
        first = f"{struct}.hpipm_options.mu0 = "
        if src.count(first) != 1:
            raise RuntimeError("unexpected HPIPM code from CasADi: cannot place the option defaults")
        src = src.replace(first, f"d_ocp_qp_ipm_arg_set_default((enum hpipm_mode) {mode}, &{struct}.hpipm_options);\n"
                                 f"  {first}")
    return src


def compile_with_solver(fn: ca.Function, solver: str, name: str | None = None) -> "NativeFunction":
    """``fn`` — a Function that calls a ``ca.conic`` of plugin ``solver`` — compiled to C and loaded.

    The generated C is linked against the solver's library from CasADi's own wheel (its headers are in
    ``casadi/include``), so nothing is installed beside it; ``fn``'s QP then runs without the CasADi
    runtime's per-call set-up. The library is cached by the SHA-256 of the (patched) C and the flags.
    Every output of the conic must be used by ``fn`` (CasADi's generated solver code writes its
    multipliers without checking for a missing output).

    HPIPM built for the CPU: with ``$ROVCTL_HPIPM_PREFIX`` set to a folder holding ``include/`` (HPIPM's and
    BLASFEO's headers) and ``lib/libhpipm.a``, ``lib/libblasfeo.a`` (built with ``-fPIC``), an HPIPM solver is
    linked statically against those instead of the wheel's. CasADi's wheel ships BLASFEO for its GENERIC
    target (plain-C 4×4 kernels); BLASFEO's X64_INTEL_HASWELL kernels (AVX2, FMA) make the NMPC's QP ≈ 2.8×
    fewer instructions (docs/nmpc.md §4, with the build recipe). The prefix is used only if every
    ``hpipm_*.h`` and ``blasfeo_*.h`` of the wheel is byte-identical in it (but ``blasfeo_target.h``, which
    names the kernels): CasADi's generated code lays out HPIPM's structs from the wheel's headers. A prefix
    that does not match, or whose BLASFEO needs an instruction set this CPU lacks
    (``TARGET_NEED_FEATURE_*`` against ``/proc/cpuinfo``), is a RuntimeError naming the reason. The digests
    of the two archives are part of the cache key, so a rebuilt prefix is a new library.
    """
    if solver not in _SOLVER_LIBRARIES:
        raise ValueError(f"no C code path for QP solver {solver!r}; use one of {sorted(_SOLVER_LIBRARIES)}")
    name = name or fn.name()
    root = Path(ca.__file__).resolve().parent
    libs = _SOLVER_LIBRARIES[solver]
    flags = ["-std=c99", "-O2", "-shared", "-fPIC"]
    prefix = os.environ.get("ROVCTL_HPIPM_PREFIX") if solver == "hpipm" else None
    if prefix:
        import re

        prefix = Path(prefix).resolve()
        inc, archives = prefix / "include", [prefix / "lib" / f"lib{lib}.a" for lib in libs]
        wheel = [h for h in sorted((root / "include").glob("*.h")) if h.name.startswith(("hpipm_", "blasfeo_"))
                 and h.name != "blasfeo_target.h"]
        differ = [h.name for h in wheel if not (inc / h.name).is_file() or (inc / h.name).read_bytes() != h.read_bytes()]
        missing = [str(a) for a in archives if not a.is_file()]
        if differ or missing:
            raise RuntimeError(f"ROVCTL_HPIPM_PREFIX={prefix} does not match CasADi {ca.__version__}'s HPIPM: "
                               + (f"headers differ ({', '.join(differ[:5])})" if differ else f"missing {missing}"))
        need = re.findall(r"^#define TARGET_NEED_FEATURE_(\w+)", (inc / "blasfeo_target.h").read_text(), re.M)
        try:
            cpu = set(re.search(r"^flags\s*:(.*)$", Path("/proc/cpuinfo").read_text(), re.M).group(1).split())
        except (OSError, AttributeError):
            cpu = set()
        lacking = [f for f in need if {"SSE3": "pni"}.get(f, f.lower()) not in cpu]
        if lacking:
            raise RuntimeError(f"ROVCTL_HPIPM_PREFIX={prefix}: its BLASFEO needs {', '.join(lacking)}, "
                               f"which this CPU does not report")
        digest = hashlib.sha256(b"".join(a.read_bytes() for a in archives)).hexdigest()[:20]
        # the archives come before the C file on gcc's line, so the objects the generated code calls are pulled
        # in by name (-u: one symbol of each of HPIPM's OCP-QP dimension, QP, solution and IPM objects, which
        # hold every d_ocp_qp_* function CasADi's code calls; the rest follows from them), and hidden: no clash
        # with the wheel's libhpipm that CasADi's own conic plugin loads into the same process. The define only
        # puts the archives' digest into the cache key
        anchors = ("d_ocp_qp_dim_create", "d_ocp_qp_create", "d_ocp_qp_sol_create", "d_ocp_qp_ipm_solve")
        flags += [f"-I{inc}", f"-DROVCTL_HPIPM_ARCHIVES={digest}", *[f"-Wl,-u,{a}" for a in anchors],
                  *map(str, archives), "-Wl,--exclude-libs,ALL"]
    else:
        flags += [f"-I{root / 'include'}"]
        if libs:
            flags += [f"-L{root}", f"-Wl,-rpath,{root}", "-Wl,--no-as-needed", *[f"-l{lib}" for lib in libs]]
    so_path = compile_functions([fn], name, flags, patch=_patch_hpipm_defaults if solver == "hpipm" else None)
    return NativeFunction(so_path, fn=fn)
