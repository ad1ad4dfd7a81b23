"""Compiled DroneCAN codecs for the thruster traffic: ``uavcan.equipment.esc.RawCommand``
and ``esc.Status``, each encoded into the frames of a broadcast transfer and decoded.

The layouts come from the ``dronecan`` package's own DSDL types at import: the fields,
their bit lengths, kinds and cast modes, the array's maximum size and element, the default
data type id and the data type's CRC seed (``base_crc``). The bit order is DSDL's (UAVCAN
v0) as ``dronecan`` writes it: a value of n bits goes out as its least significant byte
first, each byte most significant bit first, the last one holding the n mod 8 top bits; a
dynamic array of elements of 8 bits or more at the end of a message has no length prefix
(the tail array optimisation). A transfer longer than 7 bytes is prefixed with its
CRC-16-CCITT seeded with ``base_crc`` and split into frames of 7 bytes and a tail byte
(start, end, toggle, transfer id).

A value goes on the wire as ``dronecan``'s value setter puts it there: cast by its own
``transport.cast`` (saturated or truncated, by the field's cast mode) and, for a float16,
converted by libuavcan's algorithm (its rounding, not IEEE's), compiled here
(:func:`f16_bits`) and held bit for bit to ``dronecan``'s ``transport.f16_from_f32`` by the tests.

What ``dronecan`` refuses, these refuse: a payload too short for a field, or for the next
element of a tail array, is a :class:`ValueError`, as it is there. The tests and the fuzz
job hold every result equal to ``dronecan``'s, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import struct

import dronecan
import numpy as np
from dronecan import dsdl, transport
from numba import njit

RAW_COMMAND = "uavcan.equipment.esc.RawCommand"
ESC_STATUS = "uavcan.equipment.esc.Status"
#: payload bytes in one classic CAN frame (the eighth is the tail byte)
FRAME_PAYLOAD = 7

_P = dsdl.PrimitiveType


# ------------------------------------------------------------------------------------------
# compiled bit work


@njit(cache=True)
def _write_bits(buf, pos, value, bitlen):
    """``value`` (unsigned, < 2**bitlen) into ``buf`` at bit ``pos``, in DSDL's order; the next pos."""
    k = 0
    while k < bitlen:
        nb = min(8, bitlen - k)
        chunk = (value >> k) & ((1 << nb) - 1)
        for b in range(nb - 1, -1, -1):
            if (chunk >> b) & 1:
                buf[pos >> 3] |= 0x80 >> (pos & 7)
            pos += 1
        k += 8
    return pos


@njit(cache=True)
def _read_bits(buf, pos, bitlen):
    """(the unsigned value of ``bitlen`` bits at bit ``pos`` of ``buf``, the next pos)."""
    value = 0
    k = 0
    while k < bitlen:
        nb = min(8, bitlen - k)
        chunk = 0
        for _ in range(nb):
            chunk = (chunk << 1) | ((buf[pos >> 3] >> (7 - (pos & 7))) & 1)
            pos += 1
        value |= chunk << k
        k += 8
    return value, pos


@njit(cache=True)
def transfer_crc(buf, start, stop, seed):
    """CRC-16-CCITT (poly 0x1021, not reflected) of ``buf[start:stop]``, seeded with ``seed``."""
    crc = seed
    for i in range(start, stop):
        crc ^= np.int64(buf[i]) << 8
        for _ in range(8):
            if crc & 0x8000:
                crc = ((crc << 1) ^ 0x1021) & 0xFFFF
            else:
                crc = (crc << 1) & 0xFFFF
    return crc


