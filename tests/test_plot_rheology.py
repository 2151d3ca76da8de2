"""Composite rheology figures (Fig. 4, Figs. S6-S8, S12): what each draws, files written.

One small stored sweep (3D, L = 6, φ0 = 0 and 0.3, one seed, both G methods,
dε = 0.05 to ε = ±0.2) is built once for the module; seeds, κ series and
other protocols are made from its rows by copying them with changed
parameters, which costs nothing.
"""

import copy
import json

import matplotlib
import numpy as np
import pytest
from matplotlib import pyplot as plt

from asestiff import RheologySweep, plot, store
from asestiff.analysis import critical_extension_strain, rheology_curves

matplotlib.use("Agg")  # the tests never open a window, whatever MPLBACKEND says

#: Plotted values are the stored ones through a division or a mean of equal
#: floats: equal to rounding.
PLOT_RTOL = 1e-12
#: Predicted ε_c of the φ0 = 0.3 curve (any negative number inside the sweep works).
EPS_C = {0.0: float("nan"), 0.3: -0.15}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def rows(tmp_path_factory):
    db = tmp_path_factory.mktemp("rheology") / "fiber.db"
    RheologySweep([0.0, 0.3], L=6, samples=1, db=db,
                  protocol=dict(d_eps=0.05, eps_min=-0.2, eps_max=0.2,
                                method=["finite-difference", "hessian"]),
                  workers=1, progress=False).run()
    out = store.read_rows(db)
    assert len(out) == 4  # 2 φ0 × 2 branches
    return out


@pytest.fixture(scope="module")
def curves(rows):
    return rheology_curves(rows)


def _variant(rows, **changes):
    """Deep copies of the rows with parameters changed (a new sample in all but name);
    ``G_scale`` multiplies every stored G column."""
    scale = changes.pop("G_scale", 1.0)
    out = []
    for row in rows:
        new = copy.deepcopy(row)
        new.update(changes)
        for name in ("G", "G_fd", "G_hessian"):
            if name in new["data"]["steps"]:
                new["data"]["steps"][name] = np.asarray(new["data"]["steps"][name]) * scale
        out.append(new)
    return out


def _lines(ax, gid="curve"):
    return [line for line in ax.lines if line.get_gid() == gid]


@pytest.fixture
def captured(monkeypatch):
    """The figures rheology_figures would write, by file name; nothing is rendered
    (rendering is most of the cost; test_figures_written writes real files)."""
    figures = {}

    def capture(fig, path, dpi=200, *, close=False, source=None, keep=None):
        figures[path.name] = fig
        return path

    monkeypatch.setattr(plot.fig4, "save_figure", capture)  # where rheology_figures finds it
    yield figures
    for fig in figures.values():
        plt.close(fig)


def _ext(curves):
    c = next(c for c in curves if c["phi0"] == 0.0)
    return critical_extension_strain(c["eps"], c["G"], c["stretch_fraction"])


# -- files ----------------------------------------------------------------------------

def test_figures_written(rows, curves, tmp_path):
    open_before = set(plt.get_fignums())
    paths = plot.rheology_figures(rows, tmp_path, eps_c=EPS_C, eps_c_ext=_ext(curves), dpi=50,
                                  prefix="t_")
    assert [p.name for p in paths] == ["t_fig4a_G.png", "t_fig4b_HS.png", "t_fig4c_collapse.png",
                                       "t_fig4d_map.png", "t_G_methods.png", "t_extension_G.png",
                                       "t_s11_stretch.png"]
    for path in paths:
        assert path.parent == tmp_path
        data = path.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 1000
    assert set(plt.get_fignums()) == open_before  # every figure closed


def test_optional_figures_need_their_inputs(rows, captured, tmp_path):
    names = [p.name for p in plot.rheology_figures(rows, tmp_path, dpi=50)]
    assert names == ["fig4a_G.png", "fig4b_HS.png", "fig4d_map.png", "G_methods.png",
                     "s11_stretch.png"]
    # S11 needs the fibres' own max stretch (rows of asestiff < 0.5 lack it)
    older = _variant(rows)
    for row in older:
        del row["data"]["steps"]["max_stretch_fibers"]
    assert "s11_stretch.png" not in [p.name for p in plot.rheology_figures(older, tmp_path,
                                                                           dpi=50)]


def test_one_method_has_no_methods_figure(rows, captured, tmp_path):
    one = _variant(rows)
    for row in one:
        del row["data"]["steps"]["G_hessian"]
    names = [p.name for p in plot.rheology_figures(one, tmp_path, dpi=50)]
    assert "G_methods.png" not in names and "fig4a_G.png" in names


