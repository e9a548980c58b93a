"""Restricted unpickling of the pickles that hand datasets and the MANO model ship.

Why not ``pickle.load``: a pickle can name any importable callable and the loader calls it, so
opening a downloaded ``.pkl`` with the stock unpickler runs whatever the file says. The official
MANO model (``MANO_RIGHT.pkl``), TACO's ``Hand_Poses/*.pkl`` and OakInk2's ``anno_preview/*.pkl``
are pickles, so we read them with an unpickler whose ``find_class`` only resolves an allow-list:

- numpy arrays, dtypes and scalars (the numpy 1 and numpy 2 module names);
- builtins used by the pickle protocol itself (``object``, ``copyreg._reconstructor``,
  ``_codecs.encode`` for bytes under protocol 2, ``collections.OrderedDict``);
- ``chumpy.ch.Ch`` (MANO's arrays are chumpy objects): mapped to a stub that keeps the pickled
  state; :func:`to_plain` turns it into the numpy array stored in the state's ``x`` entry, so
  chumpy itself is never needed nor imported (the approach used by several SMPL/MANO loaders that
  register a fake ``chumpy.ch.Ch`` class);
- ``scipy.sparse`` CSC/CSR matrices (MANO's ``J_regressor``): mapped to a stub whose state
  (``data``, ``indices``, ``indptr``, ``_shape``) becomes a dense numpy array;
- torch tensors pickled with plain ``pickle.dump`` (TACO, OakInk2): ``torch._utils
  ._rebuild_tensor_v2`` plus ``torch.storage._load_from_bytes``, which we replace by a version
  that calls ``torch.load(..., weights_only=True)`` (torch's own calls ``weights_only=False``).

Anything else raises :class:`~contactflow.core.errors.FileFormatError` naming the global.
"""

from __future__ import annotations

import collections
import copyreg
import io
import pickle
from pathlib import Path

import numpy as np
import torch

from contactflow.core.errors import FileFormatError


class ChumpyStub:
    """Stand-in for ``chumpy.ch.Ch``: keeps the pickled ``__dict__`` (the array is in ``x``)."""

    def __setstate__(self, state):
        self.state = state if isinstance(state, dict) else {"x": state}


class SparseStub:
    """Stand-in for a pickled ``scipy.sparse`` CSC/CSR matrix."""

    layout = "csc"

    def __setstate__(self, state):
        self.state = state


class CsrStub(SparseStub):
    layout = "csr"


def _numpy_reconstruct():
    try:
        from numpy._core.multiarray import _reconstruct, scalar  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1
        from numpy.core.multiarray import _reconstruct, scalar
    return _reconstruct, scalar


def _safe_load_from_bytes(b: bytes):
    return torch.load(io.BytesIO(b), weights_only=True)


def _torch_globals() -> dict:
    try:
        import torch._utils
    except ImportError:  # pragma: no cover - torch is a hard dependency
        return {}
    return {
        ("torch._utils", "_rebuild_tensor_v2"): torch._utils._rebuild_tensor_v2,
        ("torch._utils", "_rebuild_tensor"): torch._utils._rebuild_tensor,
        ("torch._utils", "_rebuild_parameter"): torch._utils._rebuild_parameter,
        ("torch.storage", "_load_from_bytes"): _safe_load_from_bytes,
        ("torch", "Size"): torch.Size,
    }


def _allowed() -> dict:
    reconstruct, scalar = _numpy_reconstruct()
    allowed = {
        ("builtins", "object"): object,
        ("__builtin__", "object"): object,
        ("copy_reg", "_reconstructor"): copyreg._reconstructor,
        ("copyreg", "_reconstructor"): copyreg._reconstructor,
        ("_codecs", "encode"): __import__("_codecs").encode,
        ("collections", "OrderedDict"): collections.OrderedDict,
        ("chumpy.ch", "Ch"): ChumpyStub,
        ("chumpy", "Ch"): ChumpyStub,
    }
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        allowed[(mod, "_reconstruct")] = reconstruct
        allowed[(mod, "scalar")] = scalar
    allowed[("numpy", "ndarray")] = np.ndarray
    allowed[("numpy", "dtype")] = np.dtype
    for mod in ("scipy.sparse.csc", "scipy.sparse._csc", "scipy.sparse.compressed"):
        allowed[(mod, "csc_matrix")] = SparseStub
    for mod in ("scipy.sparse.csr", "scipy.sparse._csr"):
        allowed[(mod, "csr_matrix")] = CsrStub
    allowed.update(_torch_globals())
    return allowed


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that resolves only the allow-listed globals of this module's docstring."""

    def __init__(self, file, source: str | Path = "<pickle>", **kw):
        super().__init__(file, **kw)
        self.source = str(source)
        self.allowed = _allowed()

    def find_class(self, module: str, name: str):
        if (module, name) in self.allowed:
            return self.allowed[(module, name)]
        if module.startswith("numpy") and name.startswith("dtype"):  # numpy 2 dtype classes, e.g. Float64DType
            return np.dtype
        if module.startswith("chumpy"):
            raise FileFormatError(self.source, f"chumpy object '{module}.{name}' is not a plain array "
                                  "(only chumpy.ch.Ch terminals can be read without chumpy)")
        raise FileFormatError(self.source, f"pickle refers to '{module}.{name}', which is not on the "
                              "allow-list of safe types (numpy, chumpy arrays, scipy sparse, torch tensors)")


def to_plain(value, source: str = "<pickle>"):
    """Recursively turn stubs into numpy arrays and torch tensors into numpy arrays."""
    if isinstance(value, ChumpyStub):
        if "x" not in value.state:
            raise FileFormatError(source, f"chumpy object without an 'x' array (keys {sorted(value.state)})")
        return np.asarray(to_plain(value.state["x"], source))
    if isinstance(value, SparseStub):
        st = value.state
        try:
            import scipy.sparse as sp

            cls = sp.csc_matrix if value.layout == "csc" else sp.csr_matrix
            shape = tuple(st.get("_shape", st.get("shape")))
            return cls((np.asarray(st["data"]), np.asarray(st["indices"]), np.asarray(st["indptr"])),
                       shape=shape).toarray()
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(source, f"unreadable sparse matrix state: {exc}") from exc
    if isinstance(value, dict):
        return {k.decode("latin1") if isinstance(k, bytes) else k: to_plain(v, source) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        out = [to_plain(v, source) for v in value]
        return out if isinstance(value, list) else tuple(out)
    if type(value).__module__.startswith("torch") and hasattr(value, "detach"):
        return value.detach().cpu().numpy()
    return value


def load_pickle(path: str | Path):
    """Load a pickle with :class:`RestrictedUnpickler` and return plain Python/numpy data.

    Raises:
        FileFormatError: the file is missing, not a pickle, or refers to a type off the allow-list.
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, "file not found")
    try:
        with open(path, "rb") as f:
            raw = RestrictedUnpickler(f, source=path, encoding="latin1").load()
    except FileFormatError:
        raise
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, IndexError, TypeError,
            ValueError, RuntimeError) as exc:
        raise FileFormatError(path, f"not a readable pickle ({type(exc).__name__}: {exc})") from exc
    return to_plain(raw, str(path))