@njit(cache=True)
def _encode_tail_array(values, bitlen, seed, transfer_id, frames):
    """The frames (rows of ``frames``, (k, 8) uint8, zeroed) of a transfer whose payload is
    ``values`` (unsigned, int64) as a tail array of ``bitlen``-bit elements: (frame count,
    the last frame's length)."""
    nbytes = (values.shape[0] * bitlen + 7) // 8
    data = np.zeros(nbytes + 2, dtype=np.uint8)  # two bytes up front for the transfer CRC
    pos = 16
    for i in range(values.shape[0]):
        pos = _write_bits(data, pos, values[i], bitlen)
    return _split_transfer(data, nbytes, seed, transfer_id, frames)


@njit(cache=True)
def _encode_fields(values, bitlens, seed, transfer_id, frames):
    """:func:`_encode_tail_array` for a payload of consecutive fields: ``values[i]``
    (unsigned, int64) in ``bitlens[i]`` bits."""
    nbytes = (bitlens.sum() + 7) // 8
    data = np.zeros(nbytes + 2, dtype=np.uint8)
    pos = 16
    for i in range(values.shape[0]):
        pos = _write_bits(data, pos, values[i], bitlens[i])
    return _split_transfer(data, nbytes, seed, transfer_id, frames)


@njit(cache=True)
def _split_transfer(data, nbytes, seed, transfer_id, frames):
    """The frames of a transfer whose ``nbytes`` of payload start at ``data[2]`` (two bytes
    kept free for the transfer CRC): (frame count, the last frame's length)."""
    start = 2
    if nbytes > FRAME_PAYLOAD:
        crc = transfer_crc(data, 2, nbytes + 2, seed)
        data[0] = crc & 0xFF
        data[1] = crc >> 8
        start = 0
    total = nbytes + 2 - start
    count = 0
    toggle = 0
    offset = 0
    last = 0
    while True:
        n = min(FRAME_PAYLOAD, total - offset)
        for j in range(n):
            frames[count, j] = data[start + offset + j]
        tail = transfer_id & 0x1F
        if count == 0:
            tail |= 0x80
        if total - offset <= FRAME_PAYLOAD:
            tail |= 0x40
        tail |= toggle
        frames[count, n] = tail
        last = n + 1
        count += 1
        toggle ^= 0x20
        offset += n
        if offset >= total:
            break
    return count, last


@njit(cache=True)
def _decode_tail_array(buf, bitlen, out):
    """Elements of a tail array of ``bitlen``-bit elements filling ``buf`` (unsigned, into
    ``out``): their count, or -1 when 8 or more bits are left that make no whole element."""
    total = buf.shape[0] * 8
    pos = 0
    count = 0
    while total - pos >= 8:
        if total - pos < bitlen:
            return -1
        out[count], pos = _read_bits(buf, pos, bitlen)
        count += 1
    return count


@njit(cache=True)
def _decode_fields(buf, bitlens, out):
    """Consecutive fields of ``bitlens`` from the start of ``buf`` (unsigned, into ``out``):
    whether ``buf`` held them all."""
    total = buf.shape[0] * 8
    pos = 0
    for i in range(bitlens.shape[0]):
        if total - pos < bitlens[i]:
            return False
        out[i], pos = _read_bits(buf, pos, bitlens[i])
    return True


# ------------------------------------------------------------------------------------------
# values: DSDL primitives as dronecan reads and writes them

#: float32 bit patterns of libuavcan's float16 conversion: float32's infinity, and float16's
#: infinity as it stands after the rescaling by 2**-112 (float32 bits 15 << 23)
_F32_INF_BITS = 255 << 23
_F16_INF_BITS = 31 << 23
_F16_RESCALE = 2.0**-112


