"""Polhemus Liberty wire protocol: command encoding, output items, record and reply codecs.

Pure (no I/O, no threads): the incremental `LibertyDecoder` turns bytes into immutable records and
replies and resynchronises after damage one byte at a time (docs/driver.md, liberty-protocol.md).
"""

from __future__ import annotations

import logging
import re
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from devices.errors import ProtocolError

log = logging.getLogger(__name__)

CR = b"\r"
CRLF = b"\r\n"
HEADER_SIZE = 8
SYNC = b"LY"
BANNER = b"LIBERTY Ready!"

#: Frame tags of the family (bytes 0-1 of a binary frame): the standard Liberty's `LY`, the manual's
#: 0x5041 for the LIBERTY HST (little-endian, so the bytes `AP`), and what VRPN and the vendor's
#: Linux sample also accept: `PA` (Patriot, and 0x5041 read big-endian) and `LU` (the wireless Latus).
FRAME_TAGS: dict[bytes, str] = {
    b"LY": "LIBERTY",
    b"AP": "LIBERTY HST (the manual's 0x5041)",
    b"PA": "Patriot (0x5041 read big-endian)",
    b"LU": "Latus",
}

#: Control commands are sent as the literal control byte.
CONTROL_CODES: dict[str, int] = {"^U": 0x15, "^V": 0x16, "^Y": 0x19, "^E": 0x05, "^O": 0x0F, "^B": 0x02}

#: Command bytes of data records: continuous and polled (upper case per the page; lower accepted).
DATA_COMMANDS = frozenset(b"CPcp")

#: Runtime error flags of data records (section 5), by error byte.
RUNTIME_FLAGS: dict[int, str] = {
    **{
        ord(c): f"source failure on {axes}"
        for c, axes in zip("abcdefg", ("X", "Y", "XY", "Z", "XZ", "YZ", "XYZ"), strict=True)
    },
    **{
        ord(c): f"source failure on {axes} and uncleared self-test errors"
        for c, axes in zip("ABCDEFG", ("X", "Y", "XY", "Z", "XZ", "YZ", "XYZ"), strict=True)
    },
    ord("I"): "uncleared self-test errors",
    ord("u"): "position outside the compensation map",
}

COMMAND_ERRORS: dict[int, str] = {
    1: "invalid command",
    2: "invalid station",
    3: "invalid parameter",
    4: "too few parameters",
    5: "too many parameters",
}


def describe_error(code: int) -> str:
    """Human text for an error byte (0 = OK)."""
    if code == 0:
        return "OK"
    if code in RUNTIME_FLAGS:
        return f"{chr(code)!r}: {RUNTIME_FLAGS[code]}"
    if code in COMMAND_ERRORS:
        return f"command error {code}: {COMMAND_ERRORS[code]}"
    if 0x01 <= code <= 0x18:
        return f"command error {code}"
    return f"unknown error byte 0x{code:02x}"


def is_command_error(code: int) -> bool:
    """True for the command-error range 0x01-0x18 (error replies), False for runtime flags."""
    return 0x01 <= code <= 0x18


# --------------------------------------------------------------------------- commands


def _param_text(value: object) -> str:
    if isinstance(value, bool):
        raise ProtocolError(f"command parameter {value!r} is a bool, expected a number or text")
    if isinstance(value, float):
        text = str(int(value)) if value.is_integer() else f"{value:.6g}"
    else:
        text = str(value)
    if not text or any(c in text for c in ",\r\n") or not text.isascii():
        raise ProtocolError(f"command parameter {value!r} is not a plain ASCII token")
    return text


def encode_command(command: str, station: int | str | None = None, *params: object) -> bytes:
    """Bytes of one command: letters (or `^U`-style control), station, comma params, then CR.

    `encode_command("O", "*", 2, 9, 1) == b"O*,2,9,1\\r"`; `encode_command("F", 1) == b"F1\\r"`;
    `encode_command("^U", 1, 1) == b"\\x151,1\\r"`; `encode_command("P") == b"P"` (no CR).
    A bare CR (the empty command) is `encode_command("")`. Never emits LF.
    """
    if command in CONTROL_CODES:
        head = bytes([CONTROL_CODES[command]])
    elif command == "" or (command.isascii() and command.isalpha()):
        head = command.encode("ascii")
    else:
        raise ProtocolError(f"command {command!r} is not letters or one of {sorted(CONTROL_CODES)}")
    if station is not None:
        if station != "*" and not (isinstance(station, int) and 0 <= station <= 16):
            raise ProtocolError(f"station {station!r} is not 0-16 or '*'")
        head += str(station).encode("ascii")
    if params:
        head += b"," + ",".join(_param_text(p) for p in params).encode("ascii")
    if command.upper() == "P" and station is None and not params:
        return head  # the one command without CR
    return head + CR


