"""Tests of the Liberty wire codec: commands, every output item in both formats, the page's worked
example, the decoder's resynchronisation traps, and a hypothesis fuzz of damaged streams.
"""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.errors import ProtocolError
from devices.protocol import (
    BANNER,
    FRAME_TAGS,
    OUTPUT_ITEMS,
    Banner,
    LibertyDecoder,
    LibertyRecord,
    Reply,
    StationMap,
    TextLine,
    body_size,
    describe_error,
    encode_command,
    encode_record,
    encode_reply,
    is_liberty_identity,
    parse_station_map,
    parse_tip_offset,
    parse_whoami,
    record_size,
)

WORKED_EXAMPLE = bytes.fromhex(
    "4c 59 01 43 00 00 1a 00  f0 a7 80 41  dd 24 c6 be  2b 87 36 3f"
    "96 43 43 40  c5 20 90 3f  44 8b 2c bf  0d 0a"
)
WORKED_ASCII = b"01    16.082   -0.387    0.713    3.051    1.126   -0.674 \r\n"


def f32(x: float) -> float:
    """The float32 value nearest x (what a binary record carries)."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def records_of(items: list[object]) -> list[LibertyRecord]:
    return [r for r in items if isinstance(r, LibertyRecord)]


# --------------------------------------------------------------------------- commands


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (("P",), b"P"),
        (("C",), b"C\r"),
        (("F", 1), b"F1\r"),
        (("U", 1), b"U1\r"),
        (("O", "*", 2, 9, 11, 1), b"O*,2,9,11,1\r"),
        (("H", "*", 0.0, 0.0, -1.0), b"H*,0,0,-1\r"),
        (("H", 1, 0.5, 0, 1), b"H1,0.5,0,1\r"),
        (("R", 4), b"R4\r"),
        (("Q", 0), b"Q0\r"),
        (("^U", 0), b"\x150\r"),
        (("^U", 2, 1), b"\x152,1\r"),
        (("^V",), b"\x16\r"),
        (("^Y",), b"\x19\r"),
        (("^E", 0), b"\x050\r"),
        (("",), b"\r"),
    ],
)
def test_encode_command(args: tuple[object, ...], expected: bytes) -> None:
    out = encode_command(*args)  # type: ignore[arg-type]
    assert out == expected
    assert b"\n" not in out


@pytest.mark.parametrize("bad", [("O", 17, 2), ("O", "*", "2,3"), ("X1",), ("O", "*", True)])
def test_encode_command_rejects(bad: tuple[object, ...]) -> None:
    with pytest.raises(ProtocolError):
        encode_command(*bad)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- items and records


def test_item_table_sizes() -> None:
    sizes = {i: it.binary_size for i, it in OUTPUT_ITEMS.items()}
    assert sizes == {0: 1, 1: 2, 2: 12, 3: 12, 4: 12, 5: 12, 6: 36, 7: 16, 8: 4, 9: 4, 10: 4, 11: 4, 12: 4}
    assert body_size([2, 4, 1]) == 26
    assert record_size([2]) == 20  # the page's position-only record
    assert record_size([2, 4, 1], "ascii") == len(WORKED_ASCII)


def sample_record(items: list[int], ascii_exact: bool = False) -> LibertyRecord:
    """A record filling every field of `items` with float32- (and %8.3f-) exact values."""
    vals: dict[str, object] = {}
    pos = (16.082, -0.387, 0.713) if ascii_exact else (f32(16.082), f32(-0.387), f32(0.713))
    for i in items:
        field = OUTPUT_ITEMS[i].field
        if field in ("position", "euler"):
            vals[field] = pos
        elif field in ("position_ext", "euler_ext"):
            vals[field] = (0.5, -12.25, 3.125)
        elif field == "direction_cosines":
            vals[field] = (1.0, 0.0, 0.0, 0.0, 0.5, -0.5, 0.25, 0.0, -1.0)
        elif field == "quaternion":
            vals[field] = (0.5, -0.5, 0.25, -0.75)
        elif field in ("timestamp_ms", "frame"):
            vals[field] = 4294967295 if field == "frame" else 123456
        elif field == "distortion":
            vals[field] = 2
        elif field is not None:
            vals[field] = 1
    return LibertyRecord(station=3, command=ord("C"), error=0, **vals)  # type: ignore[arg-type]


@pytest.mark.parametrize("fmt", ["binary", "ascii"])
@pytest.mark.parametrize("item", sorted(OUTPUT_ITEMS))
def test_round_trip_each_item(item: int, fmt: str) -> None:
    items = [item, 1] if item != 1 else [1]
    rec = sample_record(items, ascii_exact=(fmt == "ascii"))
    data = encode_record(rec, items, fmt)
    assert len(data) == record_size(items, fmt)
    dec = LibertyDecoder(items, fmt)
    out = dec.feed(data)
    expected = (
        rec if fmt == "binary" else LibertyRecord(**{**rec.__dict__, "command": ord("P")})
    )  # ASCII records carry no command byte
    assert out == [expected]
    assert dec.skipped_bytes == 0
    assert encode_record(out[0], items, fmt) == encode_record(expected, items, fmt)


@pytest.mark.parametrize("fmt", ["binary", "ascii"])
def test_round_trip_all_items_with_flag(fmt: str) -> None:
    items = [2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 0, 1]
    rec = LibertyRecord(
        **{**sample_record(items, fmt == "ascii").__dict__, "error": ord("u"), "command": ord("P")}
    )
    out = LibertyDecoder(items, fmt).feed(encode_record(rec, items, fmt) * 2)
    assert out == [rec, rec]


def test_worked_example_decode_and_encode() -> None:
    out = LibertyDecoder([2, 4, 1]).feed(WORKED_EXAMPLE)
    assert len(out) == 1
    rec = out[0]
    assert isinstance(rec, LibertyRecord)
    assert (rec.station, rec.command, rec.error) == (1, ord("C"), 0)
    assert rec.position == pytest.approx((16.082, -0.387, 0.713), abs=1e-6)
    assert rec.euler == pytest.approx((3.051, 1.126, -0.674), abs=1e-6)
    assert encode_record(rec, [2, 4, 1]) == WORKED_EXAMPLE
    # and built from the page's decimal numbers, byte for byte
    built = LibertyRecord(1, ord("C"), 0, position=(16.082, -0.387, 0.713), euler=(3.051, 1.126, -0.674))
    assert encode_record(built, [2, 4, 1]) == WORKED_EXAMPLE
    assert encode_record(built, [2, 4, 1], "ascii") == WORKED_ASCII
    assert LibertyDecoder([2, 4, 1], "ascii").feed(WORKED_ASCII) == [
        LibertyRecord(1, ord("P"), 0, position=(16.082, -0.387, 0.713), euler=(3.051, 1.126, -0.674))
    ]


def test_encode_record_missing_field() -> None:
    with pytest.raises(ProtocolError, match="quaternion"):
        encode_record(LibertyRecord(1, position=(0.0, 0.0, 0.0)), [2, 7, 1])


# --------------------------------------------------------------------------- replies


def test_binary_replies_with_unknown_list() -> None:
    who = encode_reply(0, 0x16, 0, "Polhemus LIBERTY 16 stations\r\nfirmware 3.2\r\n")
    err = encode_reply(0, 0x0D, 1, "Invalid Command\r\n")
    stmap = encode_reply(0, 0x15, 0, struct.pack("<I", StationMap.from_int(0x00070007).to_int()))
    dec = LibertyDecoder(None)
    out = dec.feed(b"LIBERTY Ready!\r\n" + who + err + stmap)
    assert isinstance(out[0], Banner)
    replies = [r for r in out if isinstance(r, Reply)]
    assert len(replies) == 3
    assert replies[0].answers("^V") and is_liberty_identity(replies[0].text)
    assert replies[1].is_error and replies[1].text == "Invalid Command"
    sm = parse_station_map(replies[2])
    assert sm.detected == sm.active == frozenset({1, 2, 3})
    assert dec.skipped_bytes == 2  # the banner's CR LF


def test_ascii_replies_and_text() -> None:
    data = (
        b"LIBERTY Ready!\r\n"
        + encode_reply(0, 0x16, 0, "Polhemus LIBERTY", "ascii")
        + b"\r\nSerial 123\r\n"
        + encode_reply(0, 0x15, 0, "00030003", "ascii")
        + b"\r\n"
    )
    out = LibertyDecoder([2, 4, 1], "ascii").feed(data)
    assert isinstance(out[0], Banner)
    assert isinstance(out[1], Reply) and out[1].answers("^V") and out[1].text == "Polhemus LIBERTY"
    assert out[2] == TextLine("Serial 123")
    assert isinstance(out[3], Reply)
    assert parse_station_map(out[3]) == StationMap(frozenset({1, 2}), frozenset({1, 2}))


def test_station_map_bits() -> None:
    sm = StationMap.from_int((0b1011 << 16) | 0b0001)
    assert sm.detected == frozenset({1, 2, 4}) and sm.active == frozenset({1})
    assert StationMap.from_int(sm.to_int()) == sm


def test_describe_error() -> None:
    assert "XY" in describe_error(ord("c"))
    assert "compensation" in describe_error(ord("u"))
    assert "invalid command" in describe_error(1)
    assert describe_error(0) == "OK"


# --------------------------------------------------------------------------- traps

ITEMS = [2, 7, 8, 9, 11, 1]


def rec(i: int, station: int = 1) -> LibertyRecord:
    return LibertyRecord(
        station=station,
        command=ord("C"),
        error=0,
        position=(f32(i * 0.25), f32(-i), 2.0),
        quaternion=(1.0, 0.0, 0.0, 0.0),
        timestamp_ms=i * 4,
        frame=i,
        distortion=0,
    )


def test_trap_truncated_record_followed_by_next() -> None:
    a, b = encode_record(rec(1), ITEMS), encode_record(rec(2), ITEMS)
    for cut in range(1, len(a) - 2):
        dec = LibertyDecoder(ITEMS)
        out = dec.feed(a[:-cut] + b)
        assert records_of(out) == [rec(2)], cut
        assert dec.skipped_bytes == len(a) - cut


def test_trap_garbage_after_good_record_keeps_it() -> None:
    dec = LibertyDecoder(ITEMS)
    good = encode_record(rec(1), ITEMS)
    assert dec.feed(good + b"\x00LY\x07") == [rec(1)]  # decided without waiting for what follows
    assert dec.feed(b"zz" + good) == [rec(1)]
    assert dec.skipped_bytes == 6


def test_trap_ly_inside_float_payload() -> None:
    ly = struct.unpack("<f", b"\x00\x00LY")[0]  # a float whose bytes end with 'LY'
    ly2 = struct.unpack("<f", b"LY\x01C")[0]  # ... and one that looks like a header start
    r = LibertyRecord(
        station=2,
        command=ord("P"),
        error=0,
        position=(ly, ly2, ly),
        quaternion=(ly2, ly, ly2, ly),
        timestamp_ms=0x594C,
        frame=0x43014C59,
        distortion=0x594C,
    )
    data = encode_record(r, ITEMS)
    assert data.count(b"LY") >= 6
    dec = LibertyDecoder(ITEMS)
    assert dec.feed(b"LY" + data + data[:5] + data) == [r, r]
    assert dec.skipped_bytes == 7


def test_stray_text_and_echoes_in_binary_stream() -> None:
    good = encode_record(rec(3), ITEMS)
    stream = BANNER + b"\r\n" + good + b"O*,2,7,8,9,11,1\r" + b"P" + good + b"F1\rU1\r" + good
    dec = LibertyDecoder(ITEMS)
    out = [x for chunk in (stream[i : i + 7] for i in range(0, len(stream), 7)) for x in dec.feed(chunk)]
    assert records_of(out) == [rec(3)] * 3
    assert any(isinstance(x, Banner) for x in out)
    assert dec.skipped_bytes == 2 + 16 + 1 + 6


def test_stray_text_and_echoes_in_ascii_stream() -> None:
    items = [2, 4, 1]
    r = LibertyRecord(1, ord("P"), 0, position=(16.082, -0.387, 0.713), euler=(3.051, 1.126, -0.674))
    good = encode_record(r, items, "ascii")
    dec = LibertyDecoder(items, "ascii")
    out = dec.feed(BANNER + b"\r\n" + b"P" + good + b"O*,2,4,1\r" + good[:20] + good + good)
    assert records_of(out) == [r, r, r]
    assert TextLine("O*,2,4,1") in out and Banner() in out


# --------------------------------------------------------------------------- fuzz

values32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
uint32 = st.integers(0, 2**32 - 1)


@st.composite
def records(draw: st.DrawFn) -> LibertyRecord:
    return LibertyRecord(
        station=draw(st.integers(1, 16)),
        command=draw(st.sampled_from([ord("C"), ord("P")])),
        error=draw(st.sampled_from([0, 0, 0, ord("a"), ord("u")])),
        position=tuple(draw(st.lists(values32, min_size=3, max_size=3))),  # type: ignore[arg-type]
        quaternion=tuple(draw(st.lists(values32, min_size=4, max_size=4))),  # type: ignore[arg-type]
        timestamp_ms=draw(uint32),
        frame=draw(uint32),
        distortion=draw(st.integers(0, 2)),
    )


garbage = st.one_of(
    st.binary(min_size=1, max_size=30),
    st.sampled_from(
        [
            b"LY",
            b"L",
            b"LY\x01",
            b"LY\x01C\x00\x00",
            b"LIBERTY Ready!\r\n",
            b"P",
            b"O*,2,9,1\r",
            b"\x00\x00",
            b"LY\x00\x16\x00\x00\x05\x00",
        ]
    ),
)
fault = st.sampled_from(["none", "none", "garbage", "truncate", "delete"])


def tag_garbage(tag: bytes) -> st.SearchStrategy[bytes]:
    """Garbage, including starts of frames with this unit's tag."""
    return st.one_of(garbage, st.sampled_from([tag, tag[:1], tag + b"\x01", tag + b"\x01C\x00\x00"]))