def test_no_fiber_rows(tmp_path):
    rope = [dict(model="rope", dim=3, n=100, phi0=0.3, lambda_c=1.0, seed=0,
                 data=dict(eps=-0.01 * np.arange(5), energy_density=np.zeros(5))),
            dict(dim=3, n=100, phi0=0.3, lambda_c=1.2, seed=0,  # asestiff <= 0.3: no model
                 data=dict(eps=-0.01 * np.arange(5), energy_density=np.zeros(5)))]
    assert plot.rheology_figures(rope, tmp_path) == []
    assert plot.rheology_figures([], tmp_path) == []
    assert not list(tmp_path.iterdir())


def test_other_models_are_ignored(rows, captured, tmp_path):
    rope = dict(model="rope", dim=3, n=100, phi0=0.3, lambda_c=1.0, seed=0, eps_c=-0.2,
                data=dict(eps=-0.01 * np.arange(5)))
    plot.rheology_figures(list(rows) + [rope], tmp_path, dpi=50)
    assert len(_lines(captured["fig4a_G.png"].axes[0])) == 2


def test_series_figure(rows, captured, tmp_path):
    """A κ series at both φ0 (Fig. S6): one panel per φ0, a line per κ; the standard
    figures keep the larger group (two seeds at κ = 1e-4)."""
    more = (list(rows) + _variant(rows, seed=1, G_scale=1.1)
            + _variant(rows, kappa=1e-3, G_scale=10.0))
    names = [p.name for p in plot.rheology_figures(more, tmp_path, dpi=50)]
    assert names[-1] == "series_kappa.png"
    assert not any(n.startswith("series_z") or n.startswith("series_attached") for n in names)
    panels = [ax for ax in captured["series_kappa.png"].axes if ax.get_visible()]
    assert len(panels) == 4                     # per φ0: G, and H_S/H below it
    for ax in panels:
        labels = [line.get_label() for line in _lines(ax)]
        assert len(labels) == 2 and any("10^{-3}" in t for t in labels)
    g_panels, hs_panels = panels[:2], panels[2:]
    assert all(ax.get_yscale() == "log" for ax in g_panels)
    for ax in hs_panels:                        # the curves' own stretch fractions
        assert ax.get_yscale() == "linear" and ax.get_ylim()[1] <= 1.05
        ys = np.concatenate([np.asarray(line.get_ydata(), float) for line in _lines(ax)])
        assert np.nanmax(ys) <= 1.0 and np.nanmin(ys) >= 0.0
    # Fig. 4a: the κ = 1e-4 group, two samples per φ0
    ax = captured["fig4a_G.png"].axes[0]
    assert "2 samples per" in ax.get_title()
    assert all("(2 samples)" in line.get_label() for line in _lines(ax))


def test_fig4a_title_and_jamming_ticks(rows, captured, tmp_path):
    plot.rheology_figures(rows, tmp_path, dpi=50)
    ax = captured["fig4a_G.png"].axes[0]
    title = ax.get_title()
    assert "3D" in title and "$L = 6$" in title and "$z = 4$" in title
    assert r"\kappa = 10^{-4}" in title and "1 sample per" in title
    assert "finite differences" in title and r"d\gamma = 0.01" in title
    assert ax.get_yscale() == "log"
    # ε_j = 0.3/0.64 - 1 = -0.53 lies outside ε >= -0.2: no tick
    assert not _lines(ax, "eps_j")
    # ... a copy relabelled φ0 = 0.52 has ε_j = -0.19 inside: one tick, in its colour
    dense = _variant([r for r in rows if r["phi0"] == 0.3], phi0=0.52)
    captured.clear()
    plot.rheology_figures(dense + [r for r in rows if r["phi0"] == 0.0], tmp_path, dpi=50)
    ax = captured["fig4a_G.png"].axes[0]
    (tick,) = _lines(ax, "eps_j")
    np.testing.assert_allclose(tick.get_xdata(), 0.52 / plot.PHI_J[3] - 1.0, rtol=PLOT_RTOL)
    (line,) = [line for line in _lines(ax) if "0.52" in line.get_label()]
    assert tick.get_color() == line.get_color()
    assert any(r"\varepsilon_j" in t.get_text() for t in ax.get_legend().get_texts())


