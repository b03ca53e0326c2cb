"""Write a random MANO model pickle in the layout, and with the pickle opcodes, of the released files.

The official ``MANO_RIGHT.pkl`` is licence-gated, so tests use this stand-in. It is a Python-2 protocol-2
pickle of a dict: numpy arrays through ``numpy.core.multiarray._reconstruct`` with their raw data as
Python-2 ``str`` (BINSTRING), ``J_regressor`` a real ``scipy.sparse.csc_matrix``, and ``shapedirs`` a
``chumpy.reordering.Select`` of the first 10 of 20 directions of a ``chumpy.ch.Ch``. The chumpy objects
are written as Python 2 wrote them, NEWOBJ of the class then BUILD with the dict chumpy's
``Ch.__getstate__`` returns (its ``__dict__`` less ``_parents`` and ``_cache``), without chumpy installed.
"""

from __future__ import annotations

import os
import pickle
import struct

import numpy as np
from scipy import sparse

V, J, F, POSE = 778, 16, 1538, 45
STORED_SHAPE_DIRS = 20
SHAPE_DIRS = 10
HANDS_COEFFS = 1554

MANO_PARENTS = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14)
"""MANO's joint tree: wrist, then index, middle, little, ring, thumb, three joints each."""

ROOT_PARENT = 4294967295
"""The root's parent as the released ``kintree_table`` stores it (-1 as an unsigned 32-bit value)."""


class ChumpyCh:
    """Pickles as ``chumpy.ch.Ch``; its ``__dict__`` is the state chumpy's ``__getstate__`` returns."""

    def __init__(self, x: np.ndarray) -> None:
        # Ch.__new__ sets these; _dirty_vars holds the terms set since the last evaluation.
        self._dirty_vars = {"x"}
        self._itr = None
        self._make_dense = False
        self._make_sparse = False
        self._depends_on_deps: dict[str, object] = {}
        self.x = x


class ChumpySelect:
    """Pickles as ``chumpy.reordering.Select``, what ``Ch.__getitem__`` builds: ``a.r.ravel()[idxs]``."""

    def __init__(self, a: ChumpyCh, key: tuple[slice, ...]) -> None:
        picked = np.arange(a.x.size).reshape(a.x.shape)[key]
        self._dirty_vars = {"a", "idxs", "preferred_shape"}
        self._itr = None
        self._make_dense = False
        self._make_sparse = False
        self._depends_on_deps: dict[str, object] = {}
        self.a = a
        self.idxs = picked.ravel()
        self.preferred_shape = picked.shape


_CHUMPY_GLOBALS = {ChumpyCh: ("chumpy.ch", "Ch"), ChumpySelect: ("chumpy.reordering", "Select")}


class Py2Pickler(pickle._Pickler):
    """Protocol-2 pickler writing ``str`` and ``bytes`` as Python 2 wrote ``str`` and naming chumpy's classes.

    Python 3 writes bytes at protocol 2 as ``_codecs.encode(...)`` calls, which a Python-2 file never holds;
    Python 2 wrote its ``str`` (raw array data, dict keys) as SHORT_BINSTRING / BINSTRING.
    """

    dispatch = pickle._Pickler.dispatch.copy()

    def __init__(self, file: object) -> None:
        super().__init__(file, protocol=2)

    def save_py2_str(self, obj: bytes | str) -> None:
        """One Python-2 ``str``: ASCII text or raw bytes."""
        if isinstance(obj, str):
            if not obj.isascii():
                self.save_str(obj)  # a Python-2 unicode object
                return
            raw = obj.encode("ascii")
        else:
            raw = obj
        if len(raw) < 256:
            self.write(pickle.SHORT_BINSTRING + bytes([len(raw)]) + raw)
        else:
            self.write(pickle.BINSTRING + struct.pack("<i", len(raw)) + raw)
        self.memoize(obj)

    dispatch[bytes] = save_py2_str
    dispatch[str] = save_py2_str

    def save_global(self, obj: object, name: str | None = None) -> None:
        """``GLOBAL module name``, with chumpy's module paths for the stand-in classes and NumPy 1's paths.

        NumPy 2 moved ``numpy.core`` to ``numpy._core``; the released files, written by NumPy 1, name
        ``numpy.core``, so a global from ``numpy._core`` is written under that path whichever NumPy runs.
        """
        if obj in _CHUMPY_GLOBALS:
            module, qualname = _CHUMPY_GLOBALS[obj]
        else:
            qualname = name or obj.__qualname__
            module = pickle.whichmodule(obj, qualname)
            if not module.startswith("numpy._core"):
                super().save_global(obj, name)
                return
            module = "numpy.core" + module.removeprefix("numpy._core")
        self.write(pickle.GLOBAL + f"{module}\n{qualname}\n".encode("ascii"))
        self.memoize(obj)


def write_synthetic_mano_pickle(path: str | os.PathLike[str], rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Write a random MANO model to ``path`` and return the dense arrays it holds.

    Returned (V = 778, J = 16): ``v_template`` (V, 3), ``shapedirs`` (V, 3, 10) (what the Select over the
    stored (V, 3, 20) directions yields, sliced here from the floats, not through its indices),
    ``posedirs`` (V, 3, 135),
    ``J_regressor`` (J, V) dense, ``weights`` (V, J) rows summing to 1, ``kintree_table`` (2, J) int64,
    ``f`` (1538, 3) uint32, ``hands_components`` (45, 45), ``hands_mean`` (45,), ``hands_coeffs`` (1554, 45),
    ``J`` (J, 3), ``bs_style`` and ``bs_type`` as 0-d str arrays. Floats are float64.
    """
    v_template = rng.normal(scale=0.05, size=(V, 3))
    shapedirs_stored = rng.normal(scale=1e-3, size=(V, 3, STORED_SHAPE_DIRS))
    # A joint is regressed from a few vertices with convex weights, as in the released regressor.
    regressor = np.zeros((J, V))
    for joint in range(J):
        support = rng.choice(V, size=12, replace=False)
        regressor[joint, support] = rng.dirichlet(np.ones(support.size))
    weights = rng.random((V, J))
    weights /= weights.sum(axis=1, keepdims=True)
    kintree_table = np.array([MANO_PARENTS, range(J)], dtype=np.int64)
    kintree_table[0, 0] = ROOT_PARENT

    dense = {
        "v_template": v_template,
        "shapedirs": shapedirs_stored[:, :, :SHAPE_DIRS].copy(),
        "posedirs": rng.normal(scale=1e-3, size=(V, 3, 9 * (J - 1))),
        "J_regressor": regressor,
        "weights": weights,
        "kintree_table": kintree_table,
        "f": rng.integers(0, V, size=(F, 3)).astype(np.uint32),
        "hands_components": rng.normal(size=(POSE, POSE)),
        "hands_mean": rng.normal(scale=0.1, size=POSE),
        "hands_coeffs": rng.normal(size=(HANDS_COEFFS, POSE)),
        "J": regressor @ v_template,
        "bs_style": np.array("lbs"),
        "bs_type": np.array("lrotmin"),
    }
    stored = {key: value for key, value in dense.items() if key not in {"bs_style", "bs_type"}}
    stored["bs_style"] = "lbs"
    stored["bs_type"] = "lrotmin"
    stored["J_regressor"] = sparse.csc_matrix(regressor)
    stored["shapedirs"] = ChumpySelect(ChumpyCh(shapedirs_stored), (slice(None), slice(None), slice(SHAPE_DIRS)))
    with open(path, "wb") as file:
        Py2Pickler(file).dump(stored)
    return dense