POLL = encode_command("P")
WHOAMI = encode_command("^V")


# --------------------------------------------------------------------------- output items


@dataclass(frozen=True)
class OutputItem:
    """One output-list item: id, the record field it fills, binary struct code, ASCII format."""

    id: int
    name: str
    field: str | None  # LibertyRecord attribute, None for spacing items 0 and 1
    struct_code: str  # little-endian struct code of its binary payload
    ascii_format: str  # %-format of one value, blank included
    count: int  # values (fields) it carries; 0 for spacing items

    @property
    def binary_size(self) -> int:
        """Payload bytes in a binary record."""
        return struct.calcsize("<" + self.struct_code)

    @property
    def ascii_width(self) -> int:
        """Characters in an ASCII record (formats are fixed-width)."""
        if self.id == 0:
            return 1
        if self.id == 1:
            return 2
        rows = 3 * len(CRLF) if self.id == 6 else 0  # item 6's rows end with CR LF
        return len(self.ascii_format % 0) * self.count + rows

    @property
    def is_int(self) -> bool:
        """Integer-valued item (timestamp, frame, stylus, distortion, sync)."""
        return self.struct_code in ("I", "i")


# ASCII widths: %8.3f/%8.5f plus a blank per the page [M]; extended precision and integer padding
# are unclear there [L], so we pick widths and the decoder parses by splitting on whitespace.
OUTPUT_ITEMS: dict[int, OutputItem] = {
    it.id: it
    for it in (
        OutputItem(0, "space", None, "1s", " ", 0),
        OutputItem(1, "crlf", None, "2s", "\r\n", 0),
        OutputItem(2, "position", "position", "3f", "%8.3f ", 3),
        OutputItem(3, "position_ext", "position_ext", "3f", "%12.6f ", 3),
        OutputItem(4, "euler", "euler", "3f", "%8.3f ", 3),
        OutputItem(5, "euler_ext", "euler_ext", "3f", "%12.6f ", 3),
        OutputItem(6, "direction_cosines", "direction_cosines", "9f", "%8.5f ", 9),
        OutputItem(7, "quaternion", "quaternion", "4f", "%8.5f ", 4),
        OutputItem(8, "timestamp_ms", "timestamp_ms", "I", "%10d ", 1),
        OutputItem(9, "frame", "frame", "I", "%10d ", 1),
        OutputItem(10, "stylus", "stylus", "i", "%3d ", 1),
        OutputItem(11, "distortion", "distortion", "i", "%3d ", 1),
        OutputItem(12, "sync", "sync", "i", "%3d ", 1),
    )
}


def check_items(items: Iterable[int]) -> tuple[int, ...]:
    """Validate an output list (ids 0-12) and return it as a tuple."""
    out = tuple(int(i) for i in items)
    bad = [i for i in out if i not in OUTPUT_ITEMS]
    if bad or not out:
        raise ProtocolError(f"output list {out!r} has unknown items {bad}, expected ids 0-12")
    return out


def body_size(items: Sequence[int]) -> int:
    """Bytes after the 8-byte header of one binary record with this output list."""
    return sum(OUTPUT_ITEMS[i].binary_size for i in check_items(items))


def record_size(items: Sequence[int], fmt: str = "binary") -> int:
    """Bytes of one station record (binary: header + body; ASCII: the fixed-width text)."""
    if fmt == "binary":
        return HEADER_SIZE + body_size(items)
    if fmt == "ascii":
        return 4 + sum(OUTPUT_ITEMS[i].ascii_width for i in check_items(items))
    raise ProtocolError(f"format {fmt!r} is not 'binary' or 'ascii'")


# --------------------------------------------------------------------------- records and replies

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class LibertyRecord:
    """One station's data record; fields whose item is not in the output list are None.

    position, position_ext: (x, y, z) in the unit's length unit (cm after `U1`), tracker frame.
    euler, euler_ext: (azimuth, elevation, roll) degrees. quaternion: (w, x, y, z).
    direction_cosines: 9 floats, row-major as sent. timestamp_ms, frame: uint32 (they wrap).
    command: initiating command byte (ord 'C' continuous, ord 'P' polled). error: error byte.
    """

    station: int
    command: int = ord("P")
    error: int = 0
    position: Vec3 | None = None
    position_ext: Vec3 | None = None
    euler: Vec3 | None = None
    euler_ext: Vec3 | None = None
    direction_cosines: tuple[float, ...] | None = None
    quaternion: tuple[float, float, float, float] | None = None
    timestamp_ms: int | None = None
    frame: int | None = None
    stylus: int | None = None
    distortion: int | None = None
    sync: int | None = None


