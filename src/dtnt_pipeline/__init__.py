"""dtnt-pipeline: DenseTNT as a reproducible, columnar command-line pipeline.

The public Python API (load a model.pt, predict, read stage folders) is `dtnt_pipeline.api` (docs/python_api.md).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("dtnt-pipeline")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