@njit(cache=True)
def f16_bits(value):
    """A float (within ±65504, ±inf or NaN, as ``transport.cast`` leaves it) → its float16
    wire bits, as ``dronecan``'s ``transport.f16_from_f32`` (libuavcan's) computes them:
    to the nearest float16, a tie away from zero (IEEE's goes to even), 65520 and up to
    infinity, any NaN to 0x7FFF (the sign kept)."""
    # dronecan first stores the value as a float32 (struct "=f": round to nearest, as np.float32)
    u = np.int64(np.float32(value).view(np.uint32))
    sign = u & 0x80000000
    u ^= sign
    if u >= _F32_INF_BITS:  # all exponent bits set: inf, or NaN (any payload)
        out = 0x7FFF if u > _F32_INF_BITS else 0x7C00
    else:
        u &= ~0xFFF
        # dronecan multiplies in double (exact: a power of two) and stores a float32 again: one
        # rounding, a float32 product's (libuavcan's); float16's subnormals land on float32's
        f = np.float32(np.float64(np.uint32(u).view(np.float32)) * _F16_RESCALE)
        u = np.int64(f.view(np.uint32)) + 0x1000  # dronecan's u -= ~0xFFF
        if u > _F16_INF_BITS:
            u = _F16_INF_BITS  # overflowed: infinity
        out = (u >> 13) & 0xFFFF
    return out | (sign >> 16)


_HALVES = np.arange(1 << 16, dtype=np.uint16)
#: every float16 bit pattern as dronecan reads it: IEEE half → float, NaNs quiet (their
#: payload kept), as its float32 arithmetic leaves them
HALF_TO_FLOAT = _HALVES.view(np.float16).astype(np.float64)
_nan_bits = HALF_TO_FLOAT.view(np.uint64)
_nan_bits[np.isnan(HALF_TO_FLOAT)] |= np.uint64(1 << 51)
del _nan_bits, _HALVES


def _primitive_value(ptype, raw: int):
    if ptype.kind == _P.KIND_BOOLEAN:
        return bool(raw)
    if ptype.kind == _P.KIND_UNSIGNED_INT:
        return raw
    if ptype.kind == _P.KIND_SIGNED_INT:
        return raw - (1 << ptype.bitlen) if raw >= 1 << (ptype.bitlen - 1) else raw
    if ptype.bitlen == 16:
        return float(HALF_TO_FLOAT[raw])
    dtype = np.uint32 if ptype.bitlen == 32 else np.uint64
    return float(np.array([raw], dtype=dtype).view(np.float32 if ptype.bitlen == 32 else np.float64)[0])


@dataclass(frozen=True)
class TailArrayLayout:
    """A message that is one dynamic array of integers (RawCommand), from its DSDL type."""

    name: str
    field: str
    dtid: int
    seed: int  # the data type's CRC seed (dronecan's base_crc)
    bitlen: int
    low: int
    high: int
    signed: bool
    saturated: bool
    max_size: int

    @classmethod
    def of(cls, name: str) -> "TailArrayLayout":
        t = dronecan.TYPENAMES[name]
        if len(t.fields) != 1 or not isinstance(t.fields[0].type, dsdl.ArrayType):
            raise TypeError(f"{name}: not a message of one array")
        array = t.fields[0].type
        element = array.value_type
        if array.mode != array.MODE_DYNAMIC or not isinstance(element, _P) or element.kind not in (_P.KIND_SIGNED_INT, _P.KIND_UNSIGNED_INT):
            raise TypeError(f"{name}: not a dynamic array of integers")
        if element.bitlen < 8:
            raise TypeError(f"{name}: elements under 8 bits carry a length prefix; not handled here")
        low, high = element.value_range
        return cls(name, t.fields[0].name, int(t.default_dtid), int(t.base_crc), int(element.bitlen), int(low), int(high),
                   element.kind == _P.KIND_SIGNED_INT, element.cast_mode == _P.CAST_MODE_SATURATED, int(array.max_size))


@dataclass(frozen=True)
class FlatLayout:
    """A message of primitive fields only (esc.Status), from its DSDL type."""

    name: str
    dtid: int
    seed: int
    fields: tuple[str, ...]
    types: tuple
    bitlens: np.ndarray

    @classmethod
    def of(cls, name: str) -> "FlatLayout":
        t = dronecan.TYPENAMES[name]
        if not all(isinstance(f.type, _P) for f in t.fields):
            raise TypeError(f"{name}: not a message of primitive fields")
        return cls(name, int(t.default_dtid), int(t.base_crc), tuple(f.name for f in t.fields), tuple(f.type for f in t.fields),
                   np.array([f.type.bitlen for f in t.fields], dtype=np.int64))