@dataclass(frozen=True)
class Reply:
    """A non-data answer: a query answer or an error reply (binary frame or ASCII header line).

    station: 0 when not about a station. command: the command byte it answers (ASCII answers give
    the letter; lower case for control commands). error: error byte/char code, 0 = OK.
    body: the bytes after the header (binary) or after the 5-char header (ASCII, no line end).
    tag: the two tag bytes of a binary frame (`LY`, `AP`...; FRAME_TAGS).
    """

    station: int
    command: int
    error: int
    body: bytes
    fmt: str = "binary"
    tag: bytes = SYNC  # the frame tag of a binary reply (FRAME_TAGS)

    @property
    def text(self) -> str:
        """The body as text (latin-1, so any byte survives), stripped of NULs and line ends."""
        return self.body.decode("latin-1").strip("\x00\r\n ")

    @property
    def is_error(self) -> bool:
        """True when the error byte is non-zero."""
        return self.error != 0

    def answers(self, command: str) -> bool:
        """True if this reply is for `command` (`"^V"`, `"^U"`, `"O"`...), either format."""
        code = CONTROL_CODES.get(command)
        if code is not None:
            return self.command in (code, ord(command[1].lower()), ord(command[1].upper()))
        return chr(self.command).upper() == command.upper()


@dataclass(frozen=True)
class TextLine:
    """An ASCII line that is neither a record nor a query answer (WhoAmI lines, echoes...)."""

    text: str


@dataclass(frozen=True)
class Banner:
    """`LIBERTY Ready!`: the unit finished its power-up (or reboot) self-test."""

    text: str = BANNER.decode()


Decoded = LibertyRecord | Reply | TextLine | Banner


def _check_fmt(fmt: str) -> str:
    if fmt not in ("binary", "ascii"):
        raise ProtocolError(f"format {fmt!r} is not 'binary' or 'ascii'")
    return fmt


def _values(record: LibertyRecord, item: OutputItem) -> tuple[float | int, ...]:
    assert item.field is not None
    value = getattr(record, item.field)
    if value is None:
        raise ProtocolError(
            f"record of station {record.station} has no {item.field} but item {item.id} is listed"
        )
    vals = tuple(value) if isinstance(value, tuple | list) else (value,)
    if len(vals) != item.count:
        raise ProtocolError(f"{item.field} has {len(vals)} values, expected {item.count}")
    return vals


def _check_tag(tag: bytes) -> bytes:
    if tag not in FRAME_TAGS:
        raise ProtocolError(f"frame tag {tag!r} is not one of {sorted(FRAME_TAGS)}")
    return tag


def encode_record(
    record: LibertyRecord, items: Sequence[int], fmt: str = "binary", *, tag: bytes = SYNC
) -> bytes:
    """The bytes of one station record for output list `items`, binary (`F1`, framed with `tag`)
    or ASCII (`F0`)."""
    items = check_items(items)
    if _check_fmt(fmt) == "binary":
        body = bytearray()
        for i in items:
            it = OUTPUT_ITEMS[i]
            if it.id == 0:
                body += b" "
            elif it.id == 1:
                body += CRLF
            else:
                vals = _values(record, it)
                if it.struct_code == "I":
                    vals = tuple(int(v) & 0xFFFFFFFF for v in vals)
                body += struct.pack("<" + it.struct_code, *vals)
        return struct.pack(
            "<2sBBBBh", _check_tag(tag), record.station, record.command, record.error, 0, len(body)
        ) + bytes(body)
    err = " " if record.error == 0 else chr(record.error)
    text = [f"{record.station:02d}{err} "]
    for i in items:
        it = OUTPUT_ITEMS[i]
        if it.field is None:
            text.append(it.ascii_format)
        elif it.id == 6:
            # section 7: each of the three rows of direction cosines ends with CR LF
            vals = _values(record, it)
            for row in range(3):
                text.extend(it.ascii_format % v for v in vals[3 * row : 3 * row + 3])
                text.append("\r\n")
        else:
            text.extend(it.ascii_format % v for v in _values(record, it))
    return "".join(text).encode("latin-1")


