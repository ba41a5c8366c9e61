"""Metabolic-cart files: the three vendors' layouts (synthetic files, ``cart_fixtures``), units, the errors that name
file, row and field, and the cross-correlation lag on signals with a known shift."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from backend.services.exports.cart_import import CartFileError, read_cart_file, xcorr_lag
from tests.unit.exports.cart_fixtures import synthetic_breaths, write_cortex_csv, write_cosmed_xlsx, write_vyntus_csv


@pytest.fixture(scope="module")
def breaths() -> dict[str, np.ndarray]:
    return synthetic_breaths()


def test_three_vendor_layouts_give_the_same_breaths(tmp_path: Path, breaths: dict[str, np.ndarray]) -> None:
    t, v, hr, wr = breaths["t_s"], breaths["vo2_ml_min"], breaths["hr_bpm"], breaths["wr_w"]
    cosmed = read_cart_file(str(write_cosmed_xlsx(tmp_path / "a.xlsx", t, v, hr, wr)), "a.xlsx")
    cortex = read_cart_file(str(write_cortex_csv(tmp_path / "b.csv", t, v, hr)), "b.csv")
    vyntus = read_cart_file(str(write_vyntus_csv(tmp_path / "c.csv", t, v, wr)), "c.csv")
    assert (cosmed.vendor, cortex.vendor, vyntus.vendor) == ("cosmed", "cortex", "vyntus")
    assert cosmed.header_row == 1 and cortex.header_row == 5
    np.testing.assert_allclose(cosmed.t_s, np.round(t), atol=1e-9)  # hh:mm:ss: whole seconds
    np.testing.assert_allclose(cortex.t_s, np.round(t, 1), atol=1e-6)  # hh:mm:ss,s with a decimal comma
    np.testing.assert_allclose(vyntus.t_s, np.round(t, 2), atol=1e-9)
    np.testing.assert_allclose(cosmed.vo2_ml_min, np.round(v, 1), atol=1e-9)
    np.testing.assert_allclose(cortex.vo2_ml_min, np.round(v / 1000, 4) * 1000, atol=1e-6)  # l/min -> mL/min
    np.testing.assert_allclose(vyntus.vo2_ml_min, np.round(v, 1), atol=1e-9)
    np.testing.assert_allclose(cosmed.columns["wr"], np.round(wr))
    np.testing.assert_allclose(cortex.columns["hr"], np.round(hr))
    assert np.all(np.isnan(vyntus.columns["hr"]))  # an empty HR column is missing, not an error


def test_bad_cells_name_file_row_and_field(tmp_path: Path, breaths: dict[str, np.ndarray]) -> None:
    path = write_vyntus_csv(tmp_path / "v.csv", breaths["t_s"], breaths["vo2_ml_min"])
    lines = path.read_text().splitlines()
    cells = lines[3].split("\t")
    cells[1] = "1O5.2"
    lines[3] = "\t".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(CartFileError) as err:
        read_cart_file(str(path), "v.csv")
    assert (err.value.file, err.value.row, err.value.field) == ("v.csv", 4, "V'O2")
    assert "'1O5.2' is not a number" in str(err.value)

    lines = write_vyntus_csv(tmp_path / "w.csv", breaths["t_s"], breaths["vo2_ml_min"]).read_text().splitlines()
    lines[6], lines[7] = lines[7], lines[6]
    (tmp_path / "w.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(CartFileError, match=r"w.csv, row 8, field 't': time goes back"):
        read_cart_file(str(tmp_path / "w.csv"), "w.csv")

    (tmp_path / "n.csv").write_text("name;value\nPatient;P001\n")
    with pytest.raises(CartFileError, match="n.csv, field 'VO2': no breath table found"):
        read_cart_file(str(tmp_path / "n.csv"), "n.csv")
    (tmp_path / "x.xlsx").write_bytes(b"PK\x03\x04 not really a workbook")
    with pytest.raises(CartFileError, match="x.xlsx: not a readable XLSX workbook"):
        read_cart_file(str(tmp_path / "x.xlsx"), "x.xlsx")
    with pytest.raises(CartFileError, match="field 'vendor'"):
        read_cart_file(str(tmp_path / "n.csv"), "n.csv", vendor="medgraphics")


def test_xcorr_finds_a_known_shift() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 900.0, 0.2)
    steps = np.repeat(rng.choice([20.0, 50.0], 30), int(len(t) / 30) + 1)[: len(t)]
    t_b = np.sort(rng.uniform(0, 900, 300))  # irregular samples (breaths), clock 1234.4 s ahead
    b = np.interp(t_b - 37.0, t, steps) + rng.normal(0, 0.5, t_b.size)  # 37 s behind, like VO2
    lag, r = xcorr_lag(t, steps, t_b + 1234.4, b)
    assert lag == pytest.approx(1234.4 + 37.0, abs=0.6) and r > 0.9
    with pytest.raises(ValueError, match="do not overlap"):  # within 600 s no lag overlaps enough
        xcorr_lag(t, steps, t_b + 1234.4, b, max_lag_s=600)


def test_the_committed_synthetic_files_read_as_their_vendor() -> None:
    """``fixtures/synthetic_*``: 60 synthetic breaths (``synthetic_breaths(60, seed=0)``) in each layout, kept in
    the repository so that the layouts can be seen; synthetic, not vendor files."""
    d = Path(__file__).parent / "fixtures"
    want = synthetic_breaths(n=60, seed=0)
    for name, vendor in (("synthetic_cosmed_omnia.xlsx", "cosmed"), ("synthetic_cortex_metasoft.csv", "cortex"),
                         ("synthetic_vyntus_sentrysuite.csv", "vyntus")):
        got = read_cart_file(str(d / name), name)
        assert got.vendor == vendor and got.t_s.size == 60
        np.testing.assert_allclose(got.vo2_ml_min, want["vo2_ml_min"], atol=0.06)
