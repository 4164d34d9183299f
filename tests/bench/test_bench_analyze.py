"""``bench analyze`` through click's CliRunner, against the library's own numbers."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner

from bench.cli import cli
from virtual_hw import stability as st
from virtual_hw.stability_models import Strategy


def test_analyze_prints_tables_and_writes_plots(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["analyze", "--strategy", "both", "--kpp", "150",
                                      "--plot", str(tmp_path / "plots")])
    assert result.exit_code == 0, result.output
    out = result.output
    for heading in ("Table 2", "Table 3", "Fig. 8", "H-infinity", "Kpp region",
                    "Step response"):
        assert heading in out
    for strategy in Strategy:
        ideal = st.ideal_margins(strategy)
        assert f"{ideal.sigma_min:.4f}{ideal.phase_margin_deg:>9.2f}" in out
    region = st.kpp_region()
    assert f"({region.kpp_low:.2f}, {region.kpp_high:.2f})" in out
    assert "ratio 1.4142" in out
    pngs = sorted((tmp_path / "plots").glob("*.png"))
    assert [p.name for p in pngs] == ["fig8_backlash.png", "fig9_step.png", "sigma_min.png"]
    for png in pngs:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_analyze_rejects_bad_kpp() -> None:
    result = CliRunner().invoke(cli, ["analyze", "--kpp", "-3"])
    assert result.exit_code == 2
    assert "--kpp" in result.output
