"""Unpickling an untrusted file within bounds: allow-listed globals only, and a memory cost in proportion to the file.

Restricting the globals a pickle may name (``find_class``) stops code from running, but a small file can still ask
for memory or time without limit: numpy's ``_reconstruct`` or ``ndarray.__new__`` allocate whatever shape they are
given, a memo index of 2³¹ makes the C unpickler allocate a table of that size, a length field can run past the end,
a run of ``(`` or ``]`` opcodes makes one object per byte, and a tuple holding another twice, nested a hundred deep,
takes for ever to hash as a dict key. ``BoundedUnpickler`` closes those doors:

- it is the pure-Python unpickler (a dict memo) over the file's bytes in memory, read whole under a size limit, so
  that a length past the end is an error rather than an allocation;
- it runs at most ``MAX_OPCODES`` opcodes;
- dict keys and set members must be atomic values (text, numbers, ``None``) before they are hashed;
- numpy arrays resolve to stand-ins (``bounded_numpy_globals``) that check the dtype (numbers, bool, text) and that
  shape × item size is the data the file holds, before copying it into an array.

``bounded_array`` turns what a file gives (arrays, numbers, nested lists that may share references) into an array,
counting its elements first.
"""

from __future__ import annotations

import io
import math
import os
import pickle
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

MAX_FILE_BYTES = 32 << 20
"""Largest pickle read (an official MANO model is about 4 MB)."""

MAX_OPCODES = 1_000_000
"""Most opcodes run (the released MANO models run a few thousand; one opcode makes at most one small object)."""

MAX_ELEMENTS = 8_000_000
"""Most elements of one array built from a file (64 MB as float64)."""

ARRAY_KINDS = "biufcUS"
"""dtype kinds an array may have: bool, integers, floats, complex, text (no objects, no raw records)."""

_ATOMIC = (str, bytes, int, float, complex, bool, type(None))


class LimitError(pickle.UnpicklingError):
    """A file asks for more than the limits above, or for something a bounded reading refuses; says what."""


class PickledArray:
    """Stand-in for ``numpy.ndarray`` while unpickling: its ``__setstate__`` checks the array numpy would build.

    ``array`` holds the result once the state is set; ``bounded_array`` and ``evaluate`` callers read it there.
    """

    array: np.ndarray | None = None

    def __setstate__(self, state: Any) -> None:
        """numpy's array state: ``(version, shape, dtype, is_fortran, rawdata)`` (``version`` absent in old files)."""
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise LimitError("an array's pickled state is not numpy's")
        shape, dtype, fortran, raw = state[-4:]
        self.array = _array_from_bytes(raw, dtype, shape, "F" if fortran else "C")


def _array_from_bytes(raw: Any, dtype: Any, shape: Any, order: str) -> np.ndarray:
    """A copy of the ``shape`` array of ``dtype`` that the bytes ``raw`` hold, its size checked first."""
    if isinstance(raw, str):  # a Python-2 str, decoded as latin1 by the unpickler
        raw = raw.encode("latin1")
    if not isinstance(dtype, np.dtype) or dtype.kind not in ARRAY_KINDS or dtype.names is not None:
        raise LimitError(f"an array of {dtype!r}: not numbers or text")
    if not isinstance(raw, (bytes, bytearray, memoryview, pickle.PickleBuffer)):
        raise LimitError(f"an array whose data is a {type(raw).__name__}, not bytes")
    if not isinstance(shape, tuple) or len(shape) > 32 or not all(isinstance(n, int) and n >= 0 for n in shape):
        raise LimitError(f"an array of shape {shape!r}: not a shape")
    count = math.prod(shape)
    check_elements(count, f"an array of shape {shape}")
    size = memoryview(raw).nbytes
    if count * dtype.itemsize != size:
        needed = count * dtype.itemsize
        raise LimitError(f"an array of shape {shape} and {dtype} needs {needed} bytes; the file holds {size}")
    return np.frombuffer(raw, dtype=dtype).reshape(shape, order=order).copy()