@st.composite
def damaged_streams(
    draw: st.DrawFn, items: list[int], tag: bytes = b"LY"
) -> tuple[bytes, list[LibertyRecord]]:
    """A stream of records framed with `tag`, with faults, and the untouched records that must
    come out."""
    garbage = tag_garbage(tag)
    n = draw(st.integers(1, 40))
    out = bytearray()
    expected: list[LibertyRecord] = []
    previous_damaged = False
    for _ in range(n):
        r = draw(records())
        data = encode_record(r, items, tag=tag)
        # after a damaged record the next one starts directly (that is what trap 1 relies on);
        # truncated-then-garbage is indistinguishable from a record without a checksum
        f = "none" if previous_damaged else draw(fault)
        if f == "garbage":
            out += draw(garbage)
            f = "none"
        if f == "truncate":
            data = data[: draw(st.integers(1, len(data) - 1))]
        elif f == "delete":
            k = draw(st.integers(0, len(data) - 1))
            data = data[:k] + data[k + 1 :]
        out += data
        previous_damaged = f != "none"
        if not previous_damaged:
            expected.append(r)
    last = draw(records())
    out += encode_record(last, items, tag=tag)
    expected.append(last)
    if draw(st.booleans()):
        out += draw(garbage)
    return bytes(out), expected