RAW_COMMAND_LAYOUT = TailArrayLayout.of(RAW_COMMAND)
ESC_STATUS_LAYOUT = FlatLayout.of(ESC_STATUS)


# ------------------------------------------------------------------------------------------
# the codecs


def raw_command_wire(values, layout: TailArrayLayout = RAW_COMMAND_LAYOUT) -> np.ndarray:
    """Integer commands → their wire bits (int64, unsigned), held to the element's range
    as DSDL's saturated cast does (a truncated one keeps the low bits)."""
    out = []
    for v in values:
        v = int(v)
        if layout.saturated:
            v = layout.low if v < layout.low else layout.high if v > layout.high else v
        out.append(v & ((1 << layout.bitlen) - 1))
    return np.array(out, dtype=np.int64)


def raw_command_frames(values, *, node_id: int, transfer_id: int, priority: int, layout: TailArrayLayout = RAW_COMMAND_LAYOUT) -> list:
    """The ``(can_id, data)`` frames of one broadcast RawCommand transfer from ``node_id``
    (1..127) carrying ``values`` (0..max_size integers), as ``dronecan`` makes them."""
    n = len(values)
    if n > layout.max_size:
        raise ValueError(f"{layout.name} carries at most {layout.max_size} values, got {n}")
    if not 1 <= node_id <= 127:
        raise ValueError(f"a DroneCAN node id is 1..127, got {node_id}")
    wire = raw_command_wire(values, layout)
    nbytes = (n * layout.bitlen + 7) // 8
    rows = np.zeros(((nbytes + 2) // FRAME_PAYLOAD + 1, 8), dtype=np.uint8)
    count, last = _encode_tail_array(wire, layout.bitlen, layout.seed, transfer_id, rows)
    return _broadcast_frames(rows, count, last, priority, layout.dtid, node_id)


def decode_raw_command(payload: bytes, layout: TailArrayLayout = RAW_COMMAND_LAYOUT) -> list[int]:
    """The commands in a RawCommand transfer's payload (CRC already taken off), as
    ``dronecan`` reads them (as many as the payload holds); ValueError where it raises."""
    buf = np.frombuffer(bytes(payload), dtype=np.uint8)
    out = np.zeros(buf.shape[0] * 8 // layout.bitlen + 1, dtype=np.int64)
    count = _decode_tail_array(buf, layout.bitlen, out)
    if count < 0:
        raise ValueError(f"{layout.name}: {len(payload)} bytes end in part of an element")
    if not layout.signed:
        return out[:count].tolist()
    half = 1 << (layout.bitlen - 1)
    return [v - (1 << layout.bitlen) if v >= half else v for v in out[:count].tolist()]


def _wire_value(ptype, value) -> int:
    """One primitive as ``dronecan`` writes it: its unsigned wire bits."""
    if ptype.kind == _P.KIND_BOOLEAN:
        return 1 if value else 0
    value = transport.cast(value, ptype)
    bitlen = ptype.bitlen
    if ptype.kind in (_P.KIND_UNSIGNED_INT, _P.KIND_SIGNED_INT):
        if not isinstance(value, int):  # dronecan formats the bits of an int; a float it refuses
            raise ValueError(f"an integer field takes an int, got {value!r}")
        return value + (1 << bitlen) if value < 0 else value
    if bitlen == 16:
        return f16_bits(float(value))  # float(): as dronecan's float32 union takes it (an int too)
    if bitlen == 32:
        return struct.unpack("<L", struct.pack("<f", value))[0]
    return struct.unpack("<Q", struct.pack("<d", value))[0]


def flat_frames(values, *, node_id: int, transfer_id: int, priority: int, layout: FlatLayout) -> list:
    """The ``(can_id, data)`` frames of one broadcast transfer of a message of primitives
    from ``node_id`` (1..127), its fields' ``values`` in the layout's order, as ``dronecan``
    makes them; what its value setter refuses (a value of the wrong kind), this refuses."""
    if len(values) != len(layout.fields):
        raise ValueError(f"{layout.name} has {len(layout.fields)} fields, got {len(values)} values")
    if not 1 <= node_id <= 127:
        raise ValueError(f"a DroneCAN node id is 1..127, got {node_id}")
    wire = np.array([_wire_value(ptype, v) for ptype, v in zip(layout.types, values)], dtype=np.int64)
    nbytes = (int(layout.bitlens.sum()) + 7) // 8
    rows = np.zeros(((nbytes + 2) // FRAME_PAYLOAD + 1, 8), dtype=np.uint8)
    count, last = _encode_fields(wire, layout.bitlens, layout.seed, transfer_id, rows)
    return _broadcast_frames(rows, count, last, priority, layout.dtid, node_id)


def _broadcast_frames(rows: np.ndarray, count: int, last: int, priority: int, dtid: int, node_id: int) -> list:
    """``(can_id, data)`` of the first ``count`` rows (the last one ``last`` bytes long) of a
    message broadcast by ``node_id``."""
    can_id = ((priority & 0x1F) << 24) | (dtid << 8) | node_id
    out = [(can_id, rows[i].tobytes()) for i in range(count - 1)]
    out.append((can_id, rows[count - 1, :last].tobytes()))
    return out


def decode_flat(payload: bytes, layout: FlatLayout = ESC_STATUS_LAYOUT) -> dict:
    """The fields of a message of primitives (esc.Status) in a transfer's payload, by name,
    as ``dronecan`` reads them; ValueError when the payload is too short."""
    buf = np.frombuffer(bytes(payload), dtype=np.uint8)
    raw = np.zeros(len(layout.fields), dtype=np.int64)
    if not _decode_fields(buf, layout.bitlens, raw):
        raise ValueError(f"{layout.name}: {len(payload)} bytes are too short for its fields")
    return {name: _primitive_value(ptype, int(v)) for name, ptype, v in zip(layout.fields, layout.types, raw.tolist())}


def decode_esc_status(payload: bytes) -> dict:
    """esc.Status's fields by name (error_count, voltage, current, temperature, rpm,
    power_rating_pct, esc_index; SI as DSDL defines them)."""
    return decode_flat(payload, ESC_STATUS_LAYOUT)


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels."""
    frames = raw_command_frames([1, -1, 8191, -8191, 0, 2, 3, 4], node_id=1, transfer_id=0, priority=8)
    decode_raw_command(b"".join(data[:-1] for _id, data in frames)[2:])
    decode_esc_status(bytes(14))
    flat_frames([0] * len(ESC_STATUS_LAYOUT.fields), node_id=1, transfer_id=0, priority=16, layout=ESC_STATUS_LAYOUT)
    # called from Python by the receiving node, on a read-only view of the payload (its own
    # compiled specialisation: a first call would compile it mid-flight)
    transfer_crc(np.frombuffer(bytes(3), dtype=np.uint8), 0, 3, ESC_STATUS_LAYOUT.seed)


__all__ = [
    "ESC_STATUS", "ESC_STATUS_LAYOUT", "FlatLayout", "HALF_TO_FLOAT", "RAW_COMMAND", "RAW_COMMAND_LAYOUT", "TailArrayLayout",
    "decode_esc_status", "decode_flat", "decode_raw_command", "f16_bits", "flat_frames", "raw_command_frames", "raw_command_wire", "transfer_crc", "warm_up",
]  # fmt: skip
