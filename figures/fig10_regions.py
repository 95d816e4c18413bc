"""Fig. 10: the eight design regions over (sqrt(e_SL), D), labelled I-VIII, with the boundaries
r12 (25), r23 (27), b12 (28) and rsubb (R subset of B, by direct containment).

The same map and drawing as `reachset map --out map.nc --plot map.png` (its default axes);
the values come from `sweeps.studies.region_map`, the drawing from `sweeps.plots.plot_region_map`.
"""

import time

import matplotlib.pyplot as plt
import numpy as np

from figures import common
from sweeps.plots import plot_region_map
from sweeps.studies.region_map import region_map

NAME = "fig10_regions"
SQRT_ESL = np.geomspace(0.05, 20.0, 400)
DAMPING = np.linspace(0.0, 0.95, 300)


def main(out_dir="figures"):
    ds = region_map(SQRT_ESL, DAMPING)
    fig, ax = plt.subplots(figsize=(6.4, 4.8), layout="constrained")
    plot_region_map(ds, ax)
    ax.set_title("Fig. 10: design regions (numbering of docs/theory.md)", fontsize=10)
    return common.save(fig, out_dir, NAME)


if __name__ == "__main__":
    t = time.perf_counter()
    print(main(), f"{time.perf_counter() - t:.1f} s")
