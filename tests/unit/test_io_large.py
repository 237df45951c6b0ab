"""Large inputs and outputs: canonical numbers in every chunking, no extra copies, no
partial files."""

from __future__ import annotations

import io

import numpy as np
import pytest

from laptraj.constraints import read_constraints, resolve
from laptraj.io import text, write_atomic
from laptraj.io.csvfile import parse
from laptraj.io.memory import release_freed_memory
from laptraj.pipeline import build_pipeline, run_pipeline
from tests.unit.test_formats import edge_values

AWKWARD = [0.0, -0.0, 1e-05, -1e-05, 1e16, 1e-4, 9.999999999999999e-05, 1e10,
           9999999999.5, 1e-9, 9.999999999999999e-10, 1e-10, 5e-324,
           2.2250738585072014e-308, 1.7976931348623157e308, 2.0**53, 0.1, 1.5, 100.0]


def _expected(table: np.ndarray) -> bytes:
    return "".join(",".join(repr(v) for v in row) + "\n" for row in table.tolist()).encode()


def _written(table: np.ndarray, use_arrow: bool) -> bytes:
    buffer = io.BytesIO()
    text.write_rows(buffer, table, [False] * table.shape[1], None, use_arrow=use_arrow)
    return buffer.getvalue()


@pytest.mark.parametrize("rows", [1, 7, 64])
def test_chunk_size_never_changes_the_bytes(rows, monkeypatch):
    """Chunks of any size (threaded pyarrow chunks, repr chunks) write repr's text."""
    pytest.importorskip("pyarrow")
    values = np.concatenate([AWKWARD, edge_values(np.random.default_rng(7))[:600]])
    table = values[: len(values) // 3 * 3].reshape(-1, 3)
    expected = _expected(table)
    monkeypatch.setattr(text, "CHUNK_ROWS", rows)  # below it: the one-shot path
    monkeypatch.setattr(text, "ARROW_CHUNK_ROWS", rows)
    assert _written(table, False) == expected
    assert _written(table, True) == expected
    monkeypatch.setattr(text, "CHUNK_ROWS", 10**9)  # everything in one piece
    assert _written(table, True) == expected


def test_many_columns_and_awkward_values_on_both_paths():
    pytest.importorskip("pyarrow")
    rng = np.random.default_rng(11)
    table = rng.choice(np.array(AWKWARD), size=(40, 257)) * rng.choice([1.0, -1.0], (40, 257))
    expected = _expected(table)
    assert _written(table, False) == expected
    assert _written(table, True) == expected


@pytest.mark.parametrize("count", [0, 1, text.FEW_CELLS, text.FEW_CELLS + 1, 500])
def test_reformatted_cells_joined_or_masked_give_repr(count):
    """The few-cells join and the mask agree with repr at every count of fixed cells."""
    pytest.importorskip("pyarrow")
    rng = np.random.default_rng(count)
    values = rng.normal(size=1000) * 10.0
    values[rng.choice(1000, size=count, replace=False)] = rng.choice(AWKWARD, size=count)
    assert text.arrow_strings(values).to_pylist() == [repr(v) for v in values.tolist()]


def test_a_band_whose_probe_differs_falls_back_to_repr(monkeypatch):
    """A pyarrow writing another layout (here ``1E-05``, ``0#5``): every cell is repr's."""
    pytest.importorskip("pyarrow")
    import pyarrow.compute as pc

    real = pc.cast

    def other_layout(array, target, *args, **kwargs):
        out = real(array, target, *args, **kwargs)
        return pc.utf8_upper(pc.replace_substring(out, ".", "#")) if str(target) == "string" \
            else out

    monkeypatch.setattr(text, "_BANDS", None)
    monkeypatch.setattr(pc, "cast", other_layout)
    assert text.agreeing_bands() == ()
    values = edge_values(np.random.default_rng(2))[:900]
    assert text.arrow_strings(values).to_pylist() == [repr(v) for v in values.tolist()]


def test_the_agreeing_bands_are_checked_against_repr_cell_by_cell():
    """Inside the bands pyarrow's own text is kept: it must be repr's, decade by decade."""
    pa = pytest.importorskip("pyarrow")
    import pyarrow.compute as pc

    text._BANDS = None
    rng = np.random.default_rng(3)
    for low, high, fractional in text.agreeing_bands():
        top = min(high, 1e300)
        bottom = max(low, 5e-324)
        values = np.exp(rng.uniform(np.log(bottom), np.log(top), size=3000))
        values = values[(values >= low) & (values < high)]
        if fractional:
            values = values[values != np.trunc(values)]
        assert not text._differs(values).any()
        cast = pc.cast(pa.array(values), pa.string()).to_pylist()
        assert cast == [repr(v) for v in values.tolist()]


def test_an_interrupted_chunked_write_leaves_no_file(tmp_path, monkeypatch):
    """A writer failing after some chunks reached the temporary file leaves nothing."""
    monkeypatch.setattr(text, "CHUNK_ROWS", 4)
    table = np.arange(60.0).reshape(20, 3) + 0.5
    target = tmp_path / "out.csv"
    target.write_bytes(b"old\n")
    written = []

    def failing(stream):
        class Counting:
            def write(self, data):
                written.append(len(data))
                if len(written) == 3:
                    raise OSError(28, "No space left on device")
                return stream.write(data)

        text.write_rows(Counting(), table, [False] * 3, None, use_arrow=False)

    with pytest.raises(Exception, match="No space left"):
        write_atomic(target, failing, binary=True)
    assert len(written) == 3  # two chunks were written before the failure
    assert target.read_bytes() == b"old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["out.csv"]


@pytest.mark.parametrize("use_arrow", [False, True])
def test_read_points_are_read_only_and_the_pipeline_takes_them_without_a_copy(use_arrow):
    if use_arrow:
        pytest.importorskip("pyarrow")
    rows = "".join(f"{i * 0.1},{i * 0.2 + 1},{i * i * 0.01}\n" for i in range(50))
    trajectory = parse(("x,y,z\n" + rows).encode(), "a.csv", use_arrow=use_arrow)
    assert not trajectory.points.flags.writeable
    with pytest.raises(ValueError):
        trajectory.points[0, 0] = 1.0
    cset = read_constraints(io.StringIO("constraints:\n  - {index: 0, position: [0, 0, 0]}\n"
                                        "  - {index: 49, position: [5, 5, 5]}\n"), "c.yaml",
                            "yaml")
    resolved = resolve(cset, trajectory)
    state = run_pipeline(build_pipeline(stages=["align", "laplace"]), trajectory, resolved)
    assert state.original is trajectory.points or np.shares_memory(state.original,
                                                                   trajectory.points)
    np.testing.assert_allclose(state.points[[0, 49]], [[0, 0, 0], [5, 5, 5]], atol=1e-9)


def test_release_freed_memory_is_idempotent():
    first = release_freed_memory()
    assert release_freed_memory() == first
    assert isinstance(first, bool)


def test_small_plain_bodies_read_by_one_cast_equal_every_other_reader():
    pytest.importorskip("pyarrow")
    from laptraj.io import csvfile

    values = edge_values(np.random.default_rng(9))
    values = values[np.isfinite(values)][:2400].reshape(-1, 3)
    body = "".join(",".join(repr(v) for v in row) + "\n" for row in values.tolist()).encode()
    data = b"a,b,c\n" + body
    cells = csvfile._parse_cells(data, 6, 3)
    assert cells is not None
    np.testing.assert_array_equal(cells, values)
    assert np.array_equal(np.signbit(cells), np.signbit(values))  # -0.0 stays -0.0
    np.testing.assert_array_equal(csvfile._parse_arrow(data, 6, 3), values)
    np.testing.assert_array_equal(csvfile._parse_numpy(data, 6, 3, False), values)


@pytest.mark.parametrize("body", [
    b"1,2\n\n3,4\n", b"1,2\r\n3,4\r\n", b" 1,2\n3,4\n", b"1,2\n3,4", b"1,\n3,4\n",
    b"1,2,3\n4\n", b"1,2\n3,inf\n", b"1,2\n3,1e400\n", b"+1,.5\n1.,-0\n", b"1,2\n3,4 \n",
    b"1\n2,3,4\n", b"1,2\n3\n4\n", b"1\n2\n",
])
def test_unusual_small_bodies_leave_the_cast_and_read_as_before(body):
    """The one-cast reader refuses what it does not know; parse's result is unchanged."""
    pytest.importorskip("pyarrow")
    from laptraj.errors import InputError
    from laptraj.io import csvfile

    data = b"x,y\n" + body
    plain = body in (b"+1,.5\n1.,-0\n",)
    assert (csvfile._parse_cells(data, 4, 2) is not None) == plain
    results = []
    for use_arrow in (False, True):
        try:
            results.append(parse(data, "a.csv", use_arrow=use_arrow).points.tolist())
        except InputError as exc:
            results.append(str(exc))
    assert results[0] == results[1]


def test_one_band_tables_written_as_float_columns_give_repr():
    """Tables whose every magnitude lies in one agreeing band go to pyarrow's CSV writer as
    float columns (no string cast of their own); its text is repr's, in every band, and a
    table that leaves its band (a whole number, a magnitude outside) is still repr's."""
    pytest.importorskip("pyarrow")
    rng = np.random.default_rng(17)
    for low, high, fractional in text.agreeing_bands():
        top = min(high, 1e300)
        bottom = max(low, 1e-300)
        exponents = rng.uniform(np.log10(bottom), np.log10(top), size=(300, 3))
        table = np.clip(10.0**exponents * (1.0 + 1e-9), bottom, np.nextafter(top, 0.0))
        table *= rng.choice([1.0, -1.0], size=table.shape)
        if fractional:
            table[np.trunc(table) == table] += 0.5
        assert text._agrees(table.T.ravel())
        assert _written(table, True) == _expected(table)
        for odd in (0.0, 2.0, 1e-320, 3e20):
            mixed = table.copy()
            mixed[7, 1] = odd
            assert text._agrees(mixed.T.ravel()) == (not text._differs(mixed.T.ravel()).any())
            assert _written(mixed, True) == _expected(mixed)