def test_title_names_the_hessian(rows, captured, tmp_path):
    hessian = _variant(rows)
    for row in hessian:
        protocol = json.loads(row["protocol"])
        protocol["method"] = ["hessian", "finite-difference"]
        row["protocol"] = store.canonical_json(protocol)
    plot.rheology_figures(hessian, tmp_path, dpi=50)
    assert "linear response" in captured["fig4a_G.png"].axes[0].get_title()


def test_fig4b_inset_and_fig4c_title(rows, curves, captured, tmp_path):
    ext = _ext(curves)
    plot.rheology_figures(rows, tmp_path, eps_c=EPS_C, eps_c_ext=ext, dpi=50)
    ax = captured["fig4b_HS.png"].axes[0]
    assert ax.get_ylim()[0] < 0 < 1 < ax.get_ylim()[1]
    (inset,) = ax.child_axes
    # Γ of the inclusions, compression only, only φ0 > 0 (no inclusions at φ0 = 0)
    (gamma,) = _lines(inset)
    assert np.all(gamma.get_xdata() < 0)
    c = next(c for c in curves if c["phi0"] == 0.3)
    np.testing.assert_allclose(gamma.get_ydata(), c["nonaffinity"][c["eps"] < 0],
                               rtol=PLOT_RTOL)
    ax = captured["fig4c_collapse.png"].axes[0]
    assert r"\varepsilon_{c,\mathrm{ext}}" in ax.get_title()
    assert f"{ext['inflection']:.3g}" in ax.get_title() and "-0.15" in ax.get_title()
    assert len(ax.child_axes) == 1


def test_fig4d_map(rows, curves, captured, tmp_path):
    plot.rheology_figures(rows, tmp_path, eps_c=EPS_C, dpi=50)
    ax = captured["fig4d_map.png"].axes[0]
    (cells,) = [c for c in ax.collections if c.get_gid() == "G_points"]
    n_positive = sum(int((c["G"] > 0).sum()) for c in curves)
    assert len(cells.get_paths()) == n_positive
    positive = np.concatenate([np.log10(c["G"][c["G"] > 0]) for c in curves])
    np.testing.assert_allclose(np.sort(cells.get_array()), np.sort(positive), rtol=PLOT_RTOL)
    (jam,) = _lines(ax, "pred_j")
    x, y = jam.get_data()
    np.testing.assert_allclose(y, np.asarray(x) / plot.PHI_J[3] - 1.0, rtol=PLOT_RTOL)
    assert ax.get_ylim()[0] < min(y[-1], 0.0)  # the jamming line shows
    assert [c for c in ax.containers if c.lines[0].get_gid() == "pred_c"]


def test_extension_figure(rows, curves, captured, tmp_path):
    ext = dict(inflection=0.1, half_stretch=float("nan"))
    plot.rheology_figures(rows, tmp_path, eps_c_ext=ext, dpi=50)
    ax = captured["extension_G.png"].axes[0]
    (g,) = _lines(ax)
    assert np.all(g.get_xdata() >= 0)
    assert len(_lines(ax, "eps_c_ext_inflection")) == 1
    assert not _lines(ax, "eps_c_ext_half_stretch")  # NaN: not drawn
    # the dotted H_S/H = 1/2 line of the right axis is in the legend
    (half,) = _lines(captured["extension_G.png"].axes[1], "half")
    np.testing.assert_array_equal(half.get_ydata(), [0.5, 0.5])
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert half.get_label() in texts and "1/2" in half.get_label()
    with pytest.raises(ValueError, match="eps_c_ext"):
        plot.rheology_figures(rows, tmp_path, eps_c_ext=dict(inflection=0.1))
    with pytest.raises(ValueError, match="eps_c_ext"):
        plot.rheology_figures([r for r in rows if r["phi0"] > 0], tmp_path, eps_c_ext=ext)


def test_collapse_needs_compressed_curves(rows, captured, tmp_path):
    extension_only = [r for r in rows if r["branch"] == "extension"]
    with pytest.warns(RuntimeWarning, match="fig4c_collapse"):
        names = [p.name for p in plot.rheology_figures(extension_only, tmp_path, eps_c=EPS_C,
                                                       dpi=50)]
    assert "fig4c_collapse.png" not in names
    with pytest.raises(ValueError, match="eps_c"):
        plot.rheology_figures(rows, tmp_path, eps_c={0.45: -0.1})
    with pytest.raises(ValueError, match="eps_c"):
        plot.rheology_figures(rows, tmp_path, eps_c={0.3: 0.1})


# -- rheology_curve_plot --------------------------------------------------------------

