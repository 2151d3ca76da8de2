"""Figures: statistics against NumPy, what each plot draws, files written.

Synthetic result rows (seeded) stand in for a results database; the snapshot
tests use hand-built configurations whose rope stretches are known exactly.
"""

import matplotlib
import numpy as np
import pytest
from matplotlib import pyplot as plt
from matplotlib.collections import EllipseCollection, LineCollection
from ase import Atoms
from matplotlib.colors import to_rgb
from matplotlib.container import ErrorbarContainer

from conftest import rope_system

from asestiff import plot

matplotlib.use("Agg")  # the tests never open a window, whatever MPLBACKEND says

PHIS = (0.2, 0.3, 0.4)
LAMBDAS = (1.0, 1.2)
SEEDS = (0, 1, 2)
#: Means and sds are recomputed from the same float64 numbers in another order.
STATS_RTOL = 1e-12


def make_rows(dims=(2, 3), phis=PHIS, lambdas=LAMBDAS, seeds=SEEDS, n=100, seed=7):
    """Synthetic rows: ε_j near φ0/φ_j − 1, ε_c between ε_j and 0.

    Unreached values are written three ways (key absent, None, NaN) as a
    database may: at φ0 = 0.2 seed 2 has no ε_c (absent) and seed 1 no ε_j
    (None); at φ0 = 0.3, λ_c = 1.2 seed 0 has ε_j = NaN.
    """
    rng = np.random.default_rng(seed)
    rows = []
    for dim in dims:
        for phi in phis:
            for lam in lambdas:
                for s in seeds:
                    eps_j = phi / plot.PHI_J[dim] - 1.0 + 0.01 * rng.standard_normal()
                    eps_c = eps_j + (0.1 + 0.2 * phi) * rng.uniform(0.5, 1.0) / lam
                    eps = -0.01 * np.arange(80)
                    energy = np.where(eps <= eps_c, 1e-8, 1e-22)
                    rep = np.where(eps <= eps_j, 0.9, 0.01)
                    row = dict(dim=dim, n=n, phi0=phi, lambda_c=lam, seed=s, converged=True,
                               eps_c=eps_c, eps_j=eps_j, eps_c_coarse=eps_c, eps_j_coarse=eps_j,
                               data=dict(eps=eps, energy_density=energy,
                                         rope_fraction=1.0 - rep, repulsion_fraction=rep,
                                         n_taut=np.zeros(80, int), n_contacts=np.zeros(80, int),
                                         max_stretch=np.ones(80), converged=np.ones(80, bool)))
                    if phi == 0.2 and s == 2:
                        del row["eps_c"]
                    if phi == 0.2 and s == 1:
                        row["eps_j"] = None
                    if phi == 0.3 and lam == 1.2 and s == 0:
                        row["eps_j"] = float("nan")
                    rows.append(row)
    return rows


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


@pytest.fixture
def rows():
    return make_rows()


def errorbars(ax):
    """{label: (x, y, number of error-bar segments)} of the Axes' error-bar containers."""
    out = {}
    for c in ax.containers:
        if isinstance(c, ErrorbarContainer):
            line, _, barcols = c.lines
            x, y = line.get_data()
            nbars = sum(len(b.get_segments()) for b in barcols)
            out[c.get_label()] = (np.asarray(x), np.asarray(y), nbars)
    return out


def by_gid(ax, gid):
    return [a for a in ax.get_children() if a.get_gid() == gid]


def expected(rows, key, value, **where):
    """Per-group mean and sample sd by NumPy over the rows that reached ``value``."""
    sel = [r for r in rows if all(r[k] == v for k, v in where.items())]
    xs = sorted({r[key] for r in sel})
    means, sds, reached, total = [], [], [], []
    for x in xs:
        grp = [r for r in sel if r[key] == x]
        vals = np.array([r[value] for r in grp if r.get(value) is not None
                         and np.isfinite(r[value])])
        means.append(vals.mean() if len(vals) else np.nan)
        sds.append(np.std(vals, ddof=1) if len(vals) > 1 else np.nan)
        reached.append(len(vals))
        total.append(len(grp))
    return np.array(xs), np.array(means), np.array(sds), np.array(reached), np.array(total)


# -- statistics ---------------------------------------------------------------------

@pytest.mark.parametrize("value", ["eps_c", "eps_j"])
def test_group_stats_matches_numpy_and_counts_unreached(rows, value):
    sub = [r for r in rows if r["dim"] == 3 and r["lambda_c"] == 1.0]
    x, mean, sd, n_reached, n_total = plot.group_stats(sub, "phi0", value)
    ex, emean, esd, ereached, _ = expected(sub, "phi0", value)
    np.testing.assert_allclose(x, ex)
    np.testing.assert_allclose(mean, emean, rtol=STATS_RTOL)
    np.testing.assert_allclose(sd, esd, rtol=STATS_RTOL)
    np.testing.assert_array_equal(n_reached, ereached)
    np.testing.assert_array_equal(n_total, [len(SEEDS)] * len(PHIS))
    # φ0 = 0.2 lost one sample (absent ε_c, or None ε_j); the others kept all three.
    assert n_reached.tolist() == [2, 3, 3]