def check_damaged_binary_stream(data: st.DataObject) -> None:
    items = data.draw(st.sampled_from([[2, 7, 8, 9, 11, 1], [2, 7, 8, 9, 11]]))
    tag = data.draw(st.sampled_from(sorted(FRAME_TAGS)))
    stream, expected = data.draw(damaged_streams(items, tag))
    cuts = data.draw(st.lists(st.integers(1, 64), min_size=1, max_size=20))
    # the whole family (before the tag is learned) or just the learned tag: the same recall
    dec = LibertyDecoder(items, tags=data.draw(st.sampled_from([None, (tag,)])))
    out: list[object] = []
    i = 0
    k = 0
    while i < len(stream):
        step = cuts[k % len(cuts)]
        out += dec.feed(stream[i : i + step])
        i += step
        k += 1
    out += dec.flush()
    assert records_of(out) == expected
    assert dec.skipped_bytes <= len(stream) - len(expected) * record_size(items)


@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_fuzz_damaged_binary_stream(data: st.DataObject) -> None:
    check_damaged_binary_stream(data)


@pytest.mark.slow
@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_fuzz_damaged_binary_stream_long(data: st.DataObject) -> None:
    check_damaged_binary_stream(data)


@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_fuzz_damaged_ascii_stream(data: st.DataObject) -> None:
    items = [2, 7, 9, 1]
    n = data.draw(st.integers(1, 25))
    stream = bytearray()
    expected = []
    for _ in range(n):
        r = LibertyRecord(
            station=data.draw(st.integers(1, 16)),
            command=ord("P"),
            error=data.draw(st.sampled_from([0, ord("a"), ord("u")])),
            position=tuple(
                data.draw(
                    st.lists(st.integers(-99999, 99999).map(lambda v: v / 1000), min_size=3, max_size=3)
                )
            ),  # type: ignore[arg-type]
            quaternion=tuple(
                data.draw(
                    st.lists(st.integers(-99999, 99999).map(lambda v: v / 100000), min_size=4, max_size=4)
                )
            ),  # type: ignore[arg-type]
            frame=data.draw(uint32),
        )
        line = encode_record(r, items, "ascii")
        f = data.draw(st.sampled_from(["none", "garbage", "truncate"]))
        if f == "garbage":
            stream += data.draw(st.text("xyzXYZ#!@ P", min_size=1, max_size=10)).encode()
        if f == "truncate":  # cutting only the LF leaves a whole record behind its CR
            line = line[: data.draw(st.integers(1, len(line) - 2))]
        else:
            expected.append(r)
        stream += line
    dec = LibertyDecoder(items, "ascii")
    out: list[object] = []
    step = data.draw(st.integers(1, 80))
    for i in range(0, len(stream), step):
        out += dec.feed(bytes(stream[i : i + step]))
    out += dec.flush()
    assert records_of(out) == expected


