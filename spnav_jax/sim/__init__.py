"""The embedded simulator (procedural houses, JAX ray casting, batched dynamics) and AI2-THOR."""