def test_group_stats_edge_cases():
    rows = [dict(phi0=0.1, eps_c=-0.5), dict(phi0=0.1 + 1e-14),          # one sample: sd NaN
            dict(phi0=0.2, eps_c=None), dict(phi0=0.2, eps_c=float("nan")),  # none reached
            dict(phi0=0.3, eps_c=-0.1), dict(phi0=0.3, eps_c=-0.3),
            dict(eps_c=-0.2)]                                            # no key: ignored
    x, mean, sd, n_reached, n_total = plot.group_stats(rows)
    np.testing.assert_allclose(x, [0.1, 0.2, 0.3])  # 0.1 and 0.1 + 1e-14 are one group
    assert mean[0] == -0.5 and np.isnan(sd[0])
    assert np.isnan(mean[1]) and np.isnan(sd[1])
    np.testing.assert_allclose([mean[2], sd[2]], [-0.2, np.std([-0.1, -0.3], ddof=1)])
    assert n_reached.tolist() == [1, 0, 2] and n_total.tolist() == [2, 2, 2]
    assert all(len(a) == 0 for a in plot.group_stats([]))


def test_group_stats_by_lambda(rows):
    sub = [r for r in rows if r["dim"] == 2 and r["phi0"] == 0.3]
    x, mean, sd, n_reached, n_total = plot.group_stats(sub, key="lambda_c", value="eps_j")
    _, emean, esd, _, _ = expected(sub, "lambda_c", "eps_j")
    np.testing.assert_allclose(x, LAMBDAS)
    np.testing.assert_allclose(mean, emean, rtol=STATS_RTOL)
    np.testing.assert_allclose(sd, esd, rtol=STATS_RTOL)
    assert n_reached.tolist() == [3, 2] and n_total.tolist() == [3, 3]


# -- diagrams -----------------------------------------------------------------------

@pytest.mark.parametrize("given_ax", [False, True], ids=["new-ax", "given-ax"])
def test_phase_diagram(rows, dim, given_ax):
    ax0 = plt.subplots()[1] if given_ax else None
    ax = plot.phase_diagram(rows, dim=dim, ax=ax0, lambda_c=1.0)
    assert isinstance(ax, matplotlib.axes.Axes)
    if given_ax:
        assert ax is ax0
    bars = errorbars(ax)
    assert set(bars) == {r"$\varepsilon_c$", r"$\varepsilon_j$"}
    for label, value in ((r"$\varepsilon_c$", "eps_c"), (r"$\varepsilon_j$", "eps_j")):
        ex, emean, _, _, _ = expected(rows, "phi0", value, dim=dim, lambda_c=1.0)
        x, y, nbars = bars[label]
        np.testing.assert_allclose(x, ex)
        np.testing.assert_allclose(y, emean, rtol=STATS_RTOL)
        assert nbars == len(PHIS)
    # Prediction lines: ε_j = φ0/φ_j − 1 (dashed) and ε_p = φ0/φ_p − 1 (dotted).
    (pj,), (pp,) = by_gid(ax, "pred_j"), by_gid(ax, "pred_p")
    xs, ys = pj.get_data()
    np.testing.assert_allclose(ys, xs / plot.PHI_J[dim] - 1.0)
    xs, ys = pp.get_data()
    np.testing.assert_allclose(ys, xs / plot.PHI_P[dim] - 1.0)
    assert pj.get_linestyle() == "--" and pp.get_linestyle() == ":"
    for region in ("floppy", "stretching", "jammed"):
        assert len(by_gid(ax, region)) == 1, region
    assert ax.get_ylim()[1] == 0.0 and ax.get_ylim()[0] < min(bars[r"$\varepsilon_j$"][1])
    assert f"{dim}D" in ax.get_title() and "100" in ax.get_title()
    assert ax.get_legend() is not None


def test_phase_diagram_custom_fractions_and_selection(rows):
    ax = plot.phase_diagram(rows, dim=3, phi_j=0.5, phi_p=0.25, lambda_c=1.2, legend="inside")
    xs, ys = by_gid(ax, "pred_j")[0].get_data()
    np.testing.assert_allclose(ys, xs / 0.5 - 1.0)
    xs, ys = by_gid(ax, "pred_p")[0].get_data()
    np.testing.assert_allclose(ys, xs / 0.25 - 1.0)
    _, emean, _, _, _ = expected(rows, "phi0", "eps_c", dim=3, lambda_c=1.2)
    np.testing.assert_allclose(errorbars(ax)[r"$\varepsilon_c$"][1], emean)
    # ε_p is the paper's comparison at λ_c = 1: not drawn at another λ_c unless asked.
    ax = plot.phase_diagram(rows, dim=3, lambda_c=1.2)
    assert by_gid(ax, "pred_p") == [] and len(by_gid(ax, "pred_j")) == 1
    assert not any("varepsilon_p" in t.get_text() for t in ax.get_legend().get_texts())
    # ε_p above zero over the whole φ0 range (φ0 > φ_p) lies above the axes: no line,
    # no legend entry; part of it below zero: only that part.
    ax = plot.phase_diagram(rows, dim=3, phi_p=0.01)
    assert by_gid(ax, "pred_p") == []
    assert not any("varepsilon_p" in t.get_text() for t in ax.get_legend().get_texts())
    ax = plot.phase_diagram(rows, dim=3, phi_p=0.35)
    xs, ys = by_gid(ax, "pred_p")[0].get_data()
    assert np.all(ys <= 0) and xs.max() <= 0.35 + 1e-12
    with pytest.raises(ValueError, match="dim"):
        plot.phase_diagram(rows)  # both dimensions present
    with pytest.raises(ValueError, match="dim"):
        plot.phase_diagram(rows, dim=4)
    with pytest.raises(ValueError, match="lambda_c"):
        plot.phase_diagram([r for r in rows if r["lambda_c"] != 1.0] + make_rows(
            lambdas=(1.5,)), dim=2)
    with pytest.raises(ValueError, match="rows"):
        plot.phase_diagram([])


