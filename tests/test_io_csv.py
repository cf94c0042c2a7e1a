"""``rovctl.io.write_csv``: every float64 read back bit for bit, NaN and ±∞ written and read, the
header, blocks, and the atomic write (an interrupted write leaves the earlier file).

The reference for "exact" is the value itself: the file is read back by ``read_csv_table`` and by
``np.loadtxt`` (numpy's own parser, a second reader) and compared bit for bit (the int64 view),
so -0.0 ≠ 0.0 and the last ulp counts. Both paths of the writer run: orjson's (Ryu) when installed
and the plain-Python one (``repr``).
"""

from __future__ import annotations

import io

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import rovctl.io as rio
from rovctl.io import read_csv_table, write_csv

PATHS = ["python"] + (["orjson"] if rio._orjson is not None else [])

#: values where a short format loses the last digits, or that are special: the extremes of the
#: float64 range, subnormals, -0.0, integers beyond 2**53's neighbourhood, 0.1 + 0.2
SPECIAL = np.array([0.0, -0.0, 1.0, -1.0, 0.1, 0.1 + 0.2, 1 / 3, 2 / 3, np.pi, np.e, 1e-7, 1e16, 1e22, 2.0 ** 53,
                    2.0 ** 53 + 2, 123456789012345678.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
                    -1.7976931348623157e308, 9007199254740993.0, 0.7000000000006366, 975.9300000000001])


@pytest.fixture(params=PATHS)
def writer_path(request, monkeypatch):
    """Run the test on each of the writer's two paths."""
    if request.param == "python":
        monkeypatch.setattr(rio, "_orjson", None)
    return request.param


def _bits(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float).view(np.int64)


def _loadtxt(path) -> np.ndarray:
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def test_round_trip_is_bit_exact(tmp_path, writer_path):
    rng = np.random.default_rng(7)
    # every magnitude from subnormal to near the largest float, both signs, full 53-bit mantissas
    mags = rng.uniform(-1.0, 1.0, (500, 9)) * 10.0 ** rng.integers(-320, 308, (500, 9))
    data = np.column_stack([mags, np.resize(SPECIAL, (500, SPECIAL.size))])
    cols = [f"c{j}" for j in range(data.shape[1])]
    path = write_csv(tmp_path / "t.csv", cols, data)
    header, back = read_csv_table(path)
    assert header == cols
    np.testing.assert_array_equal(_bits(back), _bits(data))
    np.testing.assert_array_equal(_bits(_loadtxt(path)), _bits(data))


@settings(max_examples=60, deadline=None)
@given(hnp.arrays(np.float64, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=12),
                  elements=st.floats(allow_nan=False, allow_infinity=True, width=64)))
def test_round_trip_property(data):
    """Any finite or infinite float64 table reads back bit for bit, on both paths (NaN has its own test)."""
    cols = [f"c{j}" for j in range(data.shape[1])]
    saved = rio._orjson
    try:
        for lib in {saved, None}:
            rio._orjson = lib
            buf = io.BytesIO()
            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(rio, "atomic_write", lambda path, mode="w", **kw: _Keep(buf))
                write_csv("unused.csv", cols, data)
            back = np.loadtxt(io.BytesIO(buf.getvalue()), delimiter=",", skiprows=1, ndmin=2)
            np.testing.assert_array_equal(_bits(back), _bits(data))
    finally:
        rio._orjson = saved


@settings(max_examples=80, deadline=None)
@given(hnp.arrays(np.float64, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=12),
                  elements=st.floats(allow_nan=True, allow_infinity=False, width=64)))
def test_orjson_path_writes_the_nested_rows_bytes_nan_included(data):
    """The orjson path (a flat array, every m-th comma made a newline, a NaN's bytes overwritten with "nan")
    writes byte for byte what the rows as nested arrays with text replacements give (:func:`_nested`, the
    way it was written before), NaN anywhere (first value, whole rows and columns) included, and reads back
    bit for bit."""
    if rio._orjson is None:
        pytest.skip("orjson not installed")
    data = np.ascontiguousarray(data)
    text = rio._exact_block(data)
    assert text == _nested(data)
    back = np.loadtxt(io.BytesIO(text), delimiter=",", ndmin=2)
    assert np.array_equal(np.isnan(back), np.isnan(data))
    np.testing.assert_array_equal(_bits(back[~np.isnan(back)]), _bits(data[~np.isnan(data)]))