@settings(max_examples=60, deadline=None)
@given(
    blob=st.binary(max_size=600),
    fmt=st.sampled_from(["binary", "ascii"]),
    items=st.sampled_from([None, [2, 4, 1], [2, 7, 8, 9, 11, 1]]),
    step=st.integers(1, 50),
)
def test_decoder_never_raises_and_accounts_for_every_byte(
    blob: bytes, fmt: str, items: list[int] | None, step: int
) -> None:
    dec = LibertyDecoder(items, fmt)
    out = []
    for i in range(0, len(blob), step):
        out += dec.feed(blob[i : i + step])
    out += dec.flush()
    assert dec.pending == 0
    assert dec.skipped_bytes <= len(blob)
    if fmt == "binary":
        used = sum(record_size(items) for r in out if isinstance(r, LibertyRecord)) if items else 0
        used += sum(8 + len(r.body) for r in out if isinstance(r, Reply))
        used += sum(len(BANNER) for r in out if isinstance(r, Banner))
        assert used + dec.skipped_bytes == len(blob)


def test_data_record_with_unexpected_command_byte_is_kept() -> None:
    good = encode_record(rec(5), ITEMS)
    odd = good[:3] + b"\x00" + good[4:]  # command byte 0 instead of 'C'
    out = LibertyDecoder(ITEMS).feed(odd + good)
    assert [r.frame for r in records_of(out)] == [5, 5]
    assert records_of(out)[0].command == 0