def test_phase_diagram_without_sd_or_reached_values():
    """One seed per φ0 (sd NaN) and a φ0 where ε_j was never reached still plot."""
    rows = make_rows(dims=(3,), lambdas=(1.0,), seeds=(0,))
    for r in rows:
        if r["phi0"] == 0.2:
            r.pop("eps_j")
    ax = plot.phase_diagram(rows)
    bars = errorbars(ax)
    assert len(bars[r"$\varepsilon_c$"][0]) == 3
    np.testing.assert_allclose(bars[r"$\varepsilon_j$"][0], [0.3, 0.4])


@pytest.mark.parametrize("given_ax", [False, True], ids=["new-ax", "given-ax"])
def test_lambda_diagram(rows, dim, given_ax):
    ax0 = plt.subplots()[1] if given_ax else None
    ax = plot.lambda_diagram(rows, dim=dim, phi0=0.3, ax=ax0)
    assert isinstance(ax, matplotlib.axes.Axes)
    if given_ax:
        assert ax is ax0
    bars = errorbars(ax)
    for label, value in ((r"$\varepsilon_c$", "eps_c"), (r"$\varepsilon_j$", "eps_j")):
        _, emean, _, _, _ = expected(rows, "lambda_c", value, dim=dim, phi0=0.3)
        x, y, nbars = bars[label]
        np.testing.assert_allclose(x, LAMBDAS)
        np.testing.assert_allclose(y, emean, rtol=STATS_RTOL)
        assert nbars == len(LAMBDAS)
    (pj,) = by_gid(ax, "pred_j")
    np.testing.assert_allclose(pj.get_ydata(), 0.3 / plot.PHI_J[dim] - 1.0)
    for region in ("floppy", "stretching", "jammed"):
        assert len(by_gid(ax, region)) == 1, region
    assert r"\phi_0 = 0.3" in ax.get_title()
    with pytest.raises(ValueError, match="phi0"):
        plot.lambda_diagram(rows, dim=dim)  # several φ0, none of them 0.5
    with pytest.raises(ValueError, match="phi0"):
        plot.lambda_diagram(rows, dim=dim, phi0=0.45)


@pytest.mark.parametrize("given_ax", [False, True], ids=["new-ax", "given-ax"])
def test_eps_c_family(rows, dim, given_ax):
    ax0 = plt.subplots()[1] if given_ax else None
    ax = plot.eps_c_family(rows, dim=dim, ax=ax0)
    assert isinstance(ax, matplotlib.axes.Axes)
    if given_ax:
        assert ax is ax0
    bars = errorbars(ax)
    assert len(bars) == len(PHIS)
    colors = set()
    for phi in PHIS:
        x, y, nbars = bars[rf"$\phi_0 = {phi:g}$"]
        ex, emean, _, _, _ = expected(rows, "lambda_c", "eps_c", dim=dim, phi0=phi)
        np.testing.assert_allclose(x, ex)
        np.testing.assert_allclose(y, emean, rtol=STATS_RTOL)
        assert nbars == len(LAMBDAS)
    for c in ax.containers:
        colors.add(tuple(matplotlib.colors.to_rgba(c.lines[0].get_color())))
    assert len(colors) == len(PHIS)  # one colour per φ0


@pytest.mark.parametrize("given_ax", [False, True], ids=["new-ax", "given-ax"])
def test_compression_curves(rows, given_ax):
    sub = [r for r in rows if r["dim"] == 2 and r["lambda_c"] == 1.0]
    ax0 = plt.subplots()[1] if given_ax else None
    ax = plot.compression_curves(sub, ax=ax0)
    assert isinstance(ax, matplotlib.axes.Axes)
    if given_ax:
        assert ax is ax0
    curves = by_gid(ax, "curve")
    assert len(curves) == len(sub)
    for line, row in zip(curves, sub):
        np.testing.assert_array_equal(line.get_xdata(), row["data"]["eps"])
    # Every row has ε_c but one (absent) and ε_j but one (None).
    assert len(by_gid(ax, "eps_c")) == len(sub) - 1
    assert len(by_gid(ax, "eps_j")) == len(sub) - 1
    assert ax.get_yscale() == "log" and len(by_gid(ax, "threshold")) == 1
    ax = plot.compression_curves(sub, quantity="repulsion_fraction", legend=False)
    assert ax.get_yscale() == "linear" and not by_gid(ax, "threshold")
    with pytest.raises(ValueError, match="quantity"):
        plot.compression_curves(sub, quantity="stiffness")


# -- snapshots ----------------------------------------------------------------------

