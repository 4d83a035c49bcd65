"""sphlab: a plugin-based validation toolkit for incompressible (projection) SPH."""

__version__ = "0.1.0"
