"""Read an official MANO model pickle (``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl``) without chumpy or scipy.

The released files are Python-2 protocol-2 pickles of a dict. Most values are numpy arrays; ``J_regressor``
is a ``scipy.sparse`` CSC matrix and ``shapedirs`` a chumpy expression: a ``chumpy.reordering.Select``
of the first 10 of 20 shape directions of a ``chumpy.ch.Ch`` holding a (778, 3, 20) array.

A pickle can call any importable function, so the file is read by an unpickler that resolves only the
globals listed in ``_ALLOWED`` and refuses every other one with :class:`ManoPickleError`. The numpy, scipy and
chumpy classes resolve to stand-ins that merely keep their pickled state; after loading, each value is turned
into a dense numpy array the way scipy's ``toarray()`` and chumpy's ``Select.compute_r`` would. The reading is
bounded (``bounded_pickle``): the file's size, the opcodes it runs, every array's size checked against what the
file holds or declares before it is allocated (a CSC matrix's shape among them), and nested lists counted first.
"""

from __future__ import annotations

import codecs
import logging
import os
import pickle
from collections.abc import Callable
from typing import Any

import numpy as np

from .bounded_pickle import (
    BoundedUnpickler,
    LimitError,
    PickledArray,
    bounded_array,
    bounded_numpy_globals,
    bounded_set,
    check_elements,
    read_bounded,
)
from .errors import HandMocapError

log = logging.getLogger(__name__)

MANO_VERTICES = 778
MANO_JOINTS = 16
MANO_FACES = 1538
MANO_POSE_DIMS = 45
MANO_MIN_SHAPE_DIRS = 10

_EXPECTED_SHAPES: dict[str, tuple[int | None, ...]] = {
    "v_template": (MANO_VERTICES, 3),
    "shapedirs": (MANO_VERTICES, 3, None),  # the caller takes the first 10 directions
    "posedirs": (MANO_VERTICES, 3, 9 * (MANO_JOINTS - 1)),
    "J_regressor": (MANO_JOINTS, MANO_VERTICES),
    "weights": (MANO_VERTICES, MANO_JOINTS),
    "kintree_table": (2, MANO_JOINTS),
    "f": (MANO_FACES, 3),
    "hands_components": (MANO_POSE_DIMS, MANO_POSE_DIMS),
    "hands_mean": (MANO_POSE_DIMS,),
}
"""Required keys and their shapes; ``None`` is a free axis."""


class ManoPickleError(HandMocapError, ValueError):
    """A MANO pickle could not be read or is not a MANO model; the message names the file and the problem."""


class _PickledState:
    """Stand-in for a class pickled as NEWOBJ + BUILD: keeps the state, runs nothing."""

    def __setstate__(self, state: Any) -> None:
        self.state = state


class _ChumpyCh(_PickledState):
    """``chumpy.ch.Ch``: chumpy's ``__getstate__`` is the object's ``__dict__``; the array is ``x``."""


class _ChumpySelect(_PickledState):
    """``chumpy.reordering.Select``: ``a.ravel()[idxs].reshape(preferred_shape)``."""


class _CscMatrix(_PickledState):
    """``scipy.sparse`` CSC matrix: state holds ``data``, ``indices``, ``indptr`` and ``_shape`` (or ``shape``)."""


class _CsrMatrix(_PickledState):
    """``scipy.sparse`` CSR matrix, stored like CSC with rows and columns swapped."""


def _latin1_encode(text: str, encoding: str) -> bytes:
    """``_codecs.encode`` as Python 3 writes bytes at protocol 2; any codec but latin1 is refused."""
    try:
        is_latin1 = codecs.lookup(encoding).name == "iso8859-1"
    except LookupError:
        is_latin1 = False
    if not is_latin1:
        raise pickle.UnpicklingError(f"_codecs.encode with codec {encoding!r}: not part of a MANO model pickle")
    return text.encode("latin1")