def encode_reply(
    station: int, command: int, error: int, body: bytes | str, fmt: str = "binary", *, tag: bytes = SYNC
) -> bytes:
    """A query answer or error reply: binary 8-byte header (framed with `tag`) + body, or ASCII
    `SSc<err> ` + text."""
    data = body.encode("latin-1") if isinstance(body, str) else bytes(body)
    if _check_fmt(fmt) == "binary":
        return struct.pack("<2sBBBBh", _check_tag(tag), station, command, error, 0, len(data)) + data
    if command < 0x20:  # control commands answer with their lower-case letter
        letter = {v: k[1].lower() for k, v in CONTROL_CODES.items()}.get(command, "?")
    else:
        letter = chr(command)
    # how an ASCII reply spells a numeric error is unclear [L]: one digit/letter code
    err = " " if error == 0 else chr(error) if error >= 0x20 else "0123456789ABCDEFGHIJKLMNO"[error]
    return f"{station:02d}{letter}{err} ".encode("latin-1") + data


# --------------------------------------------------------------------------- query answers


@dataclass(frozen=True)
class StationMap:
    """Answer of `^U0`: stations with a sensor plugged in (detected) and those active."""

    detected: frozenset[int]
    active: frozenset[int]

    @classmethod
    def from_int(cls, value: int) -> StationMap:
        """Bits 31-16 detected, bits 15-0 active; bit 0 (and bit 16) is station 1."""
        return cls(
            frozenset(s for s in range(1, 17) if value >> (15 + s) & 1),
            frozenset(s for s in range(1, 17) if value >> (s - 1) & 1),
        )

    def to_int(self) -> int:
        """The int32 bit field (as unsigned)."""
        return sum(1 << (15 + s) for s in self.detected) | sum(1 << (s - 1) for s in self.active)


def parse_station_map(reply: Reply) -> StationMap:
    """Decode a `^U0` answer: binary body int32 little-endian; ASCII text hex or decimal.

    The ASCII number base is unclear in the page [L]: 8 hex digits or a `0x` prefix read as hex,
    otherwise decimal.
    """
    if reply.fmt == "binary":
        if len(reply.body) < 4:
            raise ProtocolError(f"^U0 answer body {reply.body!r} is shorter than 4 bytes")
        return StationMap.from_int(struct.unpack_from("<I", reply.body)[0])
    text = reply.text.split()[0] if reply.text.split() else ""
    try:
        if text.lower().startswith("0x") or (len(text) == 8 and re.fullmatch(r"[0-9a-fA-F]+", text)):
            value = int(text, 16)
        else:
            value = int(text)
    except ValueError:
        raise ProtocolError(f"^U0 answer {reply.text!r} is not a number") from None
    log.info("ASCII ^U0 answer %r read as 0x%08x (the page leaves the base unclear)", text, value)
    return StationMap.from_int(value & 0xFFFFFFFF)


def is_liberty_identity(text: str) -> bool:
    """True if a WhoAmI answer names a Liberty (`Polhemus LIBERTY ...`), in any letter case."""
    return "liberty" in text.lower()


_STATIONS_LINE = re.compile(r"(\d+)\s*-?\s*stations?\b", re.IGNORECASE)
_FIRMWARE_LINE = re.compile(r"firmware|version|\brev", re.IGNORECASE)


@dataclass(frozen=True)
class WhoAmI:
    """A WhoAmI (`^V`) answer, read liberally (section 7: lengths differ between firmware).

    text: the answer's text, lines joined with "\\n". model: the line naming the unit
    (`Polhemus LIBERTY HST`), "" if none. stations: the count the text or the binary prefix gives,
    None if neither. firmware: the lines naming a firmware or version. sensor_count, tracker_type:
    the 3-byte prefix of a binary answer (None for ASCII; tracker type 0 = Liberty).
    """

    text: str
    model: str = ""
    stations: int | None = None
    firmware: tuple[str, ...] = ()
    sensor_count: int | None = None
    tracker_type: int | None = None

    @property
    def is_liberty(self) -> bool:
        """True when the text names a Liberty."""
        return is_liberty_identity(self.text)


