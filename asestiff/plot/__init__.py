"""Figures: rope-model phase diagrams, compression curves, snapshots; fiber networks (Fig. 3);
the composite's rheology (Fig. 4); shear stiffening.

One module per figure family; every public name is importable from here
(``from asestiff import plot; plot.phase_diagram(...)``):

- :mod:`asestiff.plot.common`: what they share (rows, Axes, :func:`save_figure`,
  :func:`figure_source`, :data:`PHI_J`, :data:`PHI_P`);
- :mod:`asestiff.plot.rope`: the rope model (Fig. 2, S1-S3);
- :mod:`asestiff.plot.network`: fiber networks and inclusions (Fig. 3);
- :mod:`asestiff.plot.states`: the pictures of the states a GSD file holds (Fig. 2a, 3),
  each model by its own picture;
- :mod:`asestiff.plot.rheology`: the composite's G(ε), H_S/H, Γ curves;
- :mod:`asestiff.plot.fig4`: the composite's figure files (Fig. 4, S6-S8, S12);
- :mod:`asestiff.plot.stiffening`: shear stiffening (K against σ and γ).

No protocol imports this package: a protocol's result is data (e.g.
:meth:`asestiff.UniaxialCompression.row`), drawn here (:func:`compression_plot`).
A protocol's ``plot()`` reaches its figure through the plug-in registry
:mod:`asestiff.figures`, which this package fills on import.

Every plotting function takes ``ax=None`` (a new figure is made when it is
None) and returns the :class:`matplotlib.axes.Axes` it drew on; nothing here
calls ``plt.show()``. Conventions (strain sign, cells, rope vectors) are those
of :mod:`asestiff.cell`: ε < 0 is compression, and every strain axis below is
drawn with ε = 0 at the top and compression increasing downwards. The
composite's G(ε) curves (Fig. 4) are the exception the paper makes: ε runs
along the horizontal axis, compression to the left of ε = 0, extension to its
right.

Input rows
----------
The summary figures read *rows* of a results database, one per sample: a
mapping (or an ``ase.db`` row, anything with ``.get``) with the parameters
``dim``, ``n``, ``phi0``, ``lambda_c``, ``seed``, the measured critical
strains ``eps_c`` and ``eps_j`` (absent, None or NaN when the sweep stopped
before reaching them), their coarse-step estimates ``eps_c_coarse`` and
``eps_j_coarse``, a ``converged`` flag, and ``data``, a dict of per-step
arrays (``eps``, ``energy_density`` = H/V, ``rope_fraction`` = H_rope/H,
``repulsion_fraction`` = H_rep/H, ``n_taut``, ``n_contacts``,
``max_stretch``, ``converged``).

The composite's figures (:func:`rheology_curve_plot`, :func:`rheology_figures`)
read rows of the composite's rheology task
(:data:`asestiff.protocols.rheology.FIBER_RHEOLOGY`) instead, one per strain
branch, joined into curves by :func:`asestiff.analysis.rheology_curves`.

Means and error bars are over the samples that reached a strain; the count
that did not is reported by :func:`group_stats` (a mean over the samples that
got there is biased towards small |ε| when some did not).
"""

from ..figures import register as _register_figure
from .common import PHI_J, PHI_P, figure_source, save_figure
from .fig4 import rheology_figures
# The bond colours of Fig. 3, read by tests (asestiff.plot was one module up to 0.9.0.dev0).
from .network import (_COMPRESSED_COLOR, _STRETCHED_COLOR, network_picture,  # noqa: F401
                      network_segments, network_snapshots)
from .rheology import rheology_curve_plot
from .rope import (compression_curves, compression_plot, eps_c_family, group_stats,
                   lambda_diagram, paper_figures, phase_diagram, snapshot, snapshot_atoms)
from .states import state_pictures
from .stiffening import (modulus_strain_plot, modulus_stress_plot, save_stiffening_figure,
                         stiffening_curves, stiffening_figure)

__all__ = [
    "PHI_J",
    "PHI_P",
    "compression_curves",
    "compression_plot",
    "eps_c_family",
    "group_stats",
    "lambda_diagram",
    "network_picture",
    "network_segments",
    "network_snapshots",
    "paper_figures",
    "phase_diagram",
    "rheology_curve_plot",
    "rheology_figures",
    "save_figure",
    "figure_source",
    "snapshot",
    "state_pictures",
    "snapshot_atoms",
    "stiffening_curves",
    "modulus_stress_plot",
    "modulus_strain_plot",
    "stiffening_figure",
    "save_stiffening_figure",
]

# The figures of the protocols' plot() methods (asestiff.figures).
_register_figure("compression", compression_plot)
_register_figure("stiffening", stiffening_figure)
