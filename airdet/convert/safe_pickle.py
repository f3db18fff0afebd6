"""A restricted unpickler for Caffe2 / Detectron ``.pkl`` weight files: dicts of numpy arrays, nothing else.

``pickle.load`` calls whatever global a file names (``os.system`` included). This unpickler resolves only the
globals that rebuild a numpy array (``numpy.core.multiarray._reconstruct``, ``ndarray``, ``dtype`` and
``scalar``, plus ``_codecs.encode``, which protocol 2 uses for bytes); containers, numbers and strings are pickle opcodes and need none. Any other global, and any
persistent id, stops the load with an error that names it, before anything from the file runs.
"""
from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

import numpy as np


def _numpy_global(module: str, name: str) -> Any | None:
    # numpy 2 moved numpy.core to numpy._core; files written by either name the one their numpy had
    if module in ("numpy.core.multiarray", "numpy._core.multiarray") and name in ("_reconstruct", "scalar"):
        from numpy._core import multiarray

        return getattr(multiarray, name)
    if module == "numpy" and name in ("ndarray", "dtype"):
        return getattr(np, name)
    if module == "_codecs" and name == "encode":  # how protocol 2 from Python 3 stores bytes: str -> bytes
        import codecs

        return codecs.encode
    return None


class UnsafePickleError(pickle.UnpicklingError, ValueError):
    """The file asks for something other than numpy arrays and plain containers."""


class ArrayUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        obj = _numpy_global(module, name)
        if obj is None:
            raise UnsafePickleError(f"refusing to load global {module}.{name}: only numpy arrays and plain "
                                    "containers are allowed in a weights .pkl")
        return obj

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError(f"refusing persistent id {pid!r} in a weights .pkl")


def load_array_pickle(path: str | Path) -> Any:
    """Load a ``.pkl`` of numpy arrays and plain containers (Python 2 pickles too, read as latin-1).

    Raises:
        UnsafePickleError: the file names any other global.
    """
    data = Path(path).read_bytes()
    return ArrayUnpickler(io.BytesIO(data), encoding="latin1").load()