def test_truncated_record_completed_by_garbage_is_rejected_by_its_crlf() -> None:
    a, b = encode_record(rec(1), ITEMS), encode_record(rec(2), ITEMS)
    for cut in range(1, 9):
        dec = LibertyDecoder(ITEMS)
        out = dec.feed(a[:-cut] + bytes(range(0x90, 0x90 + cut)) + b)  # garbage fills the gap
        assert records_of(out) == [rec(2)], cut


# --------------------------------------------------------------------------- section 7: the family


@pytest.mark.parametrize("tag", sorted(FRAME_TAGS))
def test_every_family_tag_decodes_and_is_learned(tag: bytes) -> None:
    frames = encode_record(rec(7), ITEMS, tag=tag) + encode_reply(0, 0x15, 0, b"\x07\x00\x07\x00", tag=tag)
    dec = LibertyDecoder(ITEMS)
    out = dec.feed(frames)
    assert records_of(out) == [rec(7)]
    assert [x.tag for x in out if isinstance(x, Reply)] == [tag]
    assert dec.tag == tag and dec.tags_seen == {tag: 2} and dec.skipped_bytes == 0


def test_a_decoder_told_its_tag_skips_other_tags() -> None:
    stream = encode_record(rec(1), ITEMS, tag=b"AP") + encode_record(rec(2), ITEMS)
    dec = LibertyDecoder(ITEMS, tags=(b"AP",))
    assert records_of(dec.feed(stream)) == [rec(1)]
    assert dec.skipped_bytes == record_size(ITEMS)
    with pytest.raises(ProtocolError, match="frame tag"):
        LibertyDecoder(ITEMS, tags=(b"XX",))
    with pytest.raises(ProtocolError, match="frame tag"):
        encode_record(rec(1), ITEMS, tag=b"ZZ")


