"""Building a rope-model sample: the Delaunay ropes from the halo against all images.

For each case a packing is grown as :func:`asestiff.rope_packing` grows it, then
:func:`asestiff.structures.delaunay_ropes` is timed (CPU time, best of 3) with its default
halo (the images within 0.3 cell widths, kept when its circumsphere test holds) and with
``halo=None`` (all 3^dim images, asestiff ≤ 0.6.3), and the two results are compared
array by array. The whole :func:`rope_packing` is timed too.

Run:  python benchmarks/ropes.py [--seeds 0 1 2]
"""

import argparse
import time

import numpy as np

from asestiff import rope_packing
from asestiff.structures import delaunay_ropes

CASES = [(3, 1000, 0.05), (3, 1000, 0.3), (3, 1000, 0.6), (2, 900, 0.4), (2, 900, 0.8)]


def best_cpu(call, rounds=3):
    best = np.inf
    for _ in range(rounds):
        t = time.process_time()
        out = call()
        best = min(best, time.process_time() - t)
    return best, out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    args = parser.parse_args(argv)
    print(f"{'dim':>3} {'n':>5} {'phi0':>5} {'seed':>4} {'halo s':>8} {'all s':>8} "
          f"{'ratio':>6} {'same':>5} {'rope_packing s':>15}")
    for dim, n, phi0 in CASES:
        for seed in args.seeds:
            packing_s, atoms = best_cpu(lambda: rope_packing(dim, n, phi0, seed))
            x, cell = atoms.positions, atoms.cell.array
            halo_s, a = best_cpu(lambda: delaunay_ropes(x, cell, dim))
            full_s, b = best_cpu(lambda: delaunay_ropes(x, cell, dim, halo=None))
            same = all(np.array_equal(p, q) for p, q in zip(a, b))
            print(f"{dim:3d} {n:5d} {phi0:5.2f} {seed:4d} {halo_s:8.3f} {full_s:8.3f} "
                  f"{full_s / halo_s:6.1f} {str(same):>5} {packing_s:15.3f}")


if __name__ == "__main__":
    main()
