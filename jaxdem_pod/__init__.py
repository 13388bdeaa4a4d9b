"""jaxdem_pod: differentiable DEM with YADE's concrete particle model and POD reduced-order runs.

Importing the package turns on float64 in JAX: CPM strains are 1e-7..1e-4 differences of
millimetre distances, which float32 cannot represent.
"""
import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