def known_configuration(dim):
    """Four particles, five ropes of known stretch s = ℓ/(λ_c ℓ0) − 1, one across the cell.

    Rope 3 joins particle 0 to the periodic image of particle 1 one cell to the
    left (shift −1 along x): its unwrapped vector is x_1 − x_0 − L e_x.
    """
    L = 10.0
    cell = np.eye(3) * L
    if dim == 2:
        cell[2, 2] = 1.0
    rng = np.random.default_rng(11)
    x = np.zeros((4, 3))
    x[:, :dim] = rng.uniform(1.0, L - 1.0, (4, dim))
    ropes = np.array([[0, 1], [1, 2], [2, 3], [0, 1], [3, 0]])
    shifts = np.zeros((5, 3), int)
    shifts[3, 0] = -1
    lambda_c = 1.1
    stretch = np.array([0.2, -0.1, 0.05, 0.4, -0.3])  # taut: 0, 2, 3
    d = x[ropes[:, 1]] - x[ropes[:, 0]] + shifts @ cell
    rest = np.linalg.norm(d, axis=1) / (lambda_c * (1.0 + stretch))
    radii = np.array([1.0, 1.4, 1.0, 1.4])
    return dict(positions=x, cell=cell, radii=radii, ropes=ropes, shifts=shifts,
                rest_lengths=rest, lambda_c=lambda_c, dim=dim), stretch, d


def collection(ax, gid):
    found = by_gid(ax, gid)
    assert len(found) <= 1, gid
    return found[0] if found else None


@pytest.mark.parametrize("given_ax", [False, True], ids=["new-ax", "given-ax"])
def test_snapshot_ropes_and_particles(dim, given_ax):
    kw, stretch, d = known_configuration(dim)
    ax0 = plt.subplots()[1] if given_ax else None
    ax = plot.snapshot(**kw, ax=ax0)
    assert isinstance(ax, matplotlib.axes.Axes)
    if given_ax:
        assert ax is ax0
    plane = [0, 1] if dim == 2 else [0, 2]  # 3D: projected onto x–z
    x = kw["positions"]
    taut = stretch > 0

    lines = collection(ax, "taut_ropes")
    assert isinstance(lines, LineCollection)
    segs = np.array(lines.get_segments())
    assert len(segs) == taut.sum() == 3
    np.testing.assert_allclose(lines.get_array(), stretch[taut], rtol=1e-12)
    ropes = kw["ropes"][taut]
    np.testing.assert_allclose(segs[:, 0], x[ropes[:, 0]][:, plane])
    np.testing.assert_allclose(segs[:, 1], (x[ropes[:, 0]] + d[taut])[:, plane])  # unwrapped
    # Rope 3 (the third taut one) crosses the boundary: drawn to the image of particle 1
    # one cell to the left, outside the cell, not wrapped back.
    assert segs[2, 1, 0] == pytest.approx(x[1, 0] - 10.0) and segs[2, 1, 0] < 0.0
    # Taut ropes are blue, darker and wider the more they are stretched.
    lines.update_scalarmappable()
    rgba = lines.get_edgecolor()
    assert np.all(rgba[:, 2] > rgba[:, 0] + 0.2), rgba
    order = np.argsort(stretch[taut])
    assert np.all(np.diff(rgba[order, :3].sum(axis=1)) < 0)  # darker with stretch
    widths = np.asarray(lines.get_linewidths())
    assert np.all(np.diff(widths[order]) > 0)

    slack = collection(ax, "slack_ropes")
    assert len(slack.get_segments()) == (~taut).sum() == 2
    assert slack.get_array() is None
    assert np.allclose(matplotlib.colors.to_rgba_array(slack.get_edgecolor())[:, :3], 0.75)

    discs = collection(ax, "particles")
    assert isinstance(discs, EllipseCollection)
    assert len(discs.get_offsets()) == 4
    assert len(collection(ax, "cell").get_segments()) == (4 if dim == 2 else 12)
    assert ax.get_aspect() == 1.0


def test_snapshot_3d_projection_axis_and_depth_order():
    kw, stretch, _ = known_configuration(3)
    ax = plot.snapshot(**kw, axis=1, show_slack=False)
    assert collection(ax, "slack_ropes") is None
    segs = np.array(collection(ax, "taut_ropes").get_segments())
    x, ropes = kw["positions"], kw["ropes"][stretch > 0]
    np.testing.assert_allclose(segs[:, 0], x[ropes[:, 0]][:, [1, 2]])  # y–z plane
    # Viewed along e_y × e_z = e_x: nearer (larger x) discs are drawn last.
    offsets = np.asarray(collection(ax, "particles").get_offsets())
    order = np.argsort(x[:, 0])
    np.testing.assert_allclose(offsets, x[order][:, [1, 2]])
    assert ax.get_xlabel() == "$y$" and ax.get_ylabel() == "$z$"


def test_snapshot_rejects_bad_input():
    kw, _, _ = known_configuration(3)
    with pytest.raises(ValueError, match="rest_lengths"):
        plot.snapshot(**{**kw, "rest_lengths": kw["rest_lengths"][:-1]})
    with pytest.raises(ValueError, match="ropes"):
        plot.snapshot(**{**kw, "ropes": kw["ropes"] + 10})
    with pytest.raises(ValueError, match="positions"):
        plot.snapshot(**{**kw, "positions": np.full((4, 3), np.nan)})
    with pytest.raises(ValueError, match="axis"):
        plot.snapshot(**kw, axis=2)
    with pytest.raises(ValueError, match="dim"):
        plot.snapshot(**{**kw, "dim": 1})


