"""Fast MAVLink 2 codecs for the HIL messages on the lockstep hot path, built from pymavlink's
own generated classes.

Every layout here is read at import from the dialect's ``MAVLink_*_message`` classes: the
message id, the ``unpacker`` (wire format and size), ``crc_extra``, ``orders`` and
``lengths`` (wire order and array lengths), ``fieldnames`` and ``ordered_fieldnames``.
Nothing about a message is typed in by hand, so a new pymavlink with a changed definition
changes these codecs with it.

Decode (:func:`decode_prefix`, :func:`decode_packet`): one compiled pass over a datagram
finds the leading run of frames that are MAVLink 2, unsigned (incompat flags 0), of a
message in :data:`HOT_MESSAGES`, no longer than the message's wire size, whole, and whose
X.25 CRC (with the message's ``crc_extra``) is right. Each becomes the same message object
pymavlink's ``decode`` makes (same class, same attributes: fields, header, ``_msgbuf``,
``_payload``, ``_crc``), with the payload's trailing zeros restored as MAVLink 2 allows.
The first frame that is anything else ends the run, and the rest of the datagram is
pymavlink's, unchanged: signed frames, MAVLink 1, other messages, and every kind of
damage (bad CRC, bad length, truncation, garbage) are decided and counted by pymavlink.

Encode (:data:`FAST_CLASSES`): a subclass of each hot message class whose ``pack`` writes
what pymavlink's writes (trailing-zero truncation, header, CRC with ``crc_extra``) and sets
the same attributes; when the protocol object signs outgoing packets, or MAVLink 1 is
asked for, it is pymavlink's ``pack``. Signing is never done here.

The tests and the fuzz job hold both directions equal to pymavlink, field for field and
bit for bit, on valid frames with random fields and on their damaged variants.
"""

from __future__ import annotations

import operator
import re
import struct
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from drivers.mavlink.protocol import dialect

#: the messages the simulator sends per step and the one the pilot answers with
HOT_MESSAGES = (
    "HIL_SENSOR",
    "ATTITUDE",
    "VISION_POSITION_DELTA",
    "VISION_POSITION_ESTIMATE",
    "HIL_GPS",
    "HIL_STATE_QUATERNION",
    "HIL_ACTUATOR_CONTROLS",
)
MAGIC_V2 = dialect.PROTOCOL_MARKER_V2
HEADER_LEN = dialect.HEADER_LEN_V2  # magic, len, incompat, compat, seq, sys, comp, msgid (3)
CRC_LEN = 2
#: at most this many frames are decoded from one datagram here; the rest go to pymavlink
MAX_FRAMES = 64

#: the dialect is generated for MAVLink 2 (pymavlink's pack asks it on every call)
_WIRE_V2 = float(dialect.WIRE_PROTOCOL_VERSION) == 2.0
WIRE_V2 = _WIRE_V2  # (public: the answer's compiled pack asks it too)
_header_struct = struct.Struct("<BBBBBBBHB")
_crc_struct = struct.Struct("<H")


# ------------------------------------------------------------------------------------------
# compiled byte work