def test_skipped_sample_holds_the_first_skipped_bytes() -> None:
    dec = LibertyDecoder(ITEMS)
    junk = bytes(range(0x80, 0x80 + 40))
    dec.feed(junk + encode_record(rec(3), ITEMS))
    assert dec.skipped_bytes == 40
    assert dec.take_skipped_sample() == junk[: LibertyDecoder.SKIP_SAMPLE]
    assert dec.take_skipped_sample() == b""


WHOAMI_MANUAL = (
    "Polhemus LIBERTY HST\r\n4 Stations\r\n\r\nBoot Loader Firmware Version 1.108\r\n"
    "Main Firmware Version 4.2.1\r\nDSP Firmware Version 2.003\r\n"
)


def test_whoami_ascii_and_binary_any_length() -> None:
    a = parse_whoami(WHOAMI_MANUAL.encode(), binary=False)
    assert (a.model, a.stations, a.sensor_count) == ("Polhemus LIBERTY HST", 4, None)
    assert a.firmware == (
        "Boot Loader Firmware Version 1.108",
        "Main Firmware Version 4.2.1",
        "DSP Firmware Version 2.003",
    )
    long_text = WHOAMI_MANUAL + "x" * 300 + "\r\n"  # firmware differs in length: never a fixed read
    b = parse_whoami(b"\x08\x00\x00" + long_text.encode(), binary=True)
    assert (b.model, b.stations, b.sensor_count, b.tracker_type) == ("Polhemus LIBERTY HST", 4, 8, 0)
    assert b.text.startswith("Polhemus") and b.is_liberty
    # no station line: the binary prefix gives the count; the name is matched in any case
    c = parse_whoami(b"\x03\x00\x00polhemus liberty\r\n", binary=True)
    assert (c.model, c.stations, c.is_liberty) == ("polhemus liberty", 3, True)
    assert not parse_whoami(b"Polhemus FASTRAK\r\n", binary=False).is_liberty


def test_tip_offset_answers() -> None:
    binary = Reply(2, ord("N"), 0, struct.pack("<3f", 6.40842, 0.01016, 0.0762))
    assert parse_tip_offset(binary) == pytest.approx((6.40842, 0.01016, 0.0762), abs=1e-6)
    ascii_ = Reply(2, ord("N"), 0, b"   2.523,   0.004,   0.030", "ascii")
    assert parse_tip_offset(ascii_) == pytest.approx((2.523, 0.004, 0.03))
    with pytest.raises(ProtocolError, match="three numbers"):
        parse_tip_offset(Reply(2, ord("N"), 0, b"oops", "ascii"))
    with pytest.raises(ProtocolError, match="12 bytes"):
        parse_tip_offset(Reply(2, ord("N"), 0, b"\x00" * 8))


def test_ascii_record_header_with_the_command_letter() -> None:
    items = [2, 1]
    dec = LibertyDecoder(items, "ascii")
    out = dec.feed(b"01P    1.000    2.000    3.000 \r\n02Pu   4.000    5.000    6.000 \r\n")
    got = records_of(out)
    assert [(r.station, r.error, r.position) for r in got] == [
        (1, 0, (1.0, 2.0, 3.0)),
        (2, ord("u"), (4.0, 5.0, 6.0)),
    ]


def test_ascii_direction_cosines_span_three_rows() -> None:
    items = [2, 6, 9, 1]
    r = LibertyRecord(
        station=4,
        position=(1.0, -2.0, 3.5),
        direction_cosines=(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0),
        frame=12,
    )
    data = encode_record(r, items, "ascii")
    assert data.count(b"\r\n") == 4
    dec = LibertyDecoder(items, "ascii")
    out: list[object] = []
    for i in range(len(data) * 2):  # byte by byte: a record split across reads and rows
        out += dec.feed((data * 2)[i : i + 1])
    assert records_of(out) == [r, r] and dec.skipped_bytes == 0
