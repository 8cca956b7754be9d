"""octoarm: a 2D muscular-hydrostat (octopus) arm simulator and stiffness analyser.

The arm model is that of Yekutieli et al. (2005), specified in MODEL.md; the
stiffness method is that of Held, Yekutieli & Flash (ICRA 2012).

Importing octoarm enables 64-bit floats in JAX: the constant-area constraint
is held to 1e-9 relative and the stiffness probes difference displacements of
order 1e-7 m, both beyond float32.
"""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