def test_curve_plot_draws_the_stored_curves(curves):
    ax = plot.rheology_curve_plot(curves)
    lines = _lines(ax)
    assert len(lines) == 2 and ax.get_yscale() == "log"
    assert ax.get_ylabel() == "shear modulus $G$"
    for line, c in zip(lines, curves):
        keep = c["G"] > 0  # the log axis leaves G <= 0 out
        np.testing.assert_allclose(line.get_xdata(), c["eps"][keep], rtol=PLOT_RTOL)
        np.testing.assert_allclose(line.get_ydata(), c["G"][keep], rtol=PLOT_RTOL)
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert r"$\phi_0 = 0$" in texts and r"$\phi_0 = 0.3$" in texts
    assert lines[0].get_color() != lines[1].get_color()
    hidden = sum(int((c["G"] <= 0).sum()) for c in curves)
    assert len(_lines(ax, "nonpositive_note")) == (1 if hidden else 0)
    plt.close(ax.figure)


def test_curve_plot_eps_over_eps_c_is_compression_only(curves):
    ax = plot.rheology_curve_plot(curves, x="eps/eps_c", eps_c=EPS_C, normalize="G0")
    (line,) = _lines(ax)  # φ0 = 0 has no finite ε_c: skipped
    x = np.asarray(line.get_xdata())
    assert np.all(x >= 0)
    eps = x * EPS_C[0.3]
    assert np.all(eps <= 1e-15)
    c = next(c for c in curves if c["phi0"] == 0.3)
    keep = (c["eps"] <= 0) & (c["G"] > 0)
    np.testing.assert_allclose(eps, c["eps"][keep], rtol=PLOT_RTOL, atol=1e-15)
    np.testing.assert_allclose(line.get_ydata(), c["G"][keep] / c["G0"], rtol=PLOT_RTOL)
    assert ax.get_xlabel().startswith(r"$\varepsilon/\varepsilon_c")
    assert ax.get_ylabel() == "$G/G_0$"
    plt.close(ax.figure)


@pytest.mark.parametrize("quantity", ["G", "G_hessian"])
def test_curve_plot_normalize_gives_one_at_zero(curves, quantity):
    ax = plot.rheology_curve_plot(curves, quantity=quantity, normalize="G0")
    for line in _lines(ax):
        x, y = np.asarray(line.get_xdata()), np.asarray(line.get_ydata())
        np.testing.assert_allclose(y[x == 0], 1.0, rtol=PLOT_RTOL)
    plt.close(ax.figure)


def test_curve_plot_mean_and_band_over_seeds(rows):
    """Three seeds of each sample (G × 1, 1.1, 1.2): on the log axis one line at the mean
    of log G (the geometric mean), a band of ± 1 standard error of it, and a legend entry
    that says what the band is; on a linear axis the mean ± its standard error."""
    three = list(rows) + _variant(rows, seed=1, G_scale=1.1) + _variant(rows, seed=2,
                                                                       G_scale=1.2)
    curves = [c for c in rheology_curves(three) if c["phi0"] == 0.0]
    ax = plot.rheology_curve_plot(curves, label="phi0")
    (line,) = _lines(ax)
    scales = np.array([1.0, 1.1, 1.2])
    geometric = np.exp(np.log(scales).mean())
    np.testing.assert_allclose(line.get_ydata(), geometric * curves[0]["G"], rtol=PLOT_RTOL)
    assert "(3 samples)" in line.get_label()
    (band,) = [c for c in ax.collections if c.get_gid() == "band"]
    sem = np.log10(scales).std(ddof=1) / np.sqrt(3)  # decades, the same at every strain
    top = band.get_paths()[0].vertices[:, 1].max()
    assert top == pytest.approx(geometric * np.nanmax(curves[0]["G"]) * 10**sem, rel=1e-6)
    (note,) = [ln for ln in ax.lines if ln.get_gid() == "band_note"]
    assert note.get_label() == "line: mean of log over samples; band: ± 1 standard error"
    plt.close(ax.figure)
    ax = plot.rheology_curve_plot(curves, quantity="G", log=False)
    (line,) = _lines(ax)
    np.testing.assert_allclose(line.get_ydata(), 1.1 * curves[0]["G"], rtol=PLOT_RTOL)
    plt.close(ax.figure)
    # one line per seed, no band, when the seed labels the lines
    ax = plot.rheology_curve_plot(curves, label="seed")
    assert len(_lines(ax)) == 3 and not [c for c in ax.collections if c.get_gid() == "band"]
    plt.close(ax.figure)
    ax = plot.rheology_curve_plot(curves[:1])
    assert not [c for c in ax.collections if c.get_gid() == "band"]
    plt.close(ax.figure)


