r"""Shear stiffening of fiber networks: σ(γ), the differential modulus K(γ) and γ_c.

The fiber-network field's standard protocol (Licup et al., PNAS 2015; Sharma
et al., Nat. Phys. 2016): at a fixed uniaxial strain ε (default 0), simple
shear γ is applied quasistatically in logarithmic steps (default 10⁻³ to 1),
every state is relaxed (:class:`~asestiff.QuasistaticPath`; inclusions, if
any, through :class:`~asestiff.RigidBodyFilter`), and at every step

- the shear stress σ(γ) = (1/V) ∂H/∂γ, with the strain of :mod:`asestiff.cell`
  (S(γ) = I + γ e_x ⊗ e_axis): σ_xz in 3D, σ_xy in 2D, ASE's sign (positive
  when the network resists a positive γ), V the volume (area) of the strained
  cell, constant under simple shear; with rigid inclusions the derivative along
  the filter's path (:func:`asestiff.protocols.shear.shear_stress`);
- the differential modulus K = dσ/dγ by linear response at the relaxed sheared
  state (:class:`~asestiff.ShearModulus`, ``method='hessian'``: at γ > 0 the
  linear-response shear modulus *is* K, as V is constant), and, as a check,
  ``K_fd`` from the finite differences of the recorded σ(γ)
  (``numpy.gradient``: second-order central differences on the uneven grid,
  one-sided at the ends). They agree where σ(γ) is smooth; a rearrangement
  between two steps (a contact, a snap-through) shows as a difference.

The state at γ = 0 is measured first: its K is the linear modulus G0.

**γ_c** is the inflection point of log K against log γ, the strain of the
largest d log K / d log γ (Sharma et al. 2016 and Shivers et al., PRL 2019,
for networks of finite κ; the same reading as this project's ε_c,ext of
extension, :func:`asestiff.analysis.critical_extension_strain`). Chosen over
an onset "K first exceeds c·G0" because that depends on the arbitrary c and,
through G0 ∝ κ, on κ, while the inflection converges to the critical strain of
the κ → 0 network, where K becomes nonzero; the onset reading is available as
:meth:`ShearStiffening.onset_strain`.
"""

import inspect
import time
import warnings

import numpy as np

from ..calculators.base import finite_float, integer_at_least
from .. import figures
from .quasistatic import QuasistaticPath
from .shear import ShearModulus, shear_stress

__all__ = ["ShearStiffening", "critical_shear_strain", "STEP_FIELDS"]

#: Per-step record of :class:`ShearStiffening`.
STEP_FIELDS = ("gamma", "sigma", "K", "K_fd", "K_converged", "energy", "energy_density",
               "stretch_fraction", "converged", "fmax", "nit", "seconds")

#: The :class:`QuasistaticPath` options that ``relax=`` may set (read off its signature).
_RELAX_OPTIONS = tuple(p for p in inspect.signature(QuasistaticPath).parameters
                       if p not in ("atoms", "reference_cell"))

#: Smallest peak d log K / d log γ that counts as stiffening. The bending plateau has
#: slope ~0 and the stiffening rise ≫ 1 (measured 5-7 on 2D L = 12 and 3D L = 6
#: networks at κ = 1e-4); slope 1 is K ∝ γ, no transition to locate.
MIN_STIFFENING_SLOPE = 1.0


def critical_shear_strain(gamma, K):
    """γ_c, the inflection point of log K(log γ) (see the module docstring).

    Parameters
    ----------
    gamma, K : (n,) float
        Shear strains and differential moduli (only γ > 0, K > 0 finite are used).

    Returns
    -------
    dict
        ``gamma_c``: the geometric midpoint of the interval of largest slope
        d log K / d log γ, refined to the vertex of the parabola through that slope
        and its neighbours (in log γ); NaN when fewer than three points remain, when
        the largest slope is in the first or last interval (not resolved: K still
        rises at the end of the range) or below :data:`MIN_STIFFENING_SLOPE`.
        ``max_slope``: that largest slope.
    """
    g, k = np.asarray(gamma, dtype=float), np.asarray(K, dtype=float)
    keep = np.isfinite(g) & np.isfinite(k) & (g > 0) & (k > 0)
    x, y = np.log(g[keep]), np.log(k[keep])
    order = np.argsort(x)
    x, y = x[order], y[order]
    out = dict(gamma_c=float("nan"), max_slope=float("nan"))
    if len(x) < 3:
        return out
    mid, slope = 0.5 * (x[1:] + x[:-1]), np.diff(y) / np.diff(x)
    j = int(np.argmax(slope))
    out["max_slope"] = float(slope[j])
    if not 0 < j < len(slope) - 1 or slope[j] < MIN_STIFFENING_SLOPE:
        return out
    a, b, _ = np.polyfit(mid[j - 1:j + 2], slope[j - 1:j + 2], 2)
    vertex = -b / (2 * a) if a < 0 else mid[j]
    out["gamma_c"] = float(np.exp(vertex if mid[j - 1] <= vertex <= mid[j + 1] else mid[j]))
    return out