def test_snapshot_atoms_of_a_rope_system(dim):
    atoms = rope_system(dim, n=30)
    ax = plot.snapshot_atoms(atoms)
    calc = atoms.calc
    x = atoms.positions[:, :dim]
    d = x[calc.ropes[:, 1]] - x[calc.ropes[:, 0]] + calc.shifts[:, :dim] @ atoms.cell.array[
        :dim, :dim]
    stretch = np.linalg.norm(d, axis=1) / (calc.lambda_c * calc.rest_lengths) - 1.0
    taut = collection(ax, "taut_ropes")
    slack = collection(ax, "slack_ropes")
    assert len(taut.get_segments()) == (stretch > 0).sum() > 0
    assert len(slack.get_segments()) == (stretch <= 0).sum() > 0
    np.testing.assert_allclose(taut.get_array(), stretch[stretch > 0])


# -- files --------------------------------------------------------------------------

def test_save_figure(tmp_path):
    ax = plot.phase_diagram(make_rows(dims=(2,), lambdas=(1.0,)))
    path = plot.save_figure(ax, tmp_path / "sub" / "pd.png", dpi=50)
    assert path.exists() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    path = plot.save_figure(ax.figure, tmp_path / "pd.pdf", close=True)
    assert path.stat().st_size > 0 and not plt.fignum_exists(ax.figure.number)
    with pytest.raises(TypeError, match="fig_or_ax"):
        plot.save_figure("not a figure", tmp_path / "x.png")


def test_paper_figures(tmp_path, rows):
    paths = plot.paper_figures(rows, tmp_path / "figs", dpi=40)
    names = [p.name for p in paths]
    expected_names = []
    for dim in (2, 3):
        expected_names += [f"phase_diagram_{dim}d_n100.png",
                           f"phase_diagram_{dim}d_n100_lambda1.2.png"]
        expected_names += [f"lambda_diagram_{dim}d_n100_phi{phi:g}.png" for phi in PHIS]
        expected_names.append(f"eps_c_family_{dim}d_n100.png")
    assert names == expected_names
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plt.get_fignums() == []  # paper_figures closes what it opened


def test_paper_figures_lambda_sweep_at_one_phi0_draws_no_phase_diagram(tmp_path):
    rows = make_rows(dims=(2,), phis=PHIS[-1:])
    paths = plot.paper_figures(rows, tmp_path, dpi=40)
    names = {p.name for p in paths}
    assert not any(name.startswith("phase_diagram") for name in names)
    assert any(name.startswith("lambda_diagram") for name in names)


def test_paper_figures_single_lambda(tmp_path):
    """One λ_c: only the phase diagram, for the one dimension present; named by its λ_c
    when it is not 1, so that it cannot replace Fig. 2b's file in a shared folder
    (asestiff 0.5.0 wrote the λ_c = 1.15 diagram of a λ_c sweep as
    ``phase_diagram_3d_n1000.png``)."""
    paths = plot.paper_figures(make_rows(dims=(3,), lambdas=(1.3,)), tmp_path, dpi=40)
    assert [p.name for p in paths] == ["phase_diagram_3d_n100_lambda1.3.png"]
    paths = plot.paper_figures(make_rows(dims=(3,), lambdas=(1.0,)), tmp_path, dpi=40)
    assert [p.name for p in paths] == ["phase_diagram_3d_n100.png"]


# -- fiber networks (Fig. 3) --------------------------------------------------------

NET_L = 10.0
#: Segments each bond of :func:`known_network` is drawn as: inside the box; inside;
#: across the horizontal face; across a corner (both faces); across the depth
#: face only (3D: no copy, the images project onto each other); unwrapped two
#: boxes away but inside once wrapped.
NET_SEGMENTS = [1, 1, 2, 4, 1, 1]
NET_STRETCHED, NET_COMPRESSED = 0, 1


