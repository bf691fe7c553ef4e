"""spnav_jax: pure-JAX mapping, planning, simulation and evaluation for spatial navigation.

Submodules are imported explicitly (``from spnav_jax import mapping``); importing the package
itself is cheap and never imports torch.
"""

__version__ = "0.1.0"