def numpy_globals() -> dict[tuple[str, str], object]:
    """(module, name) → callable for the functions numpy reduces arrays and scalars to: what a restricted
    unpickler may resolve to read plain numpy data. Found through numpy's own reductions so that neither the
    numpy 1 (``numpy.core``) nor the numpy 2 (``numpy._core``) module path has to be imported."""
    reconstruct = np.zeros(0).__reduce__()[0]
    scalar = np.float64(0).__reduce__()[0]
    frombuffer = np.zeros(1).__reduce_ex__(5)[0]
    table: dict[tuple[str, str], object] = {("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): np.dtype}
    for core in ("numpy.core", "numpy._core"):
        table[f"{core}.multiarray", "_reconstruct"] = reconstruct
        table[f"{core}.multiarray", "scalar"] = scalar
        table[f"{core}.numeric", "_frombuffer"] = frombuffer
    return table


def _scipy_globals() -> dict[tuple[str, str], object]:
    # scipy < 1.8 pickles as scipy.sparse.csc.csc_matrix, later versions as scipy.sparse._csc.csc_matrix.
    table: dict[tuple[str, str], object] = {}
    for fmt, standin in (("csc", _CscMatrix), ("csr", _CsrMatrix)):
        for module in (f"scipy.sparse.{fmt}", f"scipy.sparse._{fmt}"):
            table[module, f"{fmt}_matrix"] = standin
    return table


def _reconstructor(cls: Any, base: Any, state: Any) -> _PickledState:
    """``copyreg._reconstructor`` as protocols 0 and 1 use it for a plain object: one of the stand-ins, built
    without its constructor; anything else (``numpy.ndarray`` with a shape, say) is refused."""
    if not (isinstance(cls, type) and issubclass(cls, _PickledState)) or base is not object or state is not None:
        raise LimitError(f"copyreg._reconstructor of {getattr(cls, '__name__', cls)!r}: not part of a MANO pickle")
    return object.__new__(cls)


_ALLOWED: dict[tuple[str, str], object] = {
    **bounded_numpy_globals(),
    **_scipy_globals(),
    ("chumpy.ch", "Ch"): _ChumpyCh,
    ("chumpy.reordering", "Select"): _ChumpySelect,
    # Protocols 0 and 1 rebuild new-style objects through copy_reg._reconstructor(cls, object, state).
    ("copy_reg", "_reconstructor"): _reconstructor,
    ("copyreg", "_reconstructor"): _reconstructor,
    ("__builtin__", "object"): object,
    ("builtins", "object"): object,
    # chumpy's state carries its ``_dirty_vars`` set.
    ("__builtin__", "set"): bounded_set,
    ("builtins", "set"): bounded_set,
    # Python 3 writes bytes at protocol 2 as _codecs.encode(text, 'latin1') (a re-saved file).
    ("_codecs", "encode"): _latin1_encode,
}
"""Every global a MANO pickle may name, as ``(module, name)`` written in the file, and what it resolves to."""


def _refuse(path: str) -> Any:
    def refuse(module: str, name: str) -> None:
        raise ManoPickleError(f"{path}: refusing to load global {module}.{name}: not part of a MANO model pickle")

    return refuse


def _sparse_to_dense(state: dict[str, Any], by_columns: bool) -> np.ndarray:
    """Dense (rows, cols) float array of a pickled CSC (``by_columns``) or CSR matrix; duplicates are summed.

    The declared shape is checked against ``MAX_ELEMENTS`` and the index arrays against it before the dense array is
    allocated: a 100-byte matrix can declare terabytes.
    """
    shape = tuple(int(n) for n in state.get("_shape", state.get("shape")))
    if len(shape) != 2 or min(shape) < 0:
        raise LimitError(f"a sparse matrix of shape {shape}: not two sizes")
    check_elements(shape[0] * shape[1], f"a {shape[0]} x {shape[1]} sparse matrix")
    data = bounded_array(state["data"], _evaluate).ravel()
    indices = bounded_array(state["indices"], _evaluate).astype(np.intp).ravel()
    indptr = bounded_array(state["indptr"], _evaluate).astype(np.intp).ravel()
    majors, minors = (shape[1], shape[0]) if by_columns else shape
    if len(indptr) != majors + 1 or indptr[0] != 0 or np.any(np.diff(indptr) < 0) or indptr[-1] != len(data):
        raise LimitError(f"a {shape[0]} x {shape[1]} sparse matrix whose index pointers do not fit its data")
    if len(indices) != len(data) or (len(indices) and not 0 <= indices.min() <= indices.max() < minors):
        raise LimitError(f"a {shape[0]} x {shape[1]} sparse matrix whose indices lie outside it")
    major = np.repeat(np.arange(majors), np.diff(indptr))
    dense = np.zeros(shape, dtype=data.dtype)
    np.add.at(dense, (indices, major) if by_columns else (major, indices), data)
    return dense


def _evaluate(value: Any) -> Any:
    """A stand-in as the array numpy, scipy or chumpy would compute for it; any other value unchanged."""
    if isinstance(value, PickledArray):
        if value.array is None:
            raise LimitError("an array whose state is missing")
        return value.array
    if isinstance(value, _ChumpyCh):
        return bounded_array(value.state["x"], _evaluate)
    if isinstance(value, _ChumpySelect):
        state = value.state
        selected = bounded_array(state["a"], _evaluate).ravel()[bounded_array(state["idxs"], _evaluate)]
        return selected.reshape(state["preferred_shape"]) if "preferred_shape" in state else selected
    if isinstance(value, (_CscMatrix, _CsrMatrix)):
        return _sparse_to_dense(value.state, by_columns=isinstance(value, _CscMatrix))
    return value


def _as_array(value: Any) -> np.ndarray | None:
    """``value`` as a numeric or text array, or None where it is neither (e.g. a nested dict)."""
    value = _evaluate(value)
    if isinstance(value, bytes):
        value = value.decode("latin1")
    if not isinstance(value, (np.ndarray, np.generic, str, int, float, bool, tuple, list)):
        return None
    array = bounded_array(value)
    return array if array.dtype.kind in "biufcU" else None


def _shape_matches(shape: tuple[int, ...], expected: tuple[int | None, ...]) -> bool:
    return len(shape) == len(expected) and all(e is None or n == e for n, e in zip(shape, expected, strict=True))


def _unpickle(path: str) -> Any:
    try:
        return BoundedUnpickler(read_bounded(path), _ALLOWED, _refuse(path)).load()
    except FileNotFoundError:
        raise ManoPickleError(f"{path}: no such file") from None
    except ManoPickleError:
        raise
    except LimitError as exc:
        raise ManoPickleError(f"{path}: not a MANO model pickle: {exc}") from None
    except OSError as exc:
        raise ManoPickleError(f"{path}: cannot be read: {exc.strerror or exc}") from exc
    # Garbage fed to the unpickler fails in many ways; all of them mean "not a MANO pickle".
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, LookupError, AttributeError, OverflowError) as exc:
        raise ManoPickleError(f"{path}: not a readable MANO pickle: {type(exc).__name__}: {exc}") from exc


_CONVERTERS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "J_regressor": lambda a: a.astype(np.float64),
    "f": lambda a: a.astype(np.int64),
    "kintree_table": lambda a: a.astype(np.int64),
}