def known_network(view):
    """Eleven nodes, six bonds of known tension, two inclusions (one across a face).

    Positions are given in the picture's coordinates (h, v, depth) of ``view``
    ('xy' is 2D). Bond 0 is stretched (ℓ/ℓ0 = 1.5), bond 1 compressed (0.8).
    Inclusion 0 (radius 1.5) at h = 1 crosses the face h = 0; inclusion 1
    (radius 1) crosses none.
    """
    from asestiff import FiberCalculator

    dim = 2 if view == "xy" else 3
    ph, pv = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}[view]
    depth = 3 - ph - pv
    uvw = np.array([[3, 3, 5], [4.5, 3, 5],      # bond 0: ℓ = 1.5
                    [4.5, 3.8, 5],               # bond 1 (1-2): ℓ = 0.8
                    [9.5, 5, 5], [0.4, 5, 5],    # bond 2: across h = L
                    [9.6, 9.6, 5], [0.5, 0.5, 5],  # bond 3: across the corner
                    [6, 6, 9.7], [6.3, 6, 0.3],  # bond 4: across the depth face
                    [2 + 2 * NET_L, 7, 5], [2.8, 7, 5],  # bond 5: unwrapped
                    [1, 5.5, 5], [6, 1.5, 5]])   # inclusion centres 11, 12
    shift_uvw = np.array([[0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 0, 1], [2, 0, 0]])
    x = np.zeros((len(uvw), 3))
    shifts = np.zeros((6, 3), int)
    for k, axis in enumerate((ph, pv) if dim == 2 else (ph, pv, depth)):
        x[:, axis] = uvw[:, k]
        shifts[:, axis] = shift_uvw[:, k]
    if dim == 2:  # bond 4 inside the box instead
        x[8] = (6.3, 6.8, 0)
        shifts[4] = 0
    cell = np.eye(3) * NET_L
    if dim == 2:
        cell[2, 2] = 1.0
    bonds = np.array([[0, 1], [1, 2], [3, 4], [5, 6], [7, 8], [9, 10]])
    d = x[bonds[:, 1]] - x[bonds[:, 0]] + shifts @ cell
    rest = np.linalg.norm(d, axis=1) / np.array([1.5, 0.8, 0.9, 1.2, 1.1, 0.95])
    body = np.full(len(x), -1)
    body[11], body[12] = 0, 1
    calc = FiberCalculator(bonds, rest, shifts,
                           inclusions=dict(centres=[11, 12], radii=[1.5, 1.0], body=body))
    atoms = Atoms(["C"] * 11 + ["Au"] * 2, positions=x, cell=cell, pbc=(True, True, dim == 3))
    atoms.calc = calc
    return atoms, d, (ph, pv)


def bond_lines(ax):
    """All bond collections of a network picture: segments, bond index, colours, widths."""
    found = by_gid(ax, "bonds")
    assert found and all(isinstance(c, LineCollection) for c in found)
    segs = np.concatenate([np.asarray(c.get_segments()) for c in found])
    index = np.concatenate([c.bond_index for c in found])
    colors = np.concatenate([c.get_colors() for c in found])
    widths = np.concatenate([np.broadcast_to(c.get_linewidths(), len(c.get_segments()))
                             for c in found])
    return segs, index, colors, widths


NET_VIEWS = ["xy", "xz", "yz"]


@pytest.mark.parametrize("view", NET_VIEWS)
def test_network_segments_fill_the_periodic_box(view):
    atoms, d, (ph, pv) = known_network(view)
    dim = 2 if view == "xy" else 3
    segs, bond_s, depth_s = plot.network_segments(atoms.positions, atoms.cell.array,
                                                  atoms.calc.bonds, atoms.calc.shifts, dim,
                                                  view=view)
    assert np.bincount(bond_s).tolist() == NET_SEGMENTS
    assert bond_s[:6].tolist() == list(range(6))
    # Every segment is the projected bond vector; copies are lattice translates.
    np.testing.assert_allclose(segs[:, 1] - segs[:, 0], d[bond_s][:, [ph, pv]], atol=1e-12)
    np.testing.assert_allclose((segs[:6, 0] % NET_L), segs[:6, 0], atol=1e-12)  # in the box
    for b in range(6):
        offsets = segs[bond_s == b, 0] - segs[b, 0]
        np.testing.assert_allclose(offsets / NET_L, np.round(offsets / NET_L), atol=1e-12)
    # The unwrapped bond starts at its wrapped position.
    np.testing.assert_allclose(segs[5, 0], [2, 7], atol=1e-12)
    assert np.all((depth_s >= 0) & (depth_s < 1))
    if dim == 2:
        assert np.all(depth_s == 0)


@pytest.mark.parametrize("view", NET_VIEWS)
def test_network_picture_lines_colours_widths(view):
    atoms, _, _ = known_network(view)
    linewidth = 0.7
    ax = plot.network_picture(atoms, view=view, linewidth=linewidth)
    segs, index, colors, widths = bond_lines(ax)
    assert len(segs) == sum(NET_SEGMENTS)  # one line per drawn segment
    assert np.bincount(index).tolist() == NET_SEGMENTS
    _, tension = atoms.calc.bond_tensions(atoms)
    assert tension[NET_STRETCHED] > 0 > tension[NET_COMPRESSED]
    blue, orange = to_rgb(plot._STRETCHED_COLOR), to_rgb(plot._COMPRESSED_COLOR)
    for line in np.nonzero(index == NET_STRETCHED)[0]:
        np.testing.assert_allclose(colors[line, :3], blue)
    for line in np.nonzero(index == NET_COMPRESSED)[0]:
        np.testing.assert_allclose(colors[line, :3], orange)
    expected_rgb = np.where((tension > 0)[:, None], blue, orange)
    np.testing.assert_allclose(colors[:, :3], expected_rgb[index])
    ratio = np.abs(tension) / np.abs(tension).mean()
    np.testing.assert_allclose(widths, linewidth * np.clip(ratio, 1, 8)[index])
    assert ax.get_legend() is not None
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "compressed" in texts and "stretched" in texts