def parse_whoami(body: bytes, *, binary: bool) -> WhoAmI:
    """Read a WhoAmI answer body of any length: a binary `^V` frame's body (3 bytes: sensor count,
    tracker type, reserved, then text) or ASCII text (header already removed)."""
    sensor_count = tracker_type = None
    # the binary prefix is 3 non-text bytes; a firmware that leaves it out starts with text
    if binary and len(body) >= 3 and not any(0x20 <= b < 0x7F for b in body[:3]):
        sensor_count, tracker_type = body[0], body[1]
        body = body[3:]
    raw = body.decode("latin-1").replace("\r\n", "\n").replace("\r", "\n")
    lines = [ln.strip("\x00 \t") for ln in raw.split("\n")]
    text = "\n".join(lines).strip("\n")
    model = next((ln for ln in lines if is_liberty_identity(ln) or "polhemus" in ln.lower()), "")
    stations: int | None = None
    for ln in lines:
        m = _STATIONS_LINE.search(ln)
        if m is not None and 0 < int(m.group(1)) <= 16:
            stations = int(m.group(1))
            break
    if stations is None and sensor_count is not None and 0 < sensor_count <= 16:
        stations = sensor_count
    firmware = tuple(ln for ln in lines if ln and ln != model and _FIRMWARE_LINE.search(ln))
    return WhoAmI(text, model, stations, firmware, sensor_count, tracker_type)


def parse_tip_offset(reply: Reply) -> Vec3:
    """An `N<st>` answer: the tip offset (x, y, z) in the sensor frame, current units.

    Binary body: 3 float32; ASCII: three numbers separated by commas or blanks.
    """
    if reply.fmt == "binary":
        if len(reply.body) < 12:
            raise ProtocolError(f"N answer body {reply.body!r} is shorter than 12 bytes (3 float32)")
        x, y, z = struct.unpack_from("<3f", reply.body)
        return (x, y, z)
    numbers = [t for t in re.split(r"[,\s]+", reply.text) if t]
    try:
        values = [float(t) for t in numbers[-3:]]
    except ValueError:
        values = []
    if len(values) != 3:
        raise ProtocolError(f"N answer {reply.text!r} is not three numbers")
    return (values[0], values[1], values[2])


# --------------------------------------------------------------------------- decoder

_NEED_MORE = "need_more"
_BAD = "bad"
_HEADER = struct.Struct("<2sBBBBh")
_NUMBER = re.compile(rb"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")
_INT = re.compile(rb"[+-]?\d+")
_ASCII_FLAGS = b" " + bytes(sorted(RUNTIME_FLAGS))
_ASCII_RECORD_HEAD = re.compile(rb"(\d\d)([" + re.escape(_ASCII_FLAGS) + rb"])[ \t]")
# Appendix B's header puts the command letter before the error character. Only `P` is told apart:
# `C` and `c` are runtime flags too, so `01C ` reads as table 2-46's (flag C) header.
_ASCII_RECORD_HEAD_CMD = re.compile(rb"(\d\d)[Pp]([" + re.escape(_ASCII_FLAGS) + rb"])[ \t]")


def _ascii_head(line: bytes) -> re.Match[bytes] | None:
    """The station / error header of an ASCII record (either layout of section 7), or None."""
    return _ASCII_RECORD_HEAD_CMD.match(line) or _ASCII_RECORD_HEAD.match(line)


_ASCII_REPLY_HEAD = re.compile(rb"(\d\d)([A-Za-z])([\x20-\x7e]) ")
_LINE_END = re.compile(rb"[\r\n]")
_REPLY_COMMANDS = frozenset(range(0x01, 0x20)) | frozenset(
    b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz"
)