def load_mano_pickle(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read an official MANO model pickle safely; no chumpy, no scipy.

    Returns at least (V = 778 vertices, J = 16 joints, float unless said):
        ``v_template`` (V, 3), ``shapedirs`` (V, 3, K) with K >= 10 (the released files hold K = 10),
        ``posedirs`` (V, 3, 135), ``J_regressor`` (J, V) dense float64, ``weights`` (V, J),
        ``kintree_table`` (2, J) int64 (row 0 the parents, the root's being 4294967295, row 1 the ids),
        ``f`` (1538, 3) int64 vertex ids, ``hands_components`` (45, 45), ``hands_mean`` (45,).
    Every other key whose value is a numeric or text value is passed through as an array
    (e.g. ``J`` (J, 3), ``hands_coeffs``, ``bs_style`` as a 0-d str array); other values are dropped.

    Raises:
        ManoPickleError: the file is missing or unreadable, is not a pickle, names a global outside
            the MANO format (nothing it names is imported or run), or lacks a required key or shape.
    """
    path = os.fspath(path)
    data = _unpickle(path)
    if not isinstance(data, dict):
        raise ManoPickleError(f"{path}: holds a {type(data).__name__}, not the dict of a MANO model")

    arrays: dict[str, np.ndarray] = {}
    for raw_key, value in data.items():
        key = raw_key.decode("latin1") if isinstance(raw_key, bytes) else str(raw_key)
        try:
            array = _as_array(value)
        except LimitError as exc:
            raise ManoPickleError(f"{path}: {key!r}: {exc}") from None
        except (LookupError, TypeError, ValueError, AttributeError, RecursionError) as exc:
            raise ManoPickleError(f"{path}: {key!r} cannot be evaluated: {type(exc).__name__}: {exc}") from exc
        if array is None:
            log.debug("%s: dropping %r, a %s", path, key, type(value).__name__)
            continue
        arrays[key] = _CONVERTERS.get(key, np.asarray)(array)

    missing = [key for key in _EXPECTED_SHAPES if key not in arrays]
    if missing:
        raise ManoPickleError(f"{path}: not a MANO model pickle: missing {', '.join(missing)}")
    for key, expected in _EXPECTED_SHAPES.items():
        shape = arrays[key].shape
        if not _shape_matches(shape, expected):
            wanted = tuple("K" if e is None else e for e in expected)
            raise ManoPickleError(f"{path}: {key!r} has shape {shape}, expected {wanted}")
    directions = arrays["shapedirs"].shape[2]
    if directions < MANO_MIN_SHAPE_DIRS:
        raise ManoPickleError(f"{path}: 'shapedirs' has {directions} directions, fewer than {MANO_MIN_SHAPE_DIRS}")
    for key in _EXPECTED_SHAPES:
        if arrays[key].dtype.kind not in "biuf" or not np.all(np.isfinite(arrays[key])):
            raise ManoPickleError(f"{path}: {key!r} holds values that are not finite numbers")
    return arrays