def test_network_picture_width_thresholds_and_faint_bonds():
    """Widths are base × clip(|f|/⟨|f|⟩, lo, hi); bonds below lo are faint."""
    atoms, _, _ = known_network("xy")
    tensions = np.array([100.0, -1.0, -1.0, 2.0, 0.5, -0.1])
    # With six bonds |f|/⟨|f|⟩ < 6: a given ⟨|f|⟩ = 1 puts bond 0 above 8.
    ax = plot.network_picture(atoms, tensions=tensions, linewidth=0.5, faint_alpha=0.25,
                              mean_force=1.0)
    _, index, colors, widths = bond_lines(ax)
    np.testing.assert_allclose(widths, 0.5 * np.clip(np.abs(tensions), 1, 8)[index])
    assert widths.min() == 0.5 and widths.max() == 4.0  # [1, 8] × base
    np.testing.assert_allclose(colors[:, 3], np.where(np.abs(tensions) < 1, 0.25, 1.0)[index])
    # The default ⟨|f|⟩ is the mean over the bonds; other thresholds.
    ratio = np.abs(tensions) / np.abs(tensions).mean()
    ax = plot.network_picture(atoms, tensions=tensions, linewidth=0.5, thresholds=(0.5, 2))
    _, index, _, widths = bond_lines(ax)
    np.testing.assert_allclose(widths, 0.5 * np.clip(ratio, 0.5, 2)[index])
    assert widths.min() == 0.25 and widths.max() == 1.0


@pytest.mark.parametrize("view", NET_VIEWS)
def test_network_picture_inclusions_and_box(view):
    atoms, _, (ph, pv) = known_network(view)
    ax = plot.network_picture(atoms, view=view)
    circles = by_gid(ax, "inclusions")
    offsets = np.concatenate([c.get_offsets() for c in circles])
    widths = np.concatenate([c.get_widths() for c in circles])
    assert len(offsets) == 2  # one circle per inclusion
    order = np.argsort(widths)
    np.testing.assert_allclose(widths[order], [2.0, 3.0])  # diameters
    np.testing.assert_allclose(offsets[order], [[6, 1.5], [1, 5.5]])
    images = np.concatenate([c.get_offsets() for c in by_gid(ax, "inclusion_images")])
    np.testing.assert_allclose(images, [[1 + NET_L, 5.5]])  # the copy across h = 0
    (box,) = by_gid(ax, "cell")
    np.testing.assert_allclose(box.get_xy()[:4], [[0, 0], [NET_L, 0], [NET_L, NET_L],
                                                  [0, NET_L]])
    assert not ax.axison


@pytest.mark.parametrize("view", ["xy", "xz", "yz"])
def test_network_picture_sheared_compressed_box(view):
    """The outer box is the parallelogram of the Lees-Edwards cell (γ = 0.3, ε = −0.2)."""
    from asestiff.cell import strained_cell

    atoms, _, (ph, pv) = known_network(view)
    dim = 2 if view == "xy" else 3
    gamma, eps = 0.3, -0.2
    cell = strained_cell(atoms.cell.array, eps, gamma, dim)
    atoms.set_cell(cell, scale_atoms=True)
    ax = plot.network_picture(atoms, view=view, eps=eps)
    (box,) = by_gid(ax, "cell")
    plane = [k for k in range(dim) if k != 3 - ph - pv]  # lattice vectors in the picture
    a, b = cell[plane[0]][[ph, pv]], cell[plane[1]][[ph, pv]]
    np.testing.assert_allclose(box.get_xy()[:4], [[0, 0], a, a + b, b], atol=1e-12)
    height = (1 + eps) * NET_L
    # The compression axis is vertical; the shear tilts it in the x-z (x-y) plane only.
    np.testing.assert_allclose(box.get_xy()[3], [0 if view == "yz" else gamma * height, height])
    assert ax.get_title() == r"$\varepsilon = -0.2$"
    segs, index, _, _ = bond_lines(ax)
    assert set(index) == set(range(6))


@pytest.mark.parametrize("view", ["xy", "xz"])
def test_network_picture_of_wrapped_atoms_is_the_same(view):
    """The calculator follows wrapped atoms by continuity; so does the picture."""
    atoms, _, _ = known_network(view)
    def drawn():  # the lines in a fixed order: by bond, then by position
        segs, index, colors, widths = bond_lines(plot.network_picture(atoms, view=view))
        order = np.lexsort((segs[:, 0, 1], segs[:, 0, 0], index))
        return segs[order], index[order], colors[order], widths[order]

    before = drawn()
    atoms.wrap()
    assert atoms.positions[9].max() < NET_L  # the unwrapped node moved two boxes
    for a, b in zip(before, drawn()):
        np.testing.assert_allclose(a, b, atol=1e-12)