def check_elements(count: int, what: str) -> None:
    """Raise ``LimitError`` when ``what`` would hold more than ``MAX_ELEMENTS`` elements."""
    if count > MAX_ELEMENTS:
        raise LimitError(f"{what} declares {count:,} elements, over the limit of {MAX_ELEMENTS:,}")


def _reconstruct(subtype: Any, shape: Any = (0,), dtype_code: Any = b"b") -> PickledArray:
    """``numpy.core.multiarray._reconstruct``: an empty stand-in (the shape comes with ``__setstate__``)."""
    if subtype is not PickledArray:
        raise LimitError(f"_reconstruct of {subtype!r}: not a numpy array")
    return PickledArray()


def _dtype(code: Any, align: Any = False, copy: Any = True) -> np.dtype:
    """``numpy.dtype`` from a type code such as ``'<f8'`` or ``'U3'``; any other argument is refused."""
    if not isinstance(code, str) or len(code) > 16:
        raise LimitError(f"numpy.dtype of {type(code).__name__} {code!r:.40}: not a type code")
    dtype = np.dtype(code)
    if dtype.kind not in ARRAY_KINDS:
        raise LimitError(f"numpy.dtype {code!r}: not numbers or text")
    return dtype


def _scalar(dtype: Any, data: Any = b"") -> np.generic:
    """``numpy.core.multiarray.scalar``: one number or text of ``dtype`` from its bytes."""
    return _array_from_bytes(data, dtype, (), "C")[()]


def _frombuffer(buffer: Any, dtype: Any, shape: Any, order: Any) -> np.ndarray:
    """``numpy.core.numeric._frombuffer``, as protocol 5 pickles an array."""
    return _array_from_bytes(buffer, dtype, tuple(shape), "F" if order == "F" else "C")


def _empty_bytes(*args: Any) -> bytes:
    """``bytes()``, as Python 3 pickles an empty array's data at protocol 2; ``bytes(n)`` (n zero bytes) refused."""
    if args:
        raise LimitError("bytes with arguments: not part of an array's pickle")
    return b""


def bounded_numpy_globals() -> dict[tuple[str, str], object]:
    """(module, name) → stand-in for what numpy's pickles name, under numpy 1's and numpy 2's module paths."""
    table: dict[tuple[str, str], object] = {
        ("numpy", "ndarray"): PickledArray,
        ("numpy", "dtype"): _dtype,
        ("__builtin__", "bytes"): _empty_bytes,
        ("builtins", "bytes"): _empty_bytes,
    }
    for core in ("numpy.core", "numpy._core"):
        table[f"{core}.multiarray", "_reconstruct"] = _reconstruct
        table[f"{core}.multiarray", "scalar"] = _scalar
        table[f"{core}.numeric", "_frombuffer"] = _frombuffer
    return table


def bounded_set(items: Any = ()) -> set:
    """``set(items)`` of atomic values only (the global a protocol-2 pickle names for a set)."""
    items = list(items)
    _check_atomic(items, "a set member")
    return set(items)


def _check_atomic(values: Any, what: str) -> None:
    for value in values:
        if not isinstance(value, _ATOMIC):
            raise LimitError(f"{what} is a {type(value).__name__}; only text and numbers are hashed")


def _counted(load: Callable[[BoundedUnpickler], None]) -> Callable[[BoundedUnpickler], None]:
    def run(self: BoundedUnpickler) -> None:
        self.opcodes += 1
        if self.opcodes > MAX_OPCODES:
            raise LimitError(f"the pickle runs over {MAX_OPCODES:,} opcodes")
        load(self)

    return run


