"""The reachable-set figure of a design target's arm (issue 17; docs/impedance.md).

    .venv/bin/python scripts/reachable_set.py configs/design-stiffen.toml SITE OUT.png [SAMPLES]

Samples the per-segment-and-group activations (scrambled Sobol, in [min_activation, 1] of the
file's [design], at least 0.3: lower activations may hold no posture), holds the arm of the
file's [arm] at the static equilibrium of each, and plots the exact translational stiffness
ellipse and rotational stiffness at SITE (octoarm.stiffness.reachable). Prints the ranges.
"""

from __future__ import annotations

import sys

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from octoarm.experiments.design import load_design  # noqa: E402
from octoarm.model.params import square_arm, tapered_arm  # noqa: E402
from octoarm.plot._style import save_figure  # noqa: E402
from octoarm.plot.reachable import figure_reachable  # noqa: E402
from octoarm.stiffness.design import Parameterisation, activation_basis  # noqa: E402
from octoarm.stiffness.reachable import reachable_impedance, sample_thetas  # noqa: E402


def main(path: str, site: int, out: str, samples: int = 256) -> None:
    spec = load_design(path)
    a, d = spec["arm"], spec["design"]
    if a["shape"] == "tapered":
        params = tapered_arm(a["n_segments"], length_m=a["length_m"], width_base_m=a["width_base_m"],
                             width_tip_m=a["width_tip_m"], gravity=a["gravity"])
    else:
        params = square_arm(a["n_segments"], length_m=a["length_m"], gravity=a["gravity"])
    basis = activation_basis(a["n_segments"], Parameterisation.SEGMENT_GROUP)
    lo = max(d["min_activation"], 0.3)
    thetas = sample_thetas(basis.matrix.shape[1], samples, min_activation=lo, seed=0)
    rs = reachable_impedance(params, basis, thetas, [site])
    target = next((t.get("K_translational") for t in d["targets"] if t["site"] == site), None)
    save_figure(figure_reachable(rs, 0, f"site {site} (boundary {site + 1})", target), out)
    for name, unit in (("eig_major", "N/m"), ("eig_minor", "N/m"), ("size", "(N/m)^2"),
                       ("shape", "1"), ("delta_orientation_deg", "deg"), ("K_rotational", "N m/rad")):
        v = getattr(rs, name)[:, 0]
        print(f"{name}: {np.nanmin(v):.4g} .. {np.nanmax(v):.4g} {unit} (median {np.nanmedian(v):.4g})")
    print(f"held {int(rs.held.sum())}/{len(rs.held)}; largest equilibrium residual "
          f"{np.nanmax(rs.residual_n):.2e} N; stable {int(rs.stable.sum())}"
          f"/{len(rs.stable)}")


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3], *(int(x) for x in sys.argv[4:5]))