@settings(max_examples=80, deadline=None)
@given(hnp.arrays(np.float64, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=12),
                  elements=st.floats(allow_nan=True, allow_infinity=True, width=64)),
       st.lists(st.integers(0, 12), max_size=4))
@example(np.array([[1e-05, np.inf], [2.5e-07, -np.inf], [3e-9, np.nan]]), [1])  # the notations repr writes otherwise
def test_a_table_s_bytes_do_not_depend_on_where_it_is_cut_nan_and_infinity_included(data, cuts):
    """Each value as orjson formats it alone (a second formatting, value by value), ``nan``, ``inf`` and
    ``-inf`` for the specials, is what a block gives — and what the same rows cut into any blocks give, as the
    writer cuts a table into blocks and the blocks into the shares of several processes. (A block holding ±∞
    used to take ``repr``'s notation, ``1e-05`` where the others have ``0.00001``: a table's bytes then
    depended on where it was cut, so on the number of cores.)"""
    if rio._orjson is None:
        pytest.skip("orjson not installed")
    data = np.ascontiguousarray(data)

    def one(v: float) -> bytes:
        if np.isnan(v):
            return b"nan"
        if np.isinf(v):
            return b"inf" if v > 0 else b"-inf"
        return rio._orjson.dumps(v)

    expected = b"".join(b",".join(one(v) for v in row) + b"\n" for row in data.tolist())
    assert rio._exact_block(data) == expected
    edges = sorted({min(c, data.shape[0]) for c in cuts} | {0, data.shape[0]})
    parts = [rio._exact_block(np.ascontiguousarray(data[a:b])) for a, b in zip(edges[:-1], edges[1:])]
    assert b"".join(parts) == expected
    back = np.loadtxt(io.BytesIO(expected), delimiter=",", ndmin=2)
    assert np.array_equal(back, data, equal_nan=True)
    num = ~np.isnan(data)  # a NaN's sign is not written
    np.testing.assert_array_equal(np.signbit(back[num]), np.signbit(data[num]))


def _nested(block) -> bytes:
    """A second formatting of a finite-or-NaN block: orjson's nested rows, ``"],["`` → newline, null → nan."""
    return rio._orjson.dumps(block, option=rio._orjson.OPT_SERIALIZE_NUMPY)[2:-2].replace(
        b"],[", b"\n").replace(b"null", b"nan") + b"\n"


def test_orjson_path_nan_patterns():
    """The NaN patterns a log has (whole columns, the very first value, a single column) against :func:`_nested`."""
    if rio._orjson is None:
        pytest.skip("orjson not installed")
    rng = np.random.default_rng(11)
    cases = []
    a = rng.standard_normal((50, 7)); a[:, 3] = np.nan; a[0, 0] = np.nan; a[10] = np.nan; cases.append(a)
    cases.append(np.full((4, 3), np.nan))
    b = rng.standard_normal((9, 1)); b[::2] = np.nan; cases.append(b)
    cases.append(np.array([[np.nan]]))
    for c in cases:
        assert rio._exact_block(np.ascontiguousarray(c)) == _nested(c)


class _Keep:
    """A stand-in for atomic_write that writes to a BytesIO (the property test makes many files)."""

    def __init__(self, buf):
        self.buf = buf

    def __enter__(self):
        return self.buf

    def __exit__(self, *exc):
        return False


def test_nan_and_inf_are_written_and_read(tmp_path, writer_path):
    data = np.array([[np.nan, np.inf, -np.inf, 1.5], [2.0, np.nan, 0.25, -np.inf]])
    path = write_csv(tmp_path / "t.csv", ["a", "b", "c", "d"], data)
    lines = path.read_text().splitlines()
    assert lines[1].split(",") == ["nan", "inf", "-inf", "1.5"]
    assert lines[2].split(",") == ["2.0", "nan", "0.25", "-inf"]
    _, back = read_csv_table(path)
    np.testing.assert_array_equal(back, data)  # NaN equals NaN here; ±∞ by value


