"""Casadi Functions compiled to C once and evaluated over a batch of agents in one C loop.

Why: calling a casadi `Function` from Python costs 20-40 us, nearly all of it numpy <-> DM
conversion, while a whole simulation step has ~150 us. Here each Function is code-generated to C
(`casadi.CodeGenerator`), a small batch loop is appended, gcc builds a shared library that is
cached on disk under the sha256 of its source, and ctypes calls it directly on numpy buffers.

Layout (the same on the native and the fallback path):

- input i is a float64 array of shape (n, in_sizes[i]) - one row per batch item - or of shape
  (in_sizes[i],), meaning the same value for every item (stride 0 in the C loop);
- output j comes back as an array of shape (n, rows_j * cols_j): row k is item k's output matrix
  flattened in casadi's column-major order (`NativeFunction.as_matrices` gives (n, rows, cols));
- matrix inputs are flattened the same way: column-major, i.e. `m.ravel(order="F")`.

Sparse inputs and outputs are densified before code generation: the generated code of a sparse
output writes only its structural nonzeros, so without that a jacobian's structural zeros would be
whatever the buffer held before.

If gcc is missing, code generation or compilation fails, or ASRL_NATIVE=0, evaluation falls back
to the casadi Function itself (`map(n)`, cached per n) with the same layout, and warns once
per kind of reason. The environment is read when a NativeFunction is made.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np

IMPL_NAME = "asrl_impl"  # the densified Function's name, hence its C symbol
CFLAGS = ("-O2", "-shared", "-fPIC", "-ffp-contract=off")  # no FMA contraction: match casadi
COMPILE_TIMEOUT_S = 600.0  # big MPC Functions take gcc a while; a hang must not hang us
STACK_LIMIT_BYTES = 1 << 16  # larger work arrays are malloc'ed per call instead
_F8 = np.dtype(np.float64)
_UNBOUND = object()  # marks a buffer slot whose pointer must be recomputed on the next call
_warned: set[str] = set()


class NativeUnavailable(RuntimeError):
    """Why a Function could not be made native (the caller falls back to casadi)."""


def native_enabled() -> bool:
    """ASRL_NATIVE=0 (or false/no/off) turns native evaluation off, e.g. to compare results."""
    return os.environ.get("ASRL_NATIVE", "1").strip().lower() not in {"0", "false", "no", "off"}


def default_cache_dir() -> Path:
    """$ASRL_CACHE if set, else ~/.cache/asrl/native: libraries outlive the process."""
    return Path(os.environ.get("ASRL_CACHE") or "~/.cache/asrl/native").expanduser()


def _warn_once(kind: str, message: str) -> None:
    """One warning per kind of fallback per process: a batch loop must not flood the log."""
    if kind not in _warned:
        _warned.add(kind)
        warnings.warn(message, RuntimeWarning, stacklevel=4)  # the caller of NativeFunction()


# ----------------------------------------------------------------------------------------------
# Building the densified Function and its C source


def densified(fn: ca.Function) -> ca.Function:
    """`fn` with dense inputs and outputs, named IMPL_NAME.

    Generated code reads and writes only structural nonzeros; densifying makes every buffer row
    exactly rows*cols values in column-major order, so callers never see sparsity.
    """
    sym = ca.SX.sym if fn.is_a("SXFunction") else ca.MX.sym  # SX stays SX: inlined, fast code
    args = [sym(fn.name_in(i), fn.size1_in(i), fn.size2_in(i)) for i in range(fn.n_in())]
    outs = [ca.densify(o) for o in fn.call(args)]
    return ca.Function(IMPL_NAME, args, outs, fn.name_in(), fn.name_out())


def _c_array(name: str, values: list[int]) -> str:
    """A static C array; never empty (C forbids zero-length arrays)."""
    body = ", ".join(str(v) for v in values) or "0"
    return f"static const long long {name}[{max(1, len(values))}] = {{{body}}};"


def _work_decls(dense: ca.Function, tmp_len: int) -> tuple[str, str]:
    """C declarations of the work arrays and the code freeing them.

    Small work arrays live on the stack (reentrant, nothing to free); big ones (a large MPC) are
    malloc'ed once per batch call, which costs nothing next to evaluating it.
    """
    sizes = {
        "arg": ("const casadi_real*", dense.sz_arg()),
        "res": ("casadi_real*", dense.sz_res()),
        "iw": ("casadi_int", dense.sz_iw()),
        "w": ("casadi_real", dense.sz_w()),
        "tmp": ("casadi_real", tmp_len),
    }
    total = sum(8 * max(1, n) for _, n in sizes.values())  # every element is 8 bytes
    if total <= STACK_LIMIT_BYTES:
        decls = "".join(f"  {t} {v}[{max(1, n)}];\n" for v, (t, n) in sizes.items())
        return decls, ""
    decls = "".join(
        f"  {t}* {v} = ({t}*) malloc({max(1, n)} * sizeof({t}));\n" for v, (t, n) in sizes.items()
    )
    decls += "  if (!arg || !res || !iw || !w || !tmp) { ASRL_FREE; return -2; }\n"
    frees = "free((void*) arg); free(res); free(iw); free(w); free(tmp);"
    return decls, frees


def _wrapper_source(dense: ca.Function) -> str:
    """The batch loop: item k reads input i at in[i] + k*in_stride[i] (stride 0 = shared).

    Its one argument is a control block {n, in, in_stride, out, out_stride} (pointers as
    integers): a ctypes call costs ~0.2 us with one argument but ~0.6 us with five.
    Each item is evaluated into a scratch buffer and then copied out, so an output buffer may be
    the very array an input row came from (x <- step(x) in place): casadi's generated code may
    write an output before it has read all of its inputs.
    Returns 0, k+1 if item k's evaluation failed, or -1/-2 if memory could not be had.
    """
    numel = [dense.numel_out(j) for j in range(dense.n_out())]
    offsets = [sum(numel[:j]) for j in range(len(numel))]
    decls, frees = _work_decls(dense, sum(numel))
    set_args = "".join(
        f"    arg[{i}] = in[{i}] + k * in_stride[{i}];\n" for i in range(dense.n_in())
    )
    set_res = "".join(f"    res[{j}] = tmp + {offsets[j]};\n" for j in range(len(numel)))
    copy_out = "".join(
        f"    memcpy(out[{j}] + k * out_stride[{j}], tmp + {offsets[j]}, "
        f"{numel[j]} * sizeof(casadi_real));\n"
        for j in range(len(numel))
        if numel[j]
    )
    impl = IMPL_NAME
    return f"""
