"""The package version, in a module that imports nothing (read by setuptools, the CLI and the ONNX manifest)."""

__version__ = "0.1.0"