@njit(cache=True)
def x25_crc(buf, start, stop, extra):
    """CRC-16/MCRF4XX (MAVLink's X.25) of ``buf[start:stop]`` (uint8 array) followed by the
    byte ``extra`` (the message's CRC_EXTRA; negative: none)."""
    crc = 0xFFFF
    for i in range(start, stop):
        tmp = (buf[i] ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    if extra >= 0:
        tmp = (extra ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


@njit(cache=True)
def packet_crc(body, extra):
    """The CRC of a MAVLink 2 packet's ``body`` (bytes: header and payload, magic first)."""
    return x25_crc(body, 1, len(body), extra)


@njit(cache=True)
def scan_frames(buf, ids, extras, sizes, out):
    """The leading run of fast-decodable frames in ``buf`` (uint8): (count, bytes used).

    ``ids``, ``extras``, ``sizes`` (k,) are the hot messages' ids, CRC extras and wire
    sizes; row i of ``out`` (MAX_FRAMES, 3) gets frame i's start, its message's index in
    them and its payload length. The run ends at the first frame that is not MAVLink 2
    (0xFD), is flagged (signed or unknown incompat bits), is of another message, is longer
    than its message's wire size, is cut short, or fails its CRC."""
    n = len(buf)
    pos = 0
    count = 0
    while count < out.shape[0]:
        if n - pos < 10 + 2:
            break
        if buf[pos] != 0xFD or buf[pos + 2] != 0:
            break
        plen = np.int64(buf[pos + 1])
        end = pos + 10 + plen + 2
        if end > n:
            break
        msg_id = np.int64(buf[pos + 7]) | (np.int64(buf[pos + 8]) << 8) | (np.int64(buf[pos + 9]) << 16)
        kind = -1
        for j in range(ids.shape[0]):
            if ids[j] == msg_id:
                kind = j
                break
        if kind < 0 or plen > sizes[kind]:
            break
        crc = x25_crc(buf, pos + 1, pos + 10 + plen, extras[kind])
        if crc != (np.int64(buf[end - 2]) | (np.int64(buf[end - 1]) << 8)):
            break
        out[count, 0] = pos
        out[count, 1] = kind
        out[count, 2] = plen
        count += 1
        pos = end
    return count, pos


# ------------------------------------------------------------------------------------------
# layouts, from the generated classes


def _wire_codes(msg_class) -> dict[str, tuple[str, int]]:
    """Wire field name → (struct code, count), from the class's ``unpacker`` format."""
    tokens = re.findall(r"(\d*)([a-zA-Z?])", msg_class.unpacker.format.lstrip("<>=!@"))
    if len(tokens) != len(msg_class.ordered_fieldnames):
        raise TypeError(f"{msg_class.__name__}: {len(tokens)} wire fields in its format, {len(msg_class.ordered_fieldnames)} names")
    return {name: (code, int(n) if n else 1) for name, (n, code) in zip(msg_class.ordered_fieldnames, tokens)}


def _getter(names) -> Callable:
    """obj → a tuple of its attributes ``names`` (one name too)."""
    get = operator.attrgetter(*names)
    return get if len(names) > 1 else lambda obj: (get(obj),)


def _default_value(code: str, count: int):
    if code == "s":
        return b""
    zero = 0.0 if code in "fd" else 0
    return [zero] * count if count > 1 else zero


@dataclass(frozen=True)
class Layout:
    """One message's wire layout as pymavlink generated it.

    ``fields`` gives, per name in ``fieldnames`` order, (first index in the unpacked tuple,
    count): count 1 is a scalar, more an array (a list, as pymavlink decodes it); ``wire``
    (name, count) in wire order; ``chars`` the names of char arrays (bytes, trailing NULs
    dropped as pymavlink does)."""

    cls: type
    name: str
    msg_id: int
    crc_extra: int
    size: int
    unpacker: struct.Struct
    fieldnames: tuple[str, ...]
    fields: tuple[tuple[int, int], ...]
    wire: tuple[tuple[str, int], ...]  # (name, count) in wire order, for packing
    chars: frozenset[str]
    plain: bool  # no arrays, no char arrays: each field one item of the unpacked tuple
    pick: Callable | None  # for a plain message not in wire order: the items in field order
    wire_values: Callable  # message → its field values in wire order (a tuple)
    wire_items: tuple  # per wire field: None (one value), or value → its items, indexed as pymavlink's pack indexes them
    wire_plan: tuple[tuple[int, int], ...]  # per wire field: (its index in fieldnames, items: 1, or the array's length)

    @classmethod
    def of(cls, msg_class) -> "Layout":
        lengths = list(msg_class.lengths)
        orders = list(msg_class.orders)
        fields = []
        for i, _name in enumerate(msg_class.fieldnames):
            order = orders[i]
            fields.append((sum(lengths[:order]), lengths[order]))
        by_wire = _wire_codes(msg_class)
        wire = tuple(zip(msg_class.ordered_fieldnames, lengths))
        chars = frozenset(name for name, (code, _count) in by_wire.items() if code == "s")
        plain = all(count == 1 for _start, count in fields) and not chars
        starts = [start for start, _count in fields]
        pick = None if not plain or starts == list(range(len(starts))) else operator.itemgetter(*starts)
        return cls(msg_class, msg_class.msgname, int(msg_class.id), int(msg_class.crc_extra), msg_class.unpacker.size, msg_class.unpacker,
                   tuple(msg_class.fieldnames), tuple(fields), wire, chars, plain, pick, _getter(msg_class.ordered_fieldnames),
                   tuple(None if n == 1 or name in chars else operator.itemgetter(*range(n)) for name, n in wire),
                   tuple((list(msg_class.fieldnames).index(name), 1 if name in chars else n) for name, n in wire))

    def wire_from_fields(self, fields) -> list:
        """The wire-order items (arrays spread) of the field values ``fields``, given in
        ``fieldnames`` order as the message's constructor takes them."""
        out = []
        for j, count in self.wire_plan:
            if count == 1:
                out.append(fields[j])
            else:
                out.extend(fields[j][:count])
        return out

    def values(self, unpacked: tuple):
        """The unpacked wire tuple → field values in ``fieldnames`` order, as pymavlink's
        ``decode`` orders them (arrays as lists, char arrays without trailing NULs)."""
        if self.plain:
            return unpacked if self.pick is None else self.pick(unpacked)
        out = []
        for start, count in self.fields:
            value = unpacked[start]
            if isinstance(value, bytes):
                out.append(value.rstrip(b"\x00"))
            elif count == 1:
                out.append(value)
            else:
                out.append(list(unpacked[start : start + count]))
        return out


LAYOUTS: tuple[Layout, ...] = tuple(Layout.of(dialect.mavlink_map[getattr(dialect, f"MAVLINK_MSG_ID_{name}")]) for name in HOT_MESSAGES)
BY_NAME = {layout.name: layout for layout in LAYOUTS}
_IDS = np.array([layout.msg_id for layout in LAYOUTS], dtype=np.int64)
_EXTRAS = np.array([layout.crc_extra for layout in LAYOUTS], dtype=np.int64)
_SIZES = np.array([layout.size for layout in LAYOUTS], dtype=np.int64)
_ID_SET = frozenset(layout.msg_id for layout in LAYOUTS)
_ZEROS = bytes(max(_SIZES))
_Header = dialect.MAVLink_header


def _message(layout: Layout, msgbuf: bytearray, plen: int):
    """The message pymavlink's ``decode`` makes of the whole, checked frame ``msgbuf``
    (its constructor, then the same attributes set the same way)."""
    msg = layout.cls(*layout.values(unpack_frame(layout, msgbuf, 0, plen)))
    msg._msgbuf = msgbuf
    msg._payload = msgbuf[6:-CRC_LEN]  # as pymavlink slices it (from byte 6 of the header)
    msg._crc = msgbuf[-2] | (msgbuf[-1] << 8)
    msg._header = _Header(layout.msg_id, 0, msgbuf[3], plen, msgbuf[4], msgbuf[5], msgbuf[6])
    return msg


class PrefixDecoder:
    """Decodes the leading fast-decodable frames of datagrams (:func:`scan_frames`)."""

    def __init__(self) -> None:
        self._rows = np.zeros((MAX_FRAMES, 3), dtype=np.int64)
        #: frames decoded here so far
        self.decoded = 0

    def decode(self, datagram: bytes) -> tuple[list, int]:
        """(the messages of the leading run of hot frames, bytes they take)."""
        if len(datagram) < HEADER_LEN + CRC_LEN or datagram[0] != MAGIC_V2:
            return [], 0
        if type(datagram) is not bytes:
            datagram = bytes(datagram)
        count, used = scan_frames(datagram, _IDS, _EXTRAS, _SIZES, self._rows)
        if not count:
            return [], 0
        self.decoded += count
        rows = self._rows[:count].tolist()
        whole = bytearray(datagram) if count > 1 else None
        out = []
        for start, kind, plen in rows:
            end = start + HEADER_LEN + plen + CRC_LEN
            msgbuf = whole[start:end] if whole is not None else bytearray(datagram[start:end])
            out.append(_message(LAYOUTS[kind], msgbuf, plen))
        return out, used


def scan_whole(datagram: bytes, rows: np.ndarray) -> int:
    """The number of frames of ``datagram`` when it is nothing but fast-decodable frames
    (:func:`scan_frames` takes it to its end), their (start, kind, payload length) in the
    first rows of ``rows`` (MAX_FRAMES, 3); 0 otherwise."""
    if len(datagram) < HEADER_LEN + CRC_LEN or datagram[0] != MAGIC_V2:
        return 0
    count, used = scan_frames(datagram, _IDS, _EXTRAS, _SIZES, rows)
    return count if used == len(datagram) else 0


def unpack_frame(layout: Layout, datagram: bytes, start: int, plen: int) -> tuple:
    """The wire-order items of the checked frame at ``start`` (trailing zeros restored)."""
    if plen == layout.size:
        return layout.unpacker.unpack_from(datagram, start + HEADER_LEN)
    begin = start + HEADER_LEN
    return layout.unpacker.unpack(bytes(datagram[begin : begin + plen]) + _ZEROS[: layout.size - plen])


def decode_packet(packet: bytes):
    """The message of one whole packet if it is a fast-decodable frame filling ``packet``
    exactly (what pymavlink's ``decode`` returns for it), else None (pymavlink's to decide)."""
    if len(packet) < HEADER_LEN + CRC_LEN or packet[0] != MAGIC_V2 or len(packet) != HEADER_LEN + packet[1] + CRC_LEN:
        return None
    if packet[7] | packet[8] << 8 | packet[9] << 16 not in _ID_SET:  # not a hot message: no compiled call
        return None
    if type(packet) is not bytes:
        packet = bytes(packet)
    row = np.empty((1, 3), dtype=np.int64)
    count, _used = scan_frames(packet, _IDS, _EXTRAS, _SIZES, row)
    if not count:
        return None
    _start, kind, plen = row[0].tolist()
    return _message(LAYOUTS[kind], bytearray(packet), plen)


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels: a frame of each hot message."""
    mav = dialect.MAVLink(None)
    decoder = PrefixDecoder()
    packets = [FAST_CLASSES[layout.name](*_defaults(layout)).pack(mav) for layout in LAYOUTS]
    decoder.decode(b"".join(packets))
    decode_packet(packets[0])
    answer = BY_NAME["HIL_ACTUATOR_CONTROLS"]
    pack_controls(np.full(1, 1500.0), np.zeros(1, dtype=np.int64), np.full(1, 1500.0), np.full(1, 400.0), 0, 0, 0, np.zeros(3, dtype=np.int64),
                  answer.msg_id, answer.crc_extra, np.array(CONTROLS_AT, dtype=np.int64), np.zeros(HEADER_LEN + answer.size + CRC_LEN, dtype=np.uint8))


def _defaults(layout: Layout) -> list:
    by_wire = _wire_codes(layout.cls)
    return [_default_value(*by_wire[name]) for name in layout.fieldnames]


# ------------------------------------------------------------------------------------------
# encode


def _fast_pack(self, mav, force_mavlink1: bool = False) -> bytes:
    """pymavlink's ``pack``, byte for byte and attribute for attribute, for an unsigned
    MAVLink 2 packet; pymavlink's own when signing or MAVLink 1 is asked for."""
    if force_mavlink1 or mav.signing.sign_outgoing or not _WIRE_V2:
        return self._fast_layout.cls.pack(self, mav, force_mavlink1=force_mavlink1)
    layout = self._fast_layout
    values = layout.wire_values(self)
    if layout.plain:
        payload = layout.unpacker.pack(*values)
    else:
        args = []
        for value, items in zip(values, layout.wire_items):
            if items is None:
                args.append(value)
            else:
                args.extend(items(value))
        payload = layout.unpacker.pack(*args)
    packet, payload, crc = _frame(mav, layout, payload)
    self._payload = payload
    self._header = _Header(layout.msg_id, 0, 0, len(payload), mav.seq, mav.srcSystem, mav.srcComponent)
    self._msgbuf = bytearray(packet)
    self._crc = crc
    return packet


def _frame(mav, layout: Layout, payload: bytes) -> tuple[bytes, bytes, int]:
    """The unsigned MAVLink 2 packet of a full ``payload`` as pymavlink frames it (trailing
    zeros dropped, one byte kept; header with the protocol object's sequence, system and
    component; the CRC with ``crc_extra``): (packet, payload sent, CRC)."""
    stripped = payload.rstrip(b"\x00")
    plen = len(stripped) or 1  # MAVLink 2 drops trailing zeros, keeping one byte
    payload = payload[:plen]
    msg_id = layout.msg_id
    body = _header_struct.pack(MAGIC_V2, plen, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16) + payload
    crc = packet_crc(body, layout.crc_extra)
    return body + _crc_struct.pack(crc), payload, crc


def pack_wire(mav, layout: Layout, values) -> bytes | None:
    """The packet pymavlink's ``pack`` writes for the message of ``layout`` whose fields, in
    wire order with arrays spread (the items its ``unpacker`` takes), are ``values``,
    without building the message; None when pymavlink's own ``pack`` must write it
    (signing, MAVLink 1)."""
    if mav.signing.sign_outgoing or not _WIRE_V2:
        return None
    return _frame(mav, layout, layout.unpacker.pack(*values))[0]


def pack_fields(mav, layout: Layout, fields) -> bytes:
    """The packet of the message of ``layout`` with the field values ``fields`` (in its
    constructor's order), as pymavlink packs it: :func:`pack_wire` without building the
    message, or the message built and packed by pymavlink when it signs."""
    packet = pack_wire(mav, layout, layout.wire_from_fields(fields))
    return FAST_CLASSES[layout.name](*fields).pack(mav) if packet is None else packet


# ------------------------------------------------------------------------------------------
# the pilot's answer, packed in one compiled call


def field_offsets(layout: Layout, wanted: dict[str, str]) -> list[int]:
    """The payload byte offsets of the fields ``wanted`` (name → the struct code its reader
    takes, an array's count before it: ``"16f"``), in that order, from pymavlink's
    generated format; TypeError naming the message when pymavlink's codes differ."""
    codes = _wire_codes(layout.cls)
    offsets, at = {}, 0
    for name, _count in layout.wire:
        code, count = codes[name]
        offsets[name] = at
        at += struct.calcsize(f"<{count}{code}")
    got = {name: (f"{codes[name][1]}{codes[name][0]}" if codes[name][1] > 1 else codes[name][0]) if name in codes else None for name in wanted}
    if got != wanted:
        raise TypeError(f"{layout.name}'s wire codes are {got}; read here as {wanted}")
    return [offsets[name] for name in wanted]


#: HIL_ACTUATOR_CONTROLS as :func:`pack_controls` writes it: the offsets of time_usec, flags,
#: controls and mode, and the full payload's size
CONTROLS_AT = (*field_offsets(BY_NAME["HIL_ACTUATOR_CONTROLS"], {"time_usec": "Q", "flags": "Q", "controls": "16f", "mode": "B"}),
               BY_NAME["HIL_ACTUATOR_CONTROLS"].size)


@njit(cache=True)
def uint_at(buf, at, nbytes, end):
    """The little-endian unsigned ``nbytes`` at ``buf[at:]`` (uint8 array), as a uint64;
    bytes from ``end`` on read as 0 (the zeros MAVLink 2 cut from a payload's end)."""
    value = np.uint64(0)
    for b in range(nbytes):
        if at + b < end:
            value |= np.uint64(buf[at + b]) << np.uint64(8 * b)
    return value


@njit(cache=True)
def _put_uint(buf, at, value, nbytes):
    for b in range(nbytes):
        buf[at + b] = (value >> (8 * b)) & 0xFF


@njit(cache=True)
def pack_controls(pwm, index, neutral, half_range, time_usec, flags, mode, header, msg_id, crc_extra, at, out):
    """The unsigned MAVLink 2 HIL_ACTUATOR_CONTROLS packet pymavlink's ``pack`` writes for
    the thrusters' pulses ``pwm`` (n,) µs: thruster i's ``(pwm − neutral) / half_range`` on
    control ``index[i]`` (NaN sent as 0, as :meth:`~drivers.mavlink.hil.ActuatorChannels.controls`
    sends it), the others 0, each a float32 as ``struct`` rounds it. ``header`` is (seq,
    system, component); ``at`` :data:`CONTROLS_AT`; ``out`` (uint8, at least the full
    packet) takes the packet. Returns its length, or −1 for a control float32 cannot hold
    (pymavlink's ``struct`` refuses it)."""
    t_at, flags_at, controls_at, mode_at, size = at[0], at[1], at[2], at[3], at[4]
    payload = 10  # after the header
    for i in range(size):
        out[payload + i] = 0
    _put_uint(out, payload + t_at, time_usec, 8)
    _put_uint(out, payload + flags_at, flags, 8)
    for i in range(pwm.shape[0]):
        v = (pwm[i] - neutral[i]) / half_range[i]
        if v != v:
            v = 0.0
        if abs(v) > 3.4028234663852886e38:
            return -1
        _put_uint(out, payload + controls_at + 4 * index[i], np.int64(np.float32(v).view(np.uint32)), 4)
    out[payload + mode_at] = mode
    return frame_into(out, 0, size, msg_id, crc_extra, header[0], header[1], header[2])


@njit(cache=True)
def frame_into(out, start, size, msg_id, crc_extra, seq, system, component):
    """The unsigned MAVLink 2 packet around the full payload of ``size`` bytes at
    ``out[start + 10:]``, as pymavlink frames it: trailing zeros dropped (one byte kept),
    the header with ``seq``, ``system``, ``component`` and ``msg_id`` at ``out[start:]``,
    the CRC with ``crc_extra`` after the payload. Returns the packet's length."""
    payload = start + 10  # after the header
    plen = size
    while plen > 1 and out[payload + plen - 1] == 0:  # MAVLink 2 drops trailing zeros, keeping one byte
        plen -= 1
    out[start] = 0xFD
    out[start + 1] = plen
    out[start + 2] = 0
    out[start + 3] = 0
    out[start + 4] = seq
    out[start + 5] = system
    out[start + 6] = component
    _put_uint(out, start + 7, msg_id, 3)
    crc = x25_crc(out, start + 1, payload + plen, crc_extra)
    _put_uint(out, payload + plen, crc, 2)
    return 10 + plen + CRC_LEN


#: name → a subclass of the dialect's class whose ``pack`` is the fast encoder
FAST_CLASSES: dict[str, type] = {
    layout.name: type(f"Fast{layout.cls.__name__}", (layout.cls,), {"pack": _fast_pack, "_fast_layout": layout, "__doc__": layout.cls.__doc__})
    for layout in LAYOUTS
}


def fast_message(name: str, *args, **kwargs):
    """A message of hot type ``name`` built by pymavlink's constructor, with the fast ``pack``."""
    return FAST_CLASSES[name](*args, **kwargs)


__all__ = [
    "BY_NAME", "CONTROLS_AT", "FAST_CLASSES", "field_offsets", "HOT_MESSAGES", "LAYOUTS", "Layout", "MAX_FRAMES", "PrefixDecoder", "decode_packet", "fast_message",
    "pack_controls", "pack_fields", "pack_wire", "scan_whole", "unpack_frame", "packet_crc", "scan_frames", "warm_up", "x25_crc",
]  # fmt: skip