/* ---- asrl batch wrapper ---- */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#define ASRL_FREE {frees}

CASADI_SYMBOL_EXPORT void asrl_init(void) {{ {impl}_incref(); }}

CASADI_SYMBOL_EXPORT long long asrl_batch(const long long* ctl) {{
  const long long n = ctl[0];
  const casadi_real* const* in = (const casadi_real* const*) (uintptr_t) ctl[1];
  const long long* in_stride = (const long long*) (uintptr_t) ctl[2];
  casadi_real* const* out = (casadi_real* const*) (uintptr_t) ctl[3];
  const long long* out_stride = (const long long*) (uintptr_t) ctl[4];
  long long k, ret = 0;
  int mem;
{decls}  (void) in; (void) in_stride; (void) out; (void) out_stride;
  mem = {impl}_checkout();
  if (mem < 0) {{ ASRL_FREE; return -1; }}
  for (k = 0; k < n; ++k) {{
{set_args}{set_res}    if ({impl}(arg, res, iw, w, mem)) {{ ret = k + 1; break; }}
{copy_out}  }}
  {impl}_release(mem);
  ASRL_FREE;
  return ret;
}}
"""


def generate_source(fn: ca.Function) -> str:
    """Complete C source for `fn` (densified) plus the batch loop.

    The compiler flags and machine are part of the source (a comment), so the source's hash names
    exactly one binary.
    """
    opts = {"with_header": False, "casadi_real": "double", "casadi_int": "long long int"}
    try:
        dense = densified(fn)
        gen = ca.CodeGenerator("asrl_native", opts)
        gen.add(dense)
        body = gen.dump()
    except RuntimeError as err:  # e.g. a plugin (ipopt, ...) without code generation
        raise NativeUnavailable(f"casadi cannot generate C for {fn.name()}: {err}") from err
    stamp = f"/* asrl native: gcc {' '.join(CFLAGS)} -lm; {platform.machine()} */\n"
    return stamp + body + _wrapper_source(dense)


# ----------------------------------------------------------------------------------------------
# Compiling (once per source, shared between processes) and loading


def _compiler() -> str | None:
    """Path of gcc, or None."""
    return shutil.which("gcc")


def _compile(source: str, target: Path) -> None:
    """Build `source` into `target` atomically.

    gcc writes a temporary name and os.replace moves it into place, so a reader never sees a half
    written library, and two processes compiling the same source just both replace it with the
    same bytes.
    """
    gcc = _compiler()
    if gcc is None:
        raise NativeUnavailable("gcc not found on PATH")
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, c_name = tempfile.mkstemp(prefix=f"{target.stem}.", suffix=".c", dir=target.parent)
    c_tmp, so_tmp = Path(c_name), Path(c_name).with_suffix(".so.tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(source)
        os.chmod(c_tmp, 0o644)  # mkstemp's 0600 would hide the kept source from other users
        cmd = [gcc, *CFLAGS, "-o", str(so_tmp), str(c_tmp), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=COMPILE_TIMEOUT_S)
        if proc.returncode != 0:
            raise NativeUnavailable(f"gcc failed ({proc.returncode}): {proc.stderr[-2000:]}")
        os.replace(so_tmp, target)
        os.replace(c_tmp, target.with_suffix(".c"))  # kept beside it, for reading
    except subprocess.TimeoutExpired as err:
        raise NativeUnavailable(f"gcc took over {COMPILE_TIMEOUT_S:.0f} s") from err
    finally:
        c_tmp.unlink(missing_ok=True)
        so_tmp.unlink(missing_ok=True)


def _open(path: Path) -> tuple[ctypes.CDLL, Callable[..., int]]:
    """Load a built library, initialise it, and return it with its typed batch entry point."""
    lib = ctypes.CDLL(str(path))
    # A prototype-bound pointer is the cheapest ctypes call (~0.2 us for one pointer argument).
    entry = ctypes.CFUNCTYPE(ctypes.c_longlong, ctypes.c_void_p)(("asrl_batch", lib))
    lib.asrl_init.restype = None
    lib.asrl_init()
    return lib, entry


def build(source: str, cache_dir: Path) -> tuple[Path, float | None]:
    """Library for `source` in `cache_dir`: (path, compile seconds or None when cached)."""
    target = cache_dir / f"{hashlib.sha256(source.encode()).hexdigest()}.so"
    if target.is_file():
        return target, None
    start = time.perf_counter()
    _compile(source, target)
    return target, time.perf_counter() - start


def load(
    source: str, cache_dir: Path
) -> tuple[Path, float | None, ctypes.CDLL, Callable[..., int]]:
    """Build (or reuse) and open the library; a cached file that will not load is rebuilt once."""
    path, seconds = build(source, cache_dir)
    try:
        return path, seconds, *_open(path)
    except (OSError, AttributeError):
        if seconds is not None:
            raise
    start = time.perf_counter()
    _compile(source, path)
    return path, time.perf_counter() - start, *_open(path)


# ----------------------------------------------------------------------------------------------
# Checking buffers


def _as_float_array(a: object) -> tuple[np.ndarray, bool]:
    """(array, usable as is): only an exact float64 ndarray may have its pointer cached."""
    if type(a) is np.ndarray and a.dtype == _F8:
        return a, True
    return np.asarray(a, dtype=np.float64), False


def _unit_inner(a: np.ndarray) -> bool:
    """True if the last axis is contiguous and the data aligned (rows may be strided)."""
    return a.flags.aligned and (a.shape[-1] <= 1 or a.strides[-1] == 8)


def check_input(a: object, size: int, index: int) -> tuple[np.ndarray, int, int, bool]:
    """(array, rows or -1 if shared, row stride in doubles, array is the caller's object)."""
    arr, own = _as_float_array(a)
    if arr.ndim == 0 and size == 1:  # a plain number for a scalar input
        arr, own = arr.reshape(1), False
    if arr.ndim not in (1, 2) or arr.shape[-1] != size:
        raise ValueError(
            f"input {index}: expected shape (n, {size}) or ({size},), got {np.shape(arr)}"
        )
    if not _unit_inner(arr):
        arr, own = np.ascontiguousarray(arr), False
    if arr.ndim == 1:
        return arr, -1, 0, own
    return arr, arr.shape[0], arr.strides[0] // 8, own


def check_output(a: object, n: int, numel: int, index: int) -> tuple[np.ndarray, int]:
    """(array, row stride in doubles) of a caller's output buffer, which must be written as is."""
    if not (type(a) is np.ndarray and a.dtype == _F8):
        raise TypeError(f"out[{index}]: expected a float64 numpy array, got {type(a).__name__}")
    if a.shape != (n, numel):
        raise ValueError(f"out[{index}]: expected shape ({n}, {numel}), got {a.shape}")
    if not a.flags.writeable:
        raise ValueError(f"out[{index}]: array is read-only")
    if not _unit_inner(a) or a.strides[0] % 8:
        raise ValueError(f"out[{index}]: rows must be contiguous (a row-strided view is fine)")
    return a, a.strides[0] // 8


def _batch_size(rows: list[int], out: list[np.ndarray] | None) -> int:
    """Shared n of the batched inputs; without any, the out buffers' n, else 1."""
    n = -1
    for r in rows:
        if r >= 0 and r != n:
            if n >= 0:
                raise ValueError(f"batched inputs disagree on n: {sorted(set(rows) - {-1})}")
            n = r
    if n >= 0:
        return n
    return int(np.shape(out[0])[0]) if out else 1


# ----------------------------------------------------------------------------------------------


class NativeFunction:
    """A casadi Function compiled to C and evaluated over a batch in one C loop.

    Pointers of the buffers passed on the previous call are remembered by identity, so a caller
    that reuses preallocated arrays pays no pointer lookups (numpy's are ~2 us each). Do not
    change such an array's dtype or strides in place between calls. Not thread-safe per instance
    (the C code itself is reentrant; instances of the same Function share one library).
    """

    def __init__(self, fn: ca.Function, *, cache_dir: Path | None = None) -> None:
        self.fn = fn
        self.name = fn.name()
        self.n_in, self.n_out = fn.n_in(), fn.n_out()
        self.in_shapes = [(fn.size1_in(i), fn.size2_in(i)) for i in range(self.n_in)]
        self.in_sizes = [r * c for r, c in self.in_shapes]
        self.out_shapes = [(fn.size1_out(j), fn.size2_out(j)) for j in range(self.n_out)]
        self.out_sizes = [r * c for r, c in self.out_shapes]
        self.cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        self.library: Path | None = None
        self.compile_seconds: float | None = None
        self.fallback_reason: str | None = None
        self._maps: dict[int, ca.Function] = {}
        self._setup_native()

    @property
    def is_native(self) -> bool:
        """True when calls run the compiled C loop, False on the casadi fallback."""
        return self.fallback_reason is None

    # -- setup ---------------------------------------------------------------------------------

    def _setup_native(self) -> None:
        """Compile/load the library, or record why not and warn once."""
        try:
            if not native_enabled():
                raise NativeUnavailable("ASRL_NATIVE=0")
            path, seconds, self._lib, self._entry = load(generate_source(self.fn), self.cache_dir)
        except (NativeUnavailable, OSError, AttributeError) as err:
            self.fallback_reason = str(err) or type(err).__name__
            kind = self.fallback_reason.split(":")[0][:80]  # e.g. "gcc not found on PATH"
            _warn_once(kind, f"asrl native evaluation off, using casadi ({self.fallback_reason})")
            return
        self.library, self.compile_seconds = path, seconds
        self._setup_buffers()

    def _setup_buffers(self) -> None:
        """Pointer/stride arrays the C loop reads and the control blocks naming them, made once.

        Two control blocks: one for caller-supplied `out` buffers, one for the internal ones.
        """
        n_in, n_out = max(1, self.n_in), max(1, self.n_out)
        self._in_ptr = np.zeros(n_in, dtype=np.uintp)
        self._in_stride = np.zeros(n_in, dtype=np.int64)
        self._out_ptr = np.zeros(n_out, dtype=np.uintp)
        self._out_stride = np.zeros(n_out, dtype=np.int64)
        self._own_ptr = np.zeros(n_out, dtype=np.uintp)
        self._own_stride = np.array(self.out_sizes or [0], dtype=np.int64)
        ins = [self._in_ptr.ctypes.data, self._in_stride.ctypes.data]
        self._ctl_out = np.array(
            [0, *ins, self._out_ptr.ctypes.data, self._out_stride.ctypes.data], dtype=np.int64
        )
        self._ctl_own = np.array(
            [0, *ins, self._own_ptr.ctypes.data, self._own_stride.ctypes.data], dtype=np.int64
        )
        self._ctl_out_addr = self._ctl_out.ctypes.data
        self._ctl_own_addr = self._ctl_own.ctypes.data
        self._in_obj: list[object] = [_UNBOUND] * self.n_in  # caller objects last bound
        self._in_shape: list[tuple[int, ...]] = [()] * self.n_in
        self._in_rows = [-1] * self.n_in  # -1: shared by all items
        self._in_keep: list[np.ndarray | None] = [None] * self.n_in  # keeps pointers valid
        self._out_obj: list[object] = [_UNBOUND] * self.n_out
        self._out_shape: list[tuple[int, ...]] = [()] * self.n_out
        self._own: list[np.ndarray] = []
        self._reserve(1)

    def _reserve(self, n: int) -> None:
        """Grow the internal output buffers to at least n rows."""
        if self._own and self._own[0].shape[0] >= n:
            return
        self._own = [np.empty((n, s)) for s in self.out_sizes]
        for j, b in enumerate(self._own):
            self._own_ptr[j] = b.ctypes.data

    # -- binding buffers -----------------------------------------------------------------------

    def _bind_input(self, i: int, a: object) -> None:
        """Check input i and point the C argument array at it (the first-sight path)."""
        arr, rows, stride, own = check_input(a, self.in_sizes[i], i)
        self._in_ptr[i] = arr.ctypes.data
        self._in_stride[i] = stride
        self._in_rows[i] = rows
        self._in_keep[i] = arr
        self._in_obj[i] = a if own else _UNBOUND  # a converted copy is never reused
        self._in_shape[i] = arr.shape

    def _bind_outputs(self, out: list[np.ndarray], n: int) -> None:
        """Point the C result array at the caller's buffers, reusing last call's pointers."""
        if len(out) != self.n_out:
            raise ValueError(f"out: expected {self.n_out} arrays, got {len(out)}")
        objs, shapes = self._out_obj, self._out_shape
        for j, o in enumerate(out):
            if o is objs[j] and o.shape == shapes[j] and shapes[j][0] == n:
                continue
            arr, stride = check_output(o, n, self.out_sizes[j], j)
            self._out_ptr[j] = arr.ctypes.data
            self._out_stride[j] = stride
            objs[j], shapes[j] = arr, arr.shape

    # -- evaluation ----------------------------------------------------------------------------

    def batch(self, *inputs: np.ndarray, out: list[np.ndarray] | None = None) -> list[np.ndarray]:
        """Evaluate every batch item; see the module docstring for the layout.

        inputs[i]: float64 (n, in_sizes[i]) (rows contiguous; a row-strided view is fine), or
        (in_sizes[i],) shared by all items. n is the batched inputs' common row count; with no
        batched input it is out's row count, else 1. Returns one (n, out_sizes[j]) array per
        output, each row column-major; with `out` given, those buffers are filled and returned.
        An out buffer may be a batched input itself (x <- step(x) in place), not a shared one.
        This is the hot path (a few us in all), hence written out in one piece.
        """
        if self.fallback_reason is not None or len(inputs) != self.n_in:
            return self._fallback_batch(inputs, out)
        objs, shapes, rows = self._in_obj, self._in_shape, self._in_rows
        for i, a in enumerate(inputs):
            if a is not objs[i] or a.shape != shapes[i]:
                self._bind_input(i, a)
        n = _batch_size(rows, out)
        if out is not None:
            self._bind_outputs(out, n)
            self._run(self._ctl_out, self._ctl_out_addr, n)
            return out
        if self._own and self._own[0].shape[0] < n:
            self._reserve(n)
        self._run(self._ctl_own, self._ctl_own_addr, n)
        own = self._own
        if own and own[0].shape[0] == n:
            return [b.copy() for b in own]  # copy: the buffers are reused by the next call
        return [b[:n].copy() for b in own]

    def _run(self, ctl: np.ndarray, ctl_addr: int, n: int) -> None:
        """One C call over the whole batch."""
        if n == 0:
            return
        ctl[0] = n
        rc = self._entry(ctl_addr)
        if rc:
            where = f"item {rc - 1}" if rc > 0 else "allocating work memory"
            raise RuntimeError(f"{self.name}: native evaluation failed at {where}")

    def __call__(self, *inputs: object) -> list[np.ndarray]:
        """Single evaluation: 1-D inputs (or (rows, cols) matrices); outputs as (rows, cols)."""
        if len(inputs) != self.n_in:
            raise TypeError(f"{self.name}: expected {self.n_in} inputs, got {len(inputs)}")
        flat = [self._flat_input(i, a) for i, a in enumerate(inputs)]
        outs = self.batch(*flat)
        return [self.as_matrices(o, j)[0] for j, o in enumerate(outs)]

    def _flat_input(self, i: int, a: object) -> np.ndarray:
        """A single input as its column-major vector; a (rows, cols) array is a matrix."""
        arr = np.asarray(a, dtype=np.float64)
        if arr.ndim == 2 and arr.shape == self.in_shapes[i]:
            return arr.ravel(order="F")
        if arr.size != self.in_sizes[i]:
            raise ValueError(f"input {i}: expected {self.in_sizes[i]} values, got {arr.size}")
        return arr.reshape(-1)

    def as_matrices(self, arr: np.ndarray, j: int) -> np.ndarray:
        """Output j's (n, numel) rows as (n, rows, cols) matrices (a view when possible)."""
        rows, cols = self.out_shapes[j]
        arr = np.asarray(arr)
        if arr.ndim != 2 or arr.shape[1] != rows * cols:
            raise ValueError(f"output {j}: expected shape (n, {rows * cols}), got {arr.shape}")
        return arr.reshape(arr.shape[0], cols, rows).transpose(0, 2, 1)

    # -- casadi fallback -----------------------------------------------------------------------

    def _mapped(self, n: int) -> ca.Function:
        """`fn` mapped over n items, built once per n.

        No densifying needed here: `full()` densifies sparse results, and dense inputs are
        projected onto sparse ones exactly as the native wrapper does.
        """
        if n not in self._maps:
            self._maps[n] = self.fn.map(n)
        return self._maps[n]

    def _fallback_batch(self, inputs: tuple, out: list[np.ndarray] | None) -> list[np.ndarray]:
        """Same contract as `batch`, evaluated by casadi's virtual machine."""
        if len(inputs) != self.n_in:
            raise TypeError(f"{self.name}: expected {self.n_in} inputs, got {len(inputs)}")
        checked = [check_input(a, self.in_sizes[i], i) for i, a in enumerate(inputs)]
        n = _batch_size([c[1] for c in checked], out)
        if n == 0:
            results = [np.empty((0, s)) for s in self.out_sizes]
        else:
            args = [self._to_map(c[0], i, n, c[1] >= 0) for i, c in enumerate(checked)]
            raw = self._mapped(n).call(args)
            results = [self._from_map(r, j, n) for j, r in enumerate(raw)]
        if out is None:
            return results
        if len(out) != self.n_out:
            raise ValueError(f"out: expected {self.n_out} arrays, got {len(out)}")
        for j, (o, r) in enumerate(zip(out, results, strict=True)):
            check_output(o, n, self.out_sizes[j], j)[0][...] = r
        return out

    def _to_map(self, arr: np.ndarray, i: int, n: int, batched: bool) -> ca.DM:
        """Our rows -> map layout: items side by side, (rows, n*cols); shared stays (rows, cols)."""
        rows, cols = self.in_shapes[i]
        if not batched:
            return ca.DM(arr.reshape(cols, rows).T)
        return ca.DM(arr.reshape(n, cols, rows).transpose(2, 0, 1).reshape(rows, n * cols))

    def _from_map(self, dm: ca.DM, j: int, n: int) -> np.ndarray:
        """Map's (rows, n*cols) result -> (n, rows*cols) column-major rows."""
        rows, cols = self.out_shapes[j]
        full = np.asarray(dm.full()).reshape(rows, n, cols)
        return np.ascontiguousarray(full.transpose(1, 2, 0).reshape(n, rows * cols))
