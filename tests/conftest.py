"""Test configuration: 64-bit floats and strict dtype promotion, as STYLE.md asks."""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