def test_nan_only_block_and_inf_in_one_block(tmp_path, monkeypatch, writer_path):
    """Blocks are formatted one by one: a block with ∞ (Python path) next to blocks without it
    (orjson's, when installed) gives the same values as one block."""
    monkeypatch.setattr(rio, "_CSV_WRITE_BLOCK", 6)  # 3 rows of 2 columns per block
    rng = np.random.default_rng(3)
    data = rng.standard_normal((10, 2))
    data[4, 1] = np.inf
    data[7:, :] = np.nan
    path = write_csv(tmp_path / "t.csv", ["a", "b"], data)
    assert len(path.read_text().splitlines()) == 11
    _, back = read_csv_table(path)
    assert np.array_equal(back, data, equal_nan=True)
    fin = np.isfinite(data)
    np.testing.assert_array_equal(_bits(back[fin]), _bits(data[fin]))


def test_header_rows_and_empty_table(tmp_path, writer_path):
    cols = ["t", "x", "theta_hat_M_11"]
    data = np.arange(12.0).reshape(4, 3)
    text = write_csv(tmp_path / "t.csv", cols, data).read_text()
    assert text.splitlines()[0] == "t,x,theta_hat_M_11"
    assert text.endswith("\n") and text.count("\n") == 5
    assert write_csv(tmp_path / "e.csv", cols, np.empty((0, 3))).read_text() == "t,x,theta_hat_M_11\n"
    flat = write_csv(tmp_path / "f.csv", cols, np.arange(6.0))  # 1-D: rows of len(columns)
    assert read_csv_table(flat)[1].shape == (2, 3)
    with pytest.raises(ValueError, match="3 columns named but data has 2"):
        write_csv(tmp_path / "bad.csv", cols, np.zeros((2, 2)))


def test_fmt_matches_savetxt(tmp_path):
    """An explicit printf format writes what np.savetxt (the reference) writes with it."""
    rng = np.random.default_rng(5)
    data = rng.standard_normal((50, 4)) * 1e3
    data[3, 2], data[9, 0] = np.nan, -np.inf
    ours = write_csv(tmp_path / "a.csv", list("abcd"), data, fmt="%.6g").read_text()
    buf = io.StringIO()
    np.savetxt(buf, data, delimiter=",", fmt="%.6g")
    assert ours == "a,b,c,d\n" + buf.getvalue()


def test_exact_digits_beat_ten(tmp_path):
    """The reason for the change (issue 15): 10 significant digits do not give the value back."""
    x = np.array([[0.7000000000006366, 1 / 3]])
    assert float("%.10g" % x[0, 0]) != x[0, 0]
    _, back = read_csv_table(write_csv(tmp_path / "t.csv", ["a", "b"], x))
    np.testing.assert_array_equal(_bits(back), _bits(x))


def test_interrupted_write_leaves_the_earlier_file(tmp_path, monkeypatch, writer_path):
    path = tmp_path / "timeseries.csv"
    write_csv(path, ["a"], np.array([[1.0], [2.0]]))
    earlier = path.read_bytes()
    monkeypatch.setattr(rio, "_CSV_WRITE_BLOCK", 2)
    calls = []
    real = rio._exact_block

    def interrupted(block):
        calls.append(len(block))
        if len(calls) == 3:
            raise KeyboardInterrupt  # e.g. Ctrl-C half way through the log
        return real(block)

    monkeypatch.setattr(rio, "_exact_block", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_csv(path, ["a"], np.arange(10.0).reshape(-1, 1))
    assert len(calls) == 3  # it was interrupted with two blocks written
    assert path.read_bytes() == earlier
    assert sorted(p.name for p in tmp_path.iterdir()) == ["timeseries.csv"]  # no temporary file left


def test_pandas_reads_it(tmp_path):
    pd = pytest.importorskip("pandas")
    data = np.array([[0.1 + 0.2, np.nan, -np.inf], [5e-324, -0.0, 1e22]])
    path = write_csv(tmp_path / "t.csv", ["a", "b", "c"], data)
    frame = pd.read_csv(path)
    assert list(frame.columns) == ["a", "b", "c"]
    got = frame.to_numpy(dtype=float)
    assert np.array_equal(got, data, equal_nan=True)