class BoundedUnpickler(pickle._Unpickler):  # the pure-Python unpickler: its opcodes can be wrapped one by one
    """Unpickles from bytes, resolving ``(module, name)`` only through ``allowed`` (``refuse(module, name)`` raises
    for any other), within the module docstring's bounds."""

    dispatch: ClassVar[dict[int, Callable[[BoundedUnpickler], None]]] = {
        opcode: _counted(load) for opcode, load in pickle._Unpickler.dispatch.items()
    }

    def __init__(self, data: bytes, allowed: dict[tuple[str, str], object], refuse: Callable[[str, str], None]) -> None:
        super().__init__(io.BytesIO(data), encoding="latin1")
        self.allowed = allowed
        self.refuse = refuse
        self.opcodes = 0

    def find_class(self, module: str, name: str) -> object:
        if (module, name) not in self.allowed:
            self.refuse(module, name)
        return self.allowed[module, name]

    def load_setitem(self) -> None:
        _check_atomic([self.stack[-2]], "a dict key")
        pickle._Unpickler.load_setitem(self)

    def load_setitems(self) -> None:
        _check_atomic(self.stack[0::2], "a dict key")
        pickle._Unpickler.load_setitems(self)

    def load_dict(self) -> None:
        _check_atomic(self.stack[0::2], "a dict key")
        pickle._Unpickler.load_dict(self)

    def load_additems(self) -> None:
        _check_atomic(self.stack, "a set member")
        pickle._Unpickler.load_additems(self)

    def load_frozenset(self) -> None:
        _check_atomic(self.stack, "a set member")
        pickle._Unpickler.load_frozenset(self)


# The opcodes that hash what is on the stack (after a MARK, ``stack`` holds the items since it) check it first.
BoundedUnpickler.dispatch.update(
    {
        pickle.SETITEM[0]: _counted(BoundedUnpickler.load_setitem),
        pickle.SETITEMS[0]: _counted(BoundedUnpickler.load_setitems),
        pickle.DICT[0]: _counted(BoundedUnpickler.load_dict),
        pickle.ADDITEMS[0]: _counted(BoundedUnpickler.load_additems),
        pickle.FROZENSET[0]: _counted(BoundedUnpickler.load_frozenset),
    }
)


def read_bounded(path: str | os.PathLike[str]) -> bytes:
    """The bytes of the file at ``path``, refused (``LimitError``) over ``MAX_FILE_BYTES`` (no more is read).

    Raises:
        OSError: the file cannot be read (``FileNotFoundError`` when it is missing).
    """
    with open(path, "rb") as file:
        data = file.read(MAX_FILE_BYTES + 1)
    if len(data) > MAX_FILE_BYTES:
        raise LimitError(f"the file holds over {MAX_FILE_BYTES:,} bytes, the limit of a pickle read here")
    return data


def bounded_array(value: Any, evaluate: Callable[[Any], Any] = lambda value: value) -> np.ndarray:
    """``np.asarray(value)``, its elements counted first: nested lists and tuples may share references (a
    200-byte list can stand for 10³⁰ elements), and may hold themselves. ``evaluate`` turns stand-ins into values
    (``PickledArray`` is read here).

    Raises:
        LimitError: more than ``MAX_ELEMENTS`` elements, nesting deeper than 32, or a list that holds itself.
    """
    value = evaluate(value)
    if isinstance(value, PickledArray):
        value = value.array
    if isinstance(value, (list, tuple)):
        check_elements(_count(value, {}, set(), 0), "a nested list")
    return np.asarray(value)


def _count(value: Any, counted: dict[int, int], open_lists: set[int], depth: int) -> int:
    """Elements ``np.asarray`` would visit in ``value`` (each shared list counted once per reference)."""
    if not isinstance(value, (list, tuple)):
        return value.size if isinstance(value, np.ndarray) else 1
    key = id(value)
    if key in counted:
        return counted[key]
    if key in open_lists or depth >= 32:
        raise LimitError("a nested list holds itself or nests deeper than 32")
    open_lists.add(key)
    total = 0
    for item in value:
        total += _count(item, counted, open_lists, depth + 1)
        check_elements(total, "a nested list")
    open_lists.discard(key)
    counted[key] = max(total, 1)
    return counted[key]
