"""Prototype: Levenberg–Marquardt (PSD Hessian + λI, sparse LU) against asestiff.LBFGS on rope states.

Measured 2026-12-12 on 2D N = 400, φ0 = 0.6 (python benchmarks/lm_prototype.py 2 400 0.6 12):
LM did not reach the floppy target or fmax = 1e-9 within 2000 iterations (8–15 s per strain step)
from ε = −0.03 on, where L-BFGS converged; the active set changes at nearly every step, so the
quadratic model is wrong beyond a small trust radius. Kept as the evidence for issue 2, item 6.
"""
import sys, time
import numpy as np, scipy.sparse as sp, scipy.sparse.linalg as spla
from asestiff.structures import rope_packing
from asestiff.cell import apply_strain, cell_volume
from asestiff.optimize import LBFGS

def lm(atoms, fmax=1e-9, target=0.0, maxit=2000, verbose=False):
    calc = atoms.calc; dim = calc.check_atoms(atoms); n=len(atoms); cell=atoms.cell.array.copy()
    x = np.ascontiguousarray(atoms.positions[:, :dim]).copy()
    def ev(x):
        o = calc.evaluate(x, cell); return o["energy"], -o["forces"].ravel()
    e, g = ev(x); nfev=1; lam=None; nu=2.0; tsolve=0
    for it in range(maxit):
        fm = np.sqrt(np.max(np.sum(g.reshape(n,dim)**2,1)))
        if fm <= fmax or e <= target: break
        H = calc.hessian(x, cell, psd=True).tocsc()
        d = H.diagonal()
        if lam is None: lam = 1e-3*np.max(d)
        while True:
            t=time.perf_counter()
            A = (H + lam*sp.identity(H.shape[0], format='csc')).tocsc()
            lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
            p = -lu.solve(g); tsolve += time.perf_counter()-t
            pred = -(g@p) - 0.5*p@(H@p)
            xn = x + p.reshape(n,dim); en, gn = ev(xn); nfev+=1
            rho = (e-en)/pred if pred>0 else -1
            roundoff = abs(e-en) <= 1e-12*abs(e)
            if rho > 1e-4 or (roundoff and np.linalg.norm(gn) < np.linalg.norm(g)):
                x, e, g = xn, en, gn
                lam *= max(1/3, 1-(2*min(rho,1)-1)**3) if rho>0 else 1/3; nu=2
                break
            lam *= nu; nu *= 2
            if lam > 1e10: return x, e, it, nfev, tsolve, False
        if verbose: print(it, e, fm, lam, rho)
    atoms.positions[:, :dim] = x
    return x, e, it, nfev, tsolve, fm<=fmax or e<=target

dim, n, phi = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
a = rope_packing(dim, n, phi, seed=1)
b = a.copy(); from asestiff.calculators import RopeCalculator
c0=a.calc; b.calc = RopeCalculator(c0.radii, c0.ropes, c0.rest_lengths, c0.shifts)
for k in range(1, int(sys.argv[4])+1):
    eps = -0.01*k
    apply_strain(a, eps); V = cell_volume(a.cell.array, dim)
    t=time.perf_counter(); x,e,it,nfev,ts,ok = lm(a, target=1e-13*V); t1=time.perf_counter()-t
    apply_strain(b, eps)
    t=time.perf_counter(); o=LBFGS(b); o.run(fmax=1e-9, steps=200000, energy_target=1e-13*V); t2=time.perf_counter()-t
    print(f"eps {eps:.2f} LM: H/V {e/V:.3e} it {it} nfev {nfev} {t1:.2f}s (solve {ts:.2f}) ok {ok} | LBFGS H/V {o.result.energy/V:.3e} nit {o.result.nit} {t2:.2f}s")