def test_curve_plot_shares_and_linear_quantities(curves):
    ax = plot.rheology_curve_plot(curves, quantity="stretch_fraction")
    assert ax.get_yscale() == "linear"
    for line in _lines(ax):
        assert 0.0 not in line.get_xdata()  # H = 0 at ε = 0: the share is 0/0
    plt.close(ax.figure)
    _, ax = plt.subplots()
    assert plot.rheology_curve_plot(curves, ax, quantity="max_stretch", log=True) is ax
    assert ax.get_yscale() == "log"
    plt.close(ax.figure)


def test_curve_plot_bad_arguments(curves):
    with pytest.raises(ValueError, match="quantity"):
        plot.rheology_curve_plot(curves, quantity="no_such_column")
    with pytest.raises(ValueError, match="^x must"):
        plot.rheology_curve_plot(curves, x="strain")
    with pytest.raises(ValueError, match="eps_c"):
        plot.rheology_curve_plot(curves, x="eps/eps_c")
    with pytest.raises(ValueError, match="eps_c"):
        plot.rheology_curve_plot(curves, x="eps/eps_c", eps_c={0.45: -0.1})
    with pytest.raises(ValueError, match="eps_c"):
        plot.rheology_curve_plot(curves, x="eps/eps_c", eps_c={0.3: 0.2})
    with pytest.raises(ValueError, match="normalize"):
        plot.rheology_curve_plot(curves, normalize="max")
    with pytest.raises(ValueError, match="normalize"):
        plot.rheology_curve_plot(curves, quantity="stretch_fraction", normalize="G0")
    with pytest.raises(ValueError, match="label"):
        plot.rheology_curve_plot(curves, label="colour")
    with pytest.raises(ValueError, match="log"):
        plot.rheology_curve_plot(curves, log="yes")
    with pytest.raises(ValueError, match="curves"):
        plot.rheology_curve_plot([])
    partial = [dict(curves[0]), {k: v for k, v in curves[1].items() if k != "G_hessian"}]
    with pytest.raises(ValueError, match="quantity='G_hessian': 1 of 2"):
        plot.rheology_curve_plot(partial, quantity="G_hessian")
    with pytest.raises(ValueError, match="quantity='nonaffinity'"):
        plot.rheology_curve_plot(curves[:1], quantity="nonaffinity")  # φ0 = 0: all NaN
    plt.close("all")


def test_modulus_column_is_drawn_and_named(tmp_path, rows):
    # G_hessian for every curve: the title names the linear response.
    import matplotlib.image as mpimg
    paths = plot.rheology_figures(rows, tmp_path, modulus="G_hessian", prefix="h_")
    assert any(p.name == "h_fig4a_G.png" for p in paths)
    assert mpimg.imread(paths[0]).size > 0
    with pytest.raises(ValueError, match="modulus"):
        plot.rheology_figures(rows, tmp_path, modulus="G_secant")


def test_detached_series_figure(rows, captured, tmp_path):
    """Attached and detached inclusions (Fig. S12): one line per state of the joints
    (the attached series raised KeyError: it has no symbol of its own)."""
    more = list(rows) + _variant(rows, attached=False, G_scale=0.5)
    names = [p.name for p in plot.rheology_figures(more, tmp_path, dpi=50)]
    assert "series_attached.png" in names
    fig = captured["series_attached.png"]
    assert "attached or detached" in fig._suptitle.get_text()


def test_s11_draws_all_bonds_and_fibres_apart(rows, curves, captured):
    """Fig. S11: max ℓ/ℓ0 of all bonds and of the fibres alone, a line per φ0 from the
    curves' own arrays, and the paper's bound of 1.5 in both panels."""
    plot.rheology_figures(rows, "unused", dpi=50)
    fig = captured["s11_stretch.png"]
    left, right = fig.axes[:2]
    for ax, quantity in ((left, "max_stretch"), (right, "max_stretch_fibers")):
        drawn = [ln for ln in ax.lines if ln.get_gid() == "curve"]
        assert len(drawn) == len({c["phi0"] for c in curves if quantity in c})
        bound = [ln for ln in ax.lines if ln.get_gid() == "paper_bound"]
        assert len(bound) == 1 and np.allclose(bound[0].get_ydata(), 1.5)
    assert "bridging segments left out" in right.get_title()
