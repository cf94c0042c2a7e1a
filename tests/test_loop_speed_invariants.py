"""The compiled loop's C driver and its shortcuts give the numbers of what they replace (issue 13).

References, each independent of the code under test:

* the C chunk loop (:func:`rovctl.vessel.codegen.chunk_loop`) against the same step evaluated sample by
  sample in CasADi's virtual machine from Python — the same IEEE operations in the same order, so equal
  to the last bit (``==``: any driver error, a column read from the wrong offset, a state not carried, a row
  written to the wrong place, moves them by far more than rounding);
* the inline ``fmin``/``fmax`` of the loop's C against libm's own ``fmin``/``fmax`` (called through
  ctypes) on every pairing of special values (±0, ±inf, NaN, equal values), compared bit for bit;
* the split loop (``pre`` up to a controller Python calls, then the rest) against the unsplit step in the
  virtual machine, bit for bit; the NMPC survey built on it is checked against the Python engine, column by
  column, in ``tests/test_nmpc_compiled_loop.py``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import struct

import casadi as ca
import numpy as np
import pytest

from rovctl.mission.compiled import RowLog
from rovctl.vessel.codegen import chunk_loop


def _toy():
    """A period step with the loop's shape: a state, per-sample inputs, two constants (one a matrix),
    saturations (fmin/fmax), trigonometry and an if_else — step(z[3], u[2], a[2×2], b) -> (z_next, row[4])."""
    z, u, a, b = ca.SX.sym("z", 3), ca.SX.sym("u", 2), ca.SX.sym("a", 2, 2), ca.SX.sym("b")
    v = ca.mtimes(a, z[0:2]) + u
    sat = ca.fmin(ca.fmax(v, -b), b)
    z_next = ca.vertcat(sat[0] + 0.1 * ca.sin(z[2]), sat[1] * ca.cos(z[0]), ca.if_else(u[0] > 0, z[2] + 1, z[2] - 0.5))
    row = ca.vertcat(z, ca.hypot(sat[0], sat[1]))
    return ca.Function("toy_step", [z, u, a, b], [z_next, row], ["z", "u", "a", "b"], ["z_next", "row"])


def test_chunk_loop_equals_the_step_sample_by_sample():
    step, chunk = _toy(), 7
    native = chunk_loop("test_toy_loop", step, chunk)
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(2, 2)), 0.8
    native.set_input(2, a.ravel(order="F"))
    native.set_input(3, b)
    z = rng.normal(size=3)
    for _ in range(3):  # consecutive chunks: the state carried from call to call
        u = rng.normal(size=(2, chunk))
        z_end, rows = (np.array(o) for o in native.call_first(z, u.ravel(order="F")))
        zr, ref_rows = z, []
        for i in range(chunk):
            zr, r = step(zr, u[:, i], a, b)
            ref_rows.append(np.array(r).ravel())
        assert np.array_equal(rows.T, np.array(ref_rows)) and np.array_equal(z_end.ravel(), np.array(zr).ravel())
        z = z_end.ravel()


def test_chunk_loop_writes_rows_into_the_caller_s_buffer():
    """Rows written in place (a slice of a run's log) are the rows the loop returns in its own buffer."""
    step, chunk = _toy(), 5
    native = chunk_loop("test_toy_loop", step, chunk)
    native.set_input(2, np.eye(2).ravel())
    native.set_input(3, 2.0)
    u = np.linspace(-1, 1, 2 * chunk)
    own = np.array(native.call_first(np.ones(3), u)[1]).T.copy()
    log = RowLog(4, chunk, 3 * chunk, rows=chunk)  # room for one chunk: the next two grow it
    for _ in range(3):
        native.set_output(1, log.next().reshape(-1))
        native.call_first(np.ones(3), u)
    assert log.rows().shape == (3 * chunk, 4)
    for k in range(3):
        assert np.array_equal(log.rows()[k * chunk:(k + 1) * chunk], own)


def test_split_chunk_loop_continues_from_the_carry():
    """``pre``/``post``: the first sample of a call continues from the carry the last call ended with
    (``first`` = 1: only the carry, nothing advanced), and the whole equals the unsplit step."""
    step, chunk = _toy(), 4
    z, u, a, b = (ca.SX.sym(step.name_in(i), step.sparsity_in(i)) for i in range(4))
    zn, row = step(z, u, a, b)
    pre_out = ca.vertcat(row, ca.sin(z[2]))  # the part "before the controller", carried
    c = ca.SX.sym("carry", pre_out.numel())
    pre = ca.Function("toy_pre", [z, u, a, b], [pre_out])
    post = ca.Function("toy_post", [z, u, a, b, c], [zn, c[0:4]])  # the row: from the carry
    native = chunk_loop("test_toy_split", post, chunk, pre=pre)
    a_v = np.array([[0.9, 0.2], [-0.1, 1.1]])
    native.set_input(2, a_v.ravel(order="F"))
    native.set_input(3, 1.5)
    rng = np.random.default_rng(5)
    zc = rng.normal(size=3)
    us = rng.normal(size=(2, 3 * chunk + 1))
    native.set_input(5, 1.0)  # first
    carry = np.array(native.call_first(zc, us[:, 0:chunk + 1].ravel(order="F"))[2]).ravel().copy()
    assert np.array_equal(carry, np.array(pre(zc, us[:, 0], a_v, 1.5)).ravel())
    native.set_input(5, 0.0)
    zr = zc.copy()
    for k in range(3):
        native.set_input(4, carry)
        cols = us[:, k * chunk:(k + 1) * chunk + 1]
        out = [np.array(o) for o in native.call_first(zc, cols.ravel(order="F"))]
        zc, rows, carry = out[0].ravel(), out[1], out[2].ravel().copy()
        for i in range(chunk):
            zr, r = step(zr, cols[:, i], a_v, 1.5)
            assert np.array_equal(rows[:, i], np.array(r).ravel())
        assert np.array_equal(zc, np.array(zr).ravel())
        assert np.array_equal(carry, np.array(pre(zr, cols[:, chunk], a_v, 1.5)).ravel())


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


def test_inline_fmin_fmax_are_libm_s_bit_for_bit():
    libm = ctypes.CDLL(ctypes.util.find_library("m"))
    for f in (libm.fmin, libm.fmax):
        f.restype, f.argtypes = ctypes.c_double, [ctypes.c_double, ctypes.c_double]
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    # the loop's z is (x, y), u unused; the row holds fmin and fmax of the pair
    step = ca.Function("minmax_step", [ca.vertcat(x, y), ca.SX.sym("u")], [ca.vertcat(x, y),
                                                                           ca.vertcat(ca.fmin(x, y), ca.fmax(x, y))])
    native = chunk_loop("test_minmax_loop", step, 1)
    specials = [0.0, -0.0, 1.0, -1.0, 2.5, np.inf, -np.inf, np.nan, -np.nan]
    for p in specials:
        for q in specials:
            row = np.array(native.call_first(np.array([p, q]), np.zeros(1))[1]).ravel()
            assert _bits(row[0]) == _bits(libm.fmin(p, q)), ("fmin", p, q)
            assert _bits(row[1]) == _bits(libm.fmax(p, q)), ("fmax", p, q)


@pytest.mark.parametrize("n_max", [1, 9, 10, 11, 37])
def test_row_log_keeps_every_row_through_growth(n_max):
    log = RowLog(3, 5, n_max, rows=5)
    k = 0
    while k < n_max:
        log.next()[:] = np.arange(k, k + 5)[:, None] * np.ones(3)
        k += 5
    assert log.data.shape[0] == -(-n_max // 5) * 5  # never beyond the bound in whole chunks
    assert np.array_equal(log.rows(n_max)[:, 0], np.arange(n_max))


def test_the_sx_step_s_c_loses_every_pointer_test_and_mx_c_keeps_its_own(tmp_path):
    """:func:`rovctl.vessel.codegen._unchecked_pointers`: the toy step's generated C reads every input nonzero
    behind ``arg[i]? … : 0`` and writes every output nonzero behind ``if (res[i]!=0)`` (counted from CasADi's
    own C, the reference); after the edit none is left and each read or write is still there, unguarded. MX
    code (which passes NULL between its own calls) comes back unchanged; the loop of the edited SX step is
    checked value for value above (:func:`test_chunk_loop_equals_the_step_sample_by_sample`)."""
    import re

    from rovctl.vessel.codegen import _unchecked_pointers, generate

    sx_c = generate([_toy()], "toy_sx", tmp_path)[0].read_text()
    reads = len(re.findall(r"arg\[\d+\]\? arg\[\d+\]\[\d+\] : 0", sx_c))
    writes = len(re.findall(r"if \(res\[\d+\]!=0\) res\[\d+\]\[\d+\]=", sx_c))
    assert reads >= 9 and writes >= 7  # z, u, a, b: 3 + 2 + 4 + 1 reads at least once; 3 + 4 outputs
    out = _unchecked_pointers(sx_c)
    assert not re.search(r"arg\[\d+\] *\?|res\[\d+\] *!= *0", out)
    assert len(re.findall(r"=arg\[\d+\]\[\d+\]|[^?] arg\[\d+\]\[\d+\]", out)) >= 1
    assert len(re.findall(r"\bres\[\d+\]\[\d+\]=", out)) == writes
    z = ca.MX.sym("z", 3)
    inner = _toy()
    mx = ca.Function("toy_mx", [z], [inner(z, ca.DM.zeros(2), ca.DM.eye(2), 1.0)[0]])
    mx_c = generate([mx, inner], "toy_mx", tmp_path / "mx")[0].read_text()
    assert _unchecked_pointers(mx_c) == mx_c


def test_a_step_with_another_output_count_is_refused():
    """A third output of the step would be written through the NULL the library's caller passes for it (the
    step's C does not test its pointers): refused before anything is built."""
    z, u, a, b = ca.SX.sym("z", 3), ca.SX.sym("u", 2), ca.SX.sym("a", 2, 2), ca.SX.sym("b")
    step = ca.Function("toy3", [z, u, a, b], [z, z[0:2], b])
    with pytest.raises(ValueError, match="3 outputs"):
        chunk_loop("test_toy3", step, 4)