class ShearStiffening:
    """σ(γ), K(γ) and γ_c under quasistatic simple shear at fixed ε.

    Parameters
    ----------
    atoms : ase.Atoms
        An unstrained asestiff system with its calculator (a fiber network, with
        or without inclusions). Not modified (the sweep runs on a copy).
    gammas : (n,) float, optional
        The shear strains, > 0 and increasing; γ = 0 is measured before them.
        Default ``numpy.logspace(log10(gamma_min), log10(gamma_max), n_gamma)``.
    eps : float
        The fixed uniaxial strain, > −1; reached from ε = 0 in steps of at most
        ``d_eps`` (each relaxed), before any shear.
    gamma_min, gamma_max, n_gamma : float, float, int
        The default logarithmic grid (10 steps per decade from 1e-3 to 1).
    d_eps : float
        Largest uniaxial step on the way to ``eps`` (the paper's 0.01).
    fmax : float
        Force tolerance of every relaxation (the linear response assumes force
        balance: keep ≤ 1e-8).
    steps : int
        Iteration limit of every relaxation.
    relax : dict, optional
        :class:`~asestiff.QuasistaticPath` options (``strategy``, ``memory``, ...).
    callback : callable, optional
        ``callback(record, path)`` after every measured step.

    Attributes (after :meth:`run`)
    ------------------------------
    steps : list of dict
        One record per strain, γ = 0 first (:data:`STEP_FIELDS`; σ, K in units of
        μ per length^(dim−1), energy in μ·length; γ = 0's ``converged`` covers the
        relaxations of the ε ramp too).
    G0 : float
        K at γ = 0.
    gamma_c : float
        :func:`critical_shear_strain` of the linear-response K (NaN: not resolved).
    converged : bool
        Every relaxation and every K converged.
    seconds : float
    final_path : QuasistaticPath
    """

    def __init__(self, atoms, gammas=None, eps=0.0, *, gamma_min=1e-3, gamma_max=1.0,
                 n_gamma=31, d_eps=0.01, fmax=1e-10, steps=100_000, relax=None, callback=None):
        if getattr(atoms, "calc", None) is None:
            raise ValueError("atoms: no calculator attached")
        if gammas is None:
            lo, hi = finite_float(gamma_min, "gamma_min"), finite_float(gamma_max, "gamma_max")
            if not 0 < lo < hi:
                raise ValueError(f"gamma_min and gamma_max must satisfy 0 < gamma_min < "
                                 f"gamma_max, got {gamma_min}, {gamma_max}")
            n = integer_at_least(n_gamma, "n_gamma", 2)
            gammas = np.logspace(np.log10(lo), np.log10(hi), n)
        try:
            gammas = np.asarray(gammas, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"gammas must be a sequence of numbers, got {gammas!r}") from None
        if (gammas.ndim != 1 or not len(gammas) or not np.all(np.isfinite(gammas))
                or gammas[0] <= 0 or np.any(np.diff(gammas) <= 0)):
            raise ValueError(f"gammas must be a 1D sequence of finite, positive, increasing "
                             f"strains, got {gammas!r}")
        self.gammas = gammas
        self.eps = finite_float(eps, "eps")
        if self.eps <= -1:
            raise ValueError(f"eps must be > -1, got {eps}")
        self.d_eps = finite_float(d_eps, "d_eps")
        if not 0 < self.d_eps < 1:
            raise ValueError(f"d_eps must be in (0, 1), got {d_eps}")
        self.fmax = finite_float(fmax, "fmax")
        if self.fmax <= 0:
            raise ValueError(f"fmax must be > 0, got {fmax}")
        self.max_steps = integer_at_least(steps, "steps", 1)
        relax = {} if relax is None else relax
        if not isinstance(relax, dict) or set(relax) - set(_RELAX_OPTIONS):
            raise ValueError(f"relax must be a dict of QuasistaticPath options "
                             f"{_RELAX_OPTIONS}, got {relax!r}")
        if callback is not None and not callable(callback):
            raise ValueError(f"callback must be callable, got {callback!r}")
        self.relax, self.callback = dict(relax), callback
        work = atoms.copy()
        work.calc = atoms.calc.copy()
        self.path = QuasistaticPath(work, **relax)
        self.path.require_unstrained("ShearStiffening")
        self._results = None

    def __repr__(self):
        return (f"ShearStiffening({self.path.atoms.get_chemical_formula()!r}, eps={self.eps:g}, "
                f"gammas={self.gammas[0]:g}..{self.gammas[-1]:g} ({len(self.gammas)}), "
                f"fmax={self.fmax:g})")

    def _result(self, name):
        if self._results is None:
            raise RuntimeError(f"ShearStiffening.{name} is known after run(); call run() first")
        return self._results[name]

    steps = property(lambda self: [dict(s) for s in self._result("steps")])
    G0 = property(lambda self: self._result("steps")[0]["K"])
    gamma_c = property(lambda self: self._result("gamma_c"))
    converged = property(lambda self: self._result("converged"))
    seconds = property(lambda self: self._result("seconds"))
    final_path = property(lambda self: self._result("final_path"))

    def arrays(self):
        """The per-step records as a dict of 1D arrays."""
        steps = self._result("steps")
        return {k: np.array([s[k] for s in steps]) for k in steps[0]}

    def to_dict(self):
        """Parameters and results as plain values (``steps`` as a dict of lists)."""
        return dict(eps=self.eps, d_eps=self.d_eps, fmax=self.fmax, max_steps=self.max_steps,
                    relax=dict(self.relax), G0=self.G0, gamma_c=self.gamma_c,
                    converged=self.converged, seconds=self.seconds,
                    steps={k: v.tolist() for k, v in self.arrays().items()})

    def plot(self, axes=None, title=None):
        """Both panels (K/G0 against σ/G0, K against γ with γ_c); returns the two Axes
        (:func:`asestiff.plot.stiffening_figure`, through the figure plug-in
        :mod:`asestiff.figures`; matplotlib is loaded on first use)."""
        return figures.draw("stiffening", self, axes=axes, title=title)

    def onset_strain(self, factor=2.0):
        """The first γ where K exceeds ``factor`` · G0 (log-interpolated between steps);
        NaN if never. The threshold reading of the stiffening onset."""
        factor = finite_float(factor, "factor")
        if factor <= 1:
            raise ValueError(f"factor must be > 1, got {factor}")
        a = self.arrays()
        g, k, above = a["gamma"], a["K"], a["K"] > factor * self.G0
        j = int(np.argmax(above))
        if not above[j] or j == 0 or not k[j - 1] > 0 or g[j - 1] <= 0:
            return float("nan") if not above[j] else float(g[j])
        t = np.log(factor * self.G0 / k[j - 1]) / np.log(k[j] / k[j - 1])
        return float(np.exp(np.log(g[j - 1]) + t * np.log(g[j] / g[j - 1])))

    # -- the sweep --------------------------------------------------------------------------

    def _measure(self, path, res):
        t0 = time.perf_counter()
        out = path.evaluate()
        energy = float(out["energy"])
        rec = dict(gamma=float(path.gamma), sigma=shear_stress(path.atoms, path.rigid),
                   energy=energy, energy_density=energy / path.volume,
                   stretch_fraction=(float(out["energy_stretch"]) / energy
                                     if energy > 0 and "energy_stretch" in out else float("nan")))
        try:
            # ShearModulus warns of its failures; recorded per step, summarised by run().
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                sm = ShearModulus(path, method="hessian", fmax=self.fmax).run()
            rec["K"], rec["K_converged"] = float(sm.G), bool(sm.converged)
        except (RuntimeError, np.linalg.LinAlgError) as exc:
            warnings.warn(f"ShearStiffening: K failed at gamma = {path.gamma:.4g}: {exc}",
                          RuntimeWarning, stacklevel=4)
            rec["K"], rec["K_converged"] = float("nan"), False
        rec.update(converged=bool(res.converged), fmax=float(res.fmax), nit=int(res.nit),
                   seconds=float(res.seconds) + time.perf_counter() - t0)
        if self.callback is not None:
            self.callback(rec, path)
        return rec

    def run(self):
        """Relax ε = 0, step to ε, then shear; returns self."""
        start = time.perf_counter()
        path = self.path
        n = int(np.ceil(abs(self.eps) / self.d_eps - 1e-9))
        ramp = [(self.eps * k / n, 0.0) for k in range(1, n + 1)]
        # ε = 0, then the uniaxial ramp: relaxed only; the last of them is γ = 0.
        results = [path.relax(self.fmax, self.max_steps)]
        results += path.sweep(ramp, lambda p, r: r, self.fmax, self.max_steps)
        steps = [self._measure(path, results[-1])]
        steps += path.sweep([(self.eps, g) for g in self.gammas], self._measure, self.fmax,
                            self.max_steps)
        # γ = 0 counts as converged only if the way there did.
        steps[0]["converged"] = all(r.converged for r in results)
        k_fd = np.gradient([s["sigma"] for s in steps], [s["gamma"] for s in steps])
        for s, k in zip(steps, k_fd):
            s["K_fd"] = float(k)
        bad = [s["gamma"] for s in steps if not (s["converged"] and s["K_converged"])]
        if bad:
            warnings.warn(f"ShearStiffening: {len(bad)} of {len(steps)} states did not converge "
                          f"(relaxation or K; gamma = {', '.join(f'{g:.3g}' for g in bad[:8])})",
                          RuntimeWarning, stacklevel=2)
        crit = critical_shear_strain([s["gamma"] for s in steps], [s["K"] for s in steps])
        self._results = dict(steps=[{k: s[k] for k in STEP_FIELDS} for s in steps],
                             gamma_c=crit["gamma_c"], converged=not bad, final_path=path,
                             seconds=time.perf_counter() - start)
        return self