@pytest.mark.parametrize("view", ["xz", "yz"])
def test_network_picture_slab(view):
    """A section along the depth: bonds by midpoint, spheres by their cut radius.

    In :func:`known_network` every bond and both centres lie at depth 5 (half
    the cell: nearness 0.5) except bond 4, whose midpoint is on the depth face
    (nearness 0).
    """
    atoms, _, _ = known_network(view)

    def drawn(slab):
        ax = plot.network_picture(atoms, view=view, slab=slab)
        index = np.concatenate([c.bond_index for c in by_gid(ax, "bonds")] or [[]])
        widths = [c.get_widths() for c in by_gid(ax, "inclusions")]
        return sorted(set(index.astype(int))), np.sort(np.concatenate(widths or [[]]))

    bonds, diameters = drawn((0.4, 0.6))
    assert bonds == [0, 1, 2, 3, 5]
    np.testing.assert_allclose(diameters, [2.0, 3.0])
    bonds, diameters = drawn((0.0, 0.3))  # 2 from the centres: beyond both radii
    assert bonds == [4] and len(diameters) == 0
    bonds, diameters = drawn((0.55, 1.0))  # 0.5 from the centres: cut circles
    assert bonds == []
    np.testing.assert_allclose(diameters, 2 * np.sqrt([1.0 - 0.25, 2.25 - 0.25]))
    with pytest.raises(ValueError, match="slab"):
        plot.network_picture(atoms, view=view, slab=(0.6, 0.4))
    with pytest.raises(ValueError, match="slab"):
        plot.network_picture(known_network("xy")[0], slab=(0.2, 0.4))


def test_network_picture_rejects_bad_input():
    atoms, _, _ = known_network("xz")
    with pytest.raises(ValueError, match="view"):
        plot.network_picture(atoms, view="xy")
    with pytest.raises(ValueError, match="thresholds"):
        plot.network_picture(atoms, thresholds=(8, 1))
    with pytest.raises(ValueError, match="tensions"):
        plot.network_picture(atoms, tensions=np.ones(3))
    with pytest.raises(ValueError, match="depth_alpha"):
        plot.network_picture(atoms, depth_alpha=2.0)
    rope, _, _ = known_network("xy")
    rope.calc = None
    with pytest.raises(ValueError, match="FiberCalculator"):
        plot.network_picture(rope)
    atoms2d, _, _ = known_network("xy")
    with pytest.raises(ValueError, match="view"):
        plot.network_picture(atoms2d, view="xz")
    with pytest.raises(ValueError, match="labels"):
        plot.network_snapshots([atoms], [], "never.png")
    with pytest.raises(ValueError, match="ax"):
        plot.network_snapshots([atoms], [0.0], "never.png", ax=plt.gca())
    plt.close("all")
    with pytest.raises(ValueError, match="view"):  # a failing panel leaves no figure open
        plot.network_snapshots([atoms], [0.0], "never.png", view="xy")
    assert plt.get_fignums() == []


def test_network_snapshots_of_a_compressed_composite(tmp_path):
    """A real 2D composite: two panels in one PNG, every bond drawn."""
    from asestiff import RigidBodyFilter, fiber_network

    atoms = fiber_network(z=3, phi0=0.3, L=10, dim=2, seed=0)
    frames = []
    for eps in (-0.01, -0.2):
        RigidBodyFilter(atoms).apply_strain(eps)
        frame = atoms.copy()
        frame.calc = atoms.calc
        frames.append(frame)
    ax = plot.network_picture(frames[1], eps=-0.2)
    _, index, _, _ = bond_lines(ax)
    assert set(index) == set(range(len(atoms.calc.bonds)))
    circles = sum(len(c.get_offsets()) for c in by_gid(ax, "inclusions"))
    assert circles == atoms.info["n_inclusions"]
    plt.close("all")
    path = plot.network_snapshots(frames, [-0.01, "compressed"], tmp_path / "fig3.png", dpi=40)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plt.get_fignums() == []


def test_save_figure_records_its_source_and_keeps_another_ones(tmp_path):
    from asestiff.plot import figure_source, save_figure

    def fig():
        f, ax = plt.subplots()
        ax.plot([0, 1], [1, 0])
        return f

    path = tmp_path / "f.png"
    assert save_figure(fig(), path, close=True) == path and figure_source(path) is None
    keep = []
    # no recorded source: replaced, and now recorded
    assert save_figure(fig(), path, close=True, source="a.db", keep=keep) == path
    assert figure_source(path) == "a.db" and keep == []
    assert save_figure(fig(), path, close=True, source="a.db", keep=keep) == path
    before = path.read_bytes()
    assert save_figure(fig(), path, close=True, source="b.db", keep=keep) is None
    assert keep == [(path, "a.db")] and path.read_bytes() == before
    # without keep it is replaced
    assert save_figure(fig(), path, close=True, source="b.db") == path
    assert figure_source(path) == "b.db"
    assert figure_source(tmp_path / "none.png") is None
    pdf = tmp_path / "f.pdf"
    assert save_figure(fig(), pdf, close=True, source="a.db", keep=keep) == pdf
    assert figure_source(pdf) is None


def test_network_picture_writes_a_png_in_a_script(tmp_path):
    """README example 2: with path= the picture is written (a script's backend shows nothing),
    its own figure is closed, and a given Axes' figure is written but left open."""
    atoms, _, _ = known_network("xz")
    plt.close("all")
    path = tmp_path / "pictures" / "network.png"
    ax = plot.network_picture(atoms, path=path, dpi=40)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plt.get_fignums() == []  # made here: closed after writing
    assert by_gid(ax, "bonds")  # the Axes is still the picture
    fig, given = plt.subplots()
    assert plot.network_picture(atoms, ax=given, path=tmp_path / "given.png", dpi=40) is given
    assert (tmp_path / "given.png").stat().st_size > 1000
    assert plt.get_fignums() == [fig.number]
    plt.close("all")