class LibertyDecoder:
    """Incremental decoder: `feed(bytes) -> list[LibertyRecord | Reply | TextLine | Banner]`.

    items: the configured output list, or None while it is unknown (setup: only replies are
    decoded; binary data frames come back as `Reply` with the raw body).
    fmt: "binary" (`F1`) or "ascii" (`F0`; line based, the list should end with item 1).
    tags: the frame tags a binary frame may start with (default: the whole family, FRAME_TAGS);
    a host that has learned its unit's tag passes just that one (fewer false starts in payloads).
    `tag` is the tag of the first binary frame decoded (None before), `tags_seen` counts frames by tag.
    Damage is skipped one byte at a time; `skipped_bytes` counts bytes that ended up in no item, and
    `take_skipped_sample()` returns the first of them since the last call (for reports).
    """

    #: skipped bytes kept for `take_skipped_sample`
    SKIP_SAMPLE = 16

    def __init__(
        self,
        items: Sequence[int] | None = None,
        fmt: str = "binary",
        *,
        tags: Iterable[bytes] | None = None,
        max_reply_body: int | None = None,
        max_line: int = 4096,
    ) -> None:
        self.fmt = _check_fmt(fmt)
        self._buf = bytearray()
        self.set_tags(tags)
        self.tag: bytes | None = None
        self.tags_seen: dict[bytes, int] = {}
        self._skip_sample = bytearray()
        self.skipped_bytes = 0
        self.records = 0
        self.replies = 0
        self._odd_commands: set[int] = set()
        self.max_line = max_line
        self._max_reply_arg = max_reply_body
        self.set_items(items)

    # configuration
    def set_items(self, items: Sequence[int] | None) -> None:
        """Change the output list (None = unknown); buffered bytes are kept."""
        self.items = None if items is None else check_items(items)
        self._body = None if self.items is None else body_size(self.items)
        self._layout = None if self.items is None else [OUTPUT_ITEMS[i] for i in self.items]
        # bytes that are fixed in every record body (item 0 a blank, item 1 CR LF): a cheap check
        # that rejects a truncated record whose body was completed by garbage
        self._fixed: list[tuple[int, bytes]] = []
        off = 0
        for it in self._layout or ():
            if it.id in (0, 1):
                self._fixed.append((off, b" " if it.id == 0 else CRLF))
            off += it.binary_size
        # Replies are rare once streaming; a small bound keeps a false header from swallowing
        # many records while we wait for its body.
        self.max_reply_body = self._max_reply_arg or (2048 if self.items is None else 512)
        if self.items is not None and self.fmt == "ascii" and self.items[-1] != 1:
            log.warning(
                "ASCII output list %s does not end with item 1 (CR LF): records are only "
                "decoded when a line ends",
                self.items,
            )

    def set_tags(self, tags: Iterable[bytes] | None) -> None:
        """The frame tags accepted from now on (None = every tag of FRAME_TAGS)."""
        self.tags = tuple(FRAME_TAGS) if tags is None else tuple(_check_tag(bytes(t)) for t in tags)
        if not self.tags:
            raise ProtocolError("tags is empty, expected at least one frame tag")
        # where a frame (or the banner, which starts with L) may start
        firsts = sorted({t[0] for t in self.tags} | {BANNER[0]})
        self._start = re.compile(b"[" + re.escape(bytes(firsts)) + b"]")

    def take_skipped_sample(self) -> bytes:
        """The first skipped bytes (at most SKIP_SAMPLE) since the last call; clears them."""
        out = bytes(self._skip_sample)
        self._skip_sample.clear()
        return out

    def _skip(self, buf: bytearray, start: int, end: int) -> None:
        """Count buf[start:end] as skipped and keep the first of them for the report."""
        if end <= start:
            return
        self.skipped_bytes += end - start
        room = self.SKIP_SAMPLE - len(self._skip_sample)
        if room > 0:
            self._skip_sample += buf[start : min(end, start + room)]

    def set_format(self, fmt: str) -> None:
        """Switch between binary and ASCII (after `F0`/`F1`); buffered bytes are kept."""
        self.fmt = _check_fmt(fmt)

    @property
    def pending(self) -> int:
        """Bytes held back waiting for more input."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[Decoded]:
        """Add bytes; return every item completed by them, in stream order."""
        self._buf += data
        if self.fmt == "binary":
            return self._run_binary(final=False)
        return self._run_ascii(final=False)

    def flush(self) -> list[Decoded]:
        """End of input: decide what the buffer holds without waiting for more; clears it."""
        out = self._run_binary(final=True) if self.fmt == "binary" else self._run_ascii(final=True)
        self._skip(self._buf, 0, len(self._buf))
        self._buf.clear()
        return out

    # binary
    def _header_status(self, buf: bytearray, p: int, *, inner: bool) -> str | tuple[int, int]:
        """Check a header at `p`: (kind, size) when valid, `_BAD`, or `_NEED_MORE` if cut short.

        kind 0 = data record of the configured size, 1 = reply / data frame of unknown list.
        """
        avail = len(buf) - p
        head = bytes(buf[p : p + HEADER_SIZE])
        if avail >= 2:
            if head[:2] not in self.tags:
                return _BAD
        elif not any(t.startswith(head) for t in self.tags):
            return _BAD
        if avail >= 3 and head[2] > 16:
            return _BAD
        if avail >= 6 and head[5] != 0:
            return _BAD
        if avail < HEADER_SIZE:
            return _NEED_MORE
        _, st, cmd, err, _, size = _HEADER.unpack(head)
        if size < 0:
            return _BAD
        if 1 <= st <= 16 and cmd in DATA_COMMANDS and not is_command_error(err):
            if self._body is not None:
                return (0, size) if size == self._body else _BAD
            return (1, size) if size <= self.max_reply_body else _BAD
        if (
            1 <= st <= 16
            and self._body is not None
            and size == self._body
            and cmd not in _REPLY_COMMANDS
            and not is_command_error(err)
        ):
            # the command byte of data records is [M] on the page: a record of the configured
            # size with a byte that cannot start a reply is taken as data
            if not inner and cmd not in self._odd_commands:
                self._odd_commands.add(cmd)
                log.warning("data record with command byte 0x%02x (expected 'C' or 'P') accepted", cmd)
            return (0, size)
        if cmd not in _REPLY_COMMANDS or size > self.max_reply_body:
            return _BAD
        if inner and st != 0:
            return _BAD  # as an inner header, only strong shapes make the outer one suspect
        return (1, size)

    def _inner_header(self, buf: bytearray, start: int, end: int, final: bool) -> str | None:
        """Look for a header starting in buf[start:end]: `_BAD` if a valid one (the outer frame is
        then suspect), `_NEED_MORE` if one may start there but is cut by the buffer end."""
        m = self._start.search(buf, start, end)
        while m is not None:
            q = m.start()
            status = self._header_status(buf, q, inner=True)
            if isinstance(status, tuple):
                return _BAD
            if status == _NEED_MORE and not final:
                return _NEED_MORE
            m = self._start.search(buf, q + 1, end)
        return None

    def _try_frame(self, buf: bytearray, p: int, final: bool) -> str | tuple[Decoded, int]:
        status = self._header_status(buf, p, inner=False)
        if not isinstance(status, tuple):
            return _BAD if (status == _NEED_MORE and final) else status
        kind, size = status
        end = p + HEADER_SIZE + size
        inner = self._inner_header(buf, p + HEADER_SIZE, min(end, len(buf)), final)
        if inner == _BAD:
            return _BAD  # trap 1: a truncated record swallowing the next one's header
        if end > len(buf):
            return _BAD if final else _NEED_MORE
        if inner == _NEED_MORE:
            return _NEED_MORE
        _, st, cmd, err, _, _ = _HEADER.unpack_from(buf, p)
        body = bytes(buf[p + HEADER_SIZE : end])
        if kind == 0 and any(body[o : o + len(b)] != b for o, b in self._fixed):
            return _BAD
        tag = bytes(buf[p : p + 2])
        if kind == 1:
            if is_command_error(err) and not _is_text(body):
                return _BAD
            self._saw_tag(tag)
            return Reply(st, cmd, err, body, "binary", tag), end - p
        self._saw_tag(tag)
        return self._unpack_body(st, cmd, err, body), end - p

    def _saw_tag(self, tag: bytes) -> None:
        if self.tag is None:
            self.tag = tag
        self.tags_seen[tag] = self.tags_seen.get(tag, 0) + 1

    def _unpack_body(self, st: int, cmd: int, err: int, body: bytes) -> LibertyRecord:
        assert self._layout is not None
        values: dict[str, object] = {}
        off = 0
        for it in self._layout:
            n = it.binary_size
            if it.field is not None:
                vals = struct.unpack_from("<" + it.struct_code, body, off)
                values[it.field] = vals if it.count > 1 else vals[0]
            off += n
        return LibertyRecord(station=st, command=cmd, error=err, **values)  # type: ignore[arg-type]

    def _run_binary(self, final: bool) -> list[Decoded]:
        buf = self._buf
        out: list[Decoded] = []
        p = 0
        while p < len(buf):
            m = self._start.search(buf, p)
            if m is None:
                self._skip(buf, p, len(buf))
                p = len(buf)
                break
            q = m.start()
            self._skip(buf, p, q)
            p = q
            tail = bytes(buf[p : p + len(BANNER)])
            if tail == BANNER:
                out.append(Banner())
                p += len(BANNER)
                continue
            if BANNER.startswith(tail) and len(tail) < len(BANNER) and not final:
                break
            result = self._try_frame(buf, p, final)
            if result == _NEED_MORE:
                break
            if result == _BAD:
                self._skip(buf, p, p + 1)
                p += 1
                continue
            item, n = result  # type: ignore[misc]
            if isinstance(item, LibertyRecord):
                self.records += 1
            else:
                self.replies += 1
            out.append(item)
            p += n
        del buf[:p]
        return out

    # ASCII
    def _run_ascii(self, final: bool) -> list[Decoded]:
        buf = self._buf
        out: list[Decoded] = []
        p = 0
        while p < len(buf):
            m = _LINE_END.search(buf, p)
            if m is None:
                # an unterminated tail is a cut record when lines end with CR LF: decoding it
                # could yield a shortened last number, so it is only skipped
                ends_crlf = self.items is not None and self.items[-1] == 1
                if (final and not ends_crlf) or len(buf) - p > self.max_line:
                    out.extend(self._ascii_line(bytes(buf[p:])))
                    p = len(buf)
                break
            line = bytes(buf[p : m.start()])
            nxt = m.end()
            if self._spans_lines and self._short_record(line):
                # item 6 ends each of its three rows with CR LF: the record goes on below
                joined = self._join_rows(buf, line, nxt, final)
                if joined is None:
                    break  # its next rows have not arrived yet
                line, nxt = joined
            p = nxt
            if line.strip():
                out.extend(self._ascii_line(line))
        del buf[:p]
        return out

    @property
    def _spans_lines(self) -> bool:
        return self.items is not None and 6 in self.items

    def _expected_tokens(self) -> int:
        assert self._layout is not None
        return sum(it.count for it in self._layout)

    def _short_record(self, line: bytes) -> bool:
        """A record head followed by fewer values than the list holds (a record cut into rows)."""
        m = _ascii_head(line)
        return m is not None and 0 < len(line[m.end() :].split()) < self._expected_tokens()

    def _join_rows(self, buf: bytearray, line: bytes, p: int, final: bool) -> tuple[bytes, int] | None:
        """`line` joined with the next rows (at most 3, until the values are all there) and the
        offset after them; None when a row's end has not arrived and more input may come."""
        want = self._expected_tokens()
        rows = 0

        def values(text: bytes) -> int:
            m = _ascii_head(text)
            return len(text[m.end() :].split()) if m is not None else 0

        while rows < 3 and values(line) < want:
            q = p
            while q < len(buf) and buf[q] in b"\r\n":
                q += 1
            m = _LINE_END.search(buf, q)
            if m is None:
                if final:
                    return line, p
                return None
            line += b" " + bytes(buf[q : m.start()])
            p = m.end()
            rows += 1
        return line, p

    def _ascii_record(self, line: bytes) -> LibertyRecord | None:
        assert self._layout is not None
        m = _ascii_head(line)
        if m is None:
            return None
        st = int(m.group(1))
        if not 1 <= st <= 16:
            return None
        tokens = line[m.end() :].split()
        expected = sum(it.count for it in self._layout)
        if len(tokens) != expected:
            return None
        values: dict[str, object] = {}
        k = 0
        for it in self._layout:
            if it.field is None:
                continue
            toks = tokens[k : k + it.count]
            k += it.count
            pattern = _INT if it.is_int else _NUMBER
            if not all(pattern.fullmatch(t) for t in toks):
                return None
            vals = tuple(int(t) if it.is_int else float(t) for t in toks)
            if it.struct_code == "I" and not all(0 <= v <= 0xFFFFFFFF for v in vals):
                return None
            values[it.field] = vals if it.count > 1 else vals[0]
        err = 0 if m.group(2) == b" " else m.group(2)[0]
        cmd = ord("P")  # ASCII records do not carry the initiating command
        return LibertyRecord(station=st, command=cmd, error=err, **values)  # type: ignore[arg-type]

    def _ascii_line(self, line: bytes) -> list[Decoded]:
        if BANNER in line:
            at = line.index(BANNER)
            self._skip(bytearray(line), 0, at)
            self._skip(bytearray(line), at + len(BANNER), len(line))
            return [Banner()]
        if self._layout is not None:
            for k in range(len(line)):
                if not line[k : k + 1].isdigit():
                    continue
                rec = self._ascii_record(line[k:])
                if rec is not None:
                    self._skip(bytearray(line), 0, k)
                    self.records += 1
                    return [rec]
        m = _ASCII_REPLY_HEAD.match(line)
        if m is not None:
            err = 0 if m.group(3) == b" " else m.group(3)[0]
            self.replies += 1
            return [Reply(int(m.group(1)), m.group(2)[0], err, line[m.end() :], "ascii")]
        return [TextLine(line.decode("latin-1").strip())]


def _is_text(body: bytes) -> bool:
    return all(b in (0x09, 0x0A, 0x0D) or 0x20 <= b < 0x7F or b == 0 for b in body)
