"""Figures come out as non-empty PNGs; reports link them relatively and format tables."""
import numpy as np
import pytest

from jaxdem_pod.app import plots, report

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_png(path):
    data = path.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 5000


def beam_positions(n=400, seed=0):
    rng = np.random.default_rng(seed)
    y = rng.uniform(-0.2, 0.2, n)
    r = 0.02241 * np.sqrt(rng.random(n))
    a = rng.uniform(0, 2 * np.pi, n)
    return np.column_stack([r * np.cos(a), y, r * np.sin(a)])


def test_pod_values(tmp_path):
    values = 1.867e-3 * np.exp(-0.2 * np.arange(150))
    paper = {"paper": [1.867e-3, 5.438e-4, 2.086e-5, 3.243e-6, 2.217e-6, 8.367e-7]}
    assert_png(plots.plot_pod_values(values, tmp_path / "pov.png", reference=paper))
    assert_png(plots.plot_pod_values(values, tmp_path / "pov_sum.png", normalisation="sum"))
    with pytest.raises(ValueError):
        plots.plot_pod_values(values, tmp_path / "x.png", normalisation="max")


@pytest.mark.parametrize("flat", [True, False])
def test_mode_shapes(tmp_path, flat):
    x = beam_positions()
    # bending-like modes: amplitude grows along y like (y + 0.2)^k
    phi = np.stack([np.outer((x[:, 1] + 0.2) ** k, [0, 0, 1]) for k in range(1, 7)], axis=-1)
    modes = phi.reshape(-1, 6) if flat else phi
    path = plots.plot_mode_shapes(x, modes, tmp_path / "modes.png",
                                  pod_values=[1.867e-3, 5.438e-4, 2.086e-5, 3.243e-6, 2.217e-6, 8.367e-7])
    assert_png(path)


def test_mode_shapes_compact_specimen_uses_grid(tmp_path):
    rng = np.random.default_rng(1)
    x = rng.uniform([-0.1, -0.06, -0.012], [0.1, 0.06, 0.012], (300, 3))
    assert_png(plots.plot_mode_shapes(x, rng.normal(size=(900, 4)), tmp_path / "plate.png",
                                      n=4, view_axes=(0, 1)))


def test_probe_histories_stress_strain_time_series_and_bars(tmp_path):
    t = np.arange(600) * 7.545e-6
    z = 8e-5 * np.sin(2 * np.pi * 2.5e3 * t)
    series = {label: {"displacement": s * z, "velocity": s * np.gradient(z, t),
                      "acceleration": s * np.gradient(np.gradient(z, t), t),
                      "kinetic_energy": s * 1e-3 * np.gradient(z, t) ** 2}
              for label, s in (("full", 1.0), ("reduced, 20 modes", 0.9))}
    series["damped"] = {"displacement": 0.5 * z}
    assert_png(plots.plot_probe_histories(t, series, tmp_path / "probe.png"))

    strain = np.linspace(0, 2e-4, 100)
    stress = 24e9 * strain * np.exp(-strain / 1e-4)
    curves = {"full order": (strain, stress), "reduced": (strain, 0.95 * stress)}
    assert_png(plots.plot_stress_strain(curves, tmp_path / "ss.png", "uniaxial tension"))

    assert_png(plots.plot_time_series(t, {"full": np.abs(z), "reduced": np.abs(z) + 1e-7},
                                      tmp_path / "uy.png", "|u_y| of P [m]", "probe P", logy=True))
    assert_png(plots.plot_table_bars([5, 10, 20, 50, 100], [1.2, 0.4, np.nan, 0.3, 0.3],
                                     [1.1178, 0.3339, 0.3313, 0.3270, 0.3181],
                                     tmp_path / "bars.png", "RMSE [%]", xlabel="modes"))
    assert_png(plots.plot_table_bars(["a", "b"], [1, 2], None, tmp_path / "bars1.png", "x [-]"))


def test_markdown_table_formatting():
    table = report.markdown_table(["modes", "RMSE [%]", "paper", "note"],
                                  [[5, 1.117812, np.float64(1.1178), None],
                                   [np.int64(10), 0.000123456, float("nan"), "a|b"],
                                   [True, 12345.678, 1e-12, ""]])
    assert table.splitlines() == [
        "| modes | RMSE [%] | paper | note |",
        "|---|---|---|---|",
        "| 5 | 1.118 | 1.118 | – |",
        r"| 10 | 0.0001235 | nan | a\|b |",
        "| True | 1.235e+04 | 1e-12 |  |",
    ]
    assert "| 1.1178 |" in report.markdown_table(["x"], [[1.1178]], digits=5)
    with pytest.raises(ValueError):
        report.markdown_table(["a", "b"], [[1]])


def test_write_report_links_figures_relatively(tmp_path):
    fig = tmp_path / "figures" / "pov.png"
    fig.parent.mkdir()
    fig.write_bytes(PNG_MAGIC)
    path = report.write_report(tmp_path / "out" / "report.md", "Beam",
                               [("POD values", "Text *here*.\n", [fig]),
                                ("Table", report.markdown_table(["a"], [[1.0]]), [])])
    text = path.read_text()
    assert text.startswith("# Beam\n")
    assert "## POD values" in text and "Text *here*." in text and "| a |" in text
    assert "![pov](../figures/pov.png)" in text


def test_plan_view_and_history_panels(tmp_path):
    rng = np.random.default_rng(2)
    x = np.column_stack([rng.uniform(-0.1, 0.1, 500), rng.uniform(-0.06, 0.06, 500), rng.uniform(-0.01, 0.01, 500)])
    path = plots.plot_plan_view(x, {"fixed": (np.flatnonzero(np.abs(x[:, 0]) > 0.09), "tab:blue", 8),
                                    "driven": (np.flatnonzero(x[:, 1] > 0.05), "tab:red", 10)},
                                (3, "probe Q"), tmp_path / "sub" / "plan.png", title="plate")
    assert path == tmp_path / "sub" / "plan.png"
    assert_png(path)
    t = np.arange(200) * 6.5e-7
    panels = {f"rho = {d:g}": {"full order": (t, np.sin(t * d)), "ROM": (t[::2], np.sin(t[::2] * d))}
              for d in (3680.0, 4200.0)}
    assert_png(plots.plot_history_panels(panels, tmp_path / "panels.png", "u_z [m]", "histories",
                                         reference="full order"))
    assert_png(plots.plot_history_panels(panels, tmp_path / "log.png", "KE [J]", "energies", logy=True))
