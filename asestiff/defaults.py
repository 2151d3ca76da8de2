"""Protocol defaults that modules below the protocols read too.

The figures fill in what a stored protocol left out with these (a row of a
:class:`~asestiff.Rheology` run that did not name ``method`` measured G by the
default); the protocols take their defaults from here, so the two cannot drift.
Nothing of asestiff is imported here.
"""

__all__ = ["RHEOLOGY_METHOD", "RHEOLOGY_DGAMMA", "DETACHED_CONTACT_REACH"]

#: :class:`~asestiff.Rheology`: the :class:`~asestiff.ShearModulus` method at every step
#: (the paper's ±dγ secant) and its shear step dγ.
RHEOLOGY_METHOD = "finite-difference"
RHEOLOGY_DGAMMA = 0.01

#: ``QuasistaticPath(contact_reach=...)`` of composites with detached inclusions (Fig. S12:
#: ``asestiff rheology --detached``, tutorial 5): they are held by stiff contacts only, and
#: at L = 15 their relaxations ran past 10⁵ iterations a step without anticipated contacts
#: (``benchmarks/detached_relax.py``). Attached composites keep 0 (no gain).
DETACHED_CONTACT_REACH = 3e-4
