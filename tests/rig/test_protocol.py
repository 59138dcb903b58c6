"""Protocol v1 and v2 line format: round trips and refusals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hallnb import InputError, ProtocolError
from hallnb.physics.mlx90393 import MLX90393Settings
from hallnb.rig.board.banner import Banner
from hallnb.rig.board.checksums import crc16, xor8, xor8_spans
from hallnb.rig.board.lines import UINT32, format_data_line, format_data_lines, parse_data_line
from hallnb.rig.board.reader import Frame, StreamReader
from hallnb.rig.board.spans import line_spans, parse_data_lines, parse_data_spans
from tests.streams import checksum, make_stream

SPEC_BANNER = (
    "# hallnb-fw 1 sensors=3 addr=0x0C,0x0D,0x0E gain=0 res=1 osr=0 filt=2 hallconf=0xC rate=90"
)


def test_banner_round_trip_matches_spec_text():
    b = Banner.parse(SPEC_BANNER + "\r\n")
    assert b.addresses == (0x0C, 0x0D, 0x0E)
    assert b.settings == MLX90393Settings(gain=0, res=1, osr=0, filt=2)
    assert b.rate == 90
    assert b.format() == SPEC_BANNER


def test_data_line_round_trip(rng):
    counts = rng.integers(-32768, 32768, size=(3, 3))
    line = format_data_line(4294967295, 123456, [0x00, 0x10, 0xFF], counts)
    assert line.endswith(b"\r\n")
    payload = line[1 : line.index(b"*")]
    assert int(line[-6:-2], 16) == checksum(payload) == crc16(payload)
    d = parse_data_line(line, n_sensors=3)
    assert d.seq == 4294967295 and d.t_us == 123456 and d.status == (0, 0x10, 0xFF)
    assert np.array_equal(d.counts, counts)


@pytest.mark.parametrize(
    ("line", "match"),
    [
        (b"$1,2,00,1,2,3*00", "checksum mismatch"),
        (b"1,2,00,1,2,3*00", "'\\$' first"),
        (b"$1,2,00,1,2*", "at the end"),
        (b"$1,2,00,1,2,3,4*" + f"{checksum(b'1,2,00,1,2,3,4', 1):02X}".encode(), "fields"),
        (b"$1,2,00,a,2,3*" + f"{checksum(b'1,2,00,a,2,3', 1):02X}".encode(), r"field 4 \(x1\)"),
        (b"$1,2,00,a,2,3*" + f"{checksum(b'1,2,00,a,2,3'):04X}".encode(), r"field 4 \(x1\)"),
        (b"$1,2,00,1,2,3*123", "2 \\(v1\\) or 4 \\(v2\\) uppercase hex digits"),
    ],
)
def test_bad_lines_are_refused(line, match):
    with pytest.raises(ProtocolError, match=match):
        parse_data_line(line)


def test_bad_banner():
    with pytest.raises(ProtocolError, match="missing field"):
        Banner.parse("# hallnb-fw 1 sensors=1 addr=0x0C")
    with pytest.raises(ProtocolError, match="starting"):
        Banner.parse(" " + SPEC_BANNER)  # the reader takes it as garbage, then the banner
    with pytest.raises(ProtocolError, match="expected protocol version 1 or 2"):
        Banner.parse(SPEC_BANNER.replace("fw 1", "fw 3"))
    with pytest.raises(ProtocolError, match="bad value"):
        Banner.parse(SPEC_BANNER.replace("filt=2", "filt=0"))


# --------------------------------------------------------------------------- one strict grammar
def with_cc(payload: bytes, version: int = 2) -> bytes:
    """``$payload*check`` with the check that the payload really has in ``version``."""
    return b"$" + payload + b"*" + f"{checksum(payload, version):0{2 * version}X}".encode()


GOOD_SENSOR = b",00,1,-2,3"


@pytest.mark.parametrize(
    "payload",
    [
        b"1,2,0a,1,-2,3" + GOOD_SENSOR * 2,  # lowercase status
        b"1,2,00, 1,-2,3" + GOOD_SENSOR * 2,  # a space
        b"1,2,00,+1,-2,3" + GOOD_SENSOR * 2,  # a plus sign
        b"1,2,00,1_0,-2,3" + GOOD_SENSOR * 2,  # an underscore
        b"1,2,00,1234567,-2,3" + GOOD_SENSOR * 2,  # 7 digits
        b"1,2,00,123456,-2,3" + GOOD_SENSOR * 2,  # 6 digits (counts are 16 bits)
        b"1,2,00,007,-2,3" + GOOD_SENSOR * 2,  # leading zeros in a count
        b"1,2,00,-0,-2,3" + GOOD_SENSOR * 2,  # minus zero
        b"01,2,00,1,-2,3" + GOOD_SENSOR * 2,  # leading zero in seq
        b"1,02,00,1,-2,3" + GOOD_SENSOR * 2,  # leading zero in t_us
        b"4294967296,2,00,1,-2,3" + GOOD_SENSOR * 2,  # seq past uint32
        b"12345678901,2,00,1,-2,3" + GOOD_SENSOR * 2,  # 11 digits
        b"1,2,0,1,-2,3" + GOOD_SENSOR * 2,  # one status digit
        b"1,2,000,1,-2,3" + GOOD_SENSOR * 2,  # three status digits
        b"1,2,00,1,-2,3,00,1,2" + GOOD_SENSOR,  # a count missing
        b"\xd9\xa3,2,00,1,-2,3" + GOOD_SENSOR * 2,  # a non-ASCII digit
    ],
)
@pytest.mark.parametrize("version", [1, 2])
def test_parse_data_line_refuses_what_the_reader_refuses(payload, version):
    line = with_cc(payload, version)
    with pytest.raises(ProtocolError, match="data line: "):
        parse_data_line(line, n_sensors=3, version=version)
    assert parse_data_lines([line], 3, version).ok.tolist() == [False]
    r = StreamReader()
    r.feed((Banner(version=version).format() + "\r\n").encode() + line + b"\r\n")
    assert r.counters.frames == 0 and r.counters.malformed == 1


def test_parse_data_line_names_the_field_and_what_it_expected():
    with pytest.raises(ProtocolError, match=r"field 4 \(x1\).*expected.*got b'\+1'"):
        parse_data_line(with_cc(b"1,2,00,+1,-2,3"))
    with pytest.raises(ProtocolError, match=r"field 1 \(seq\).*no leading zeros.*got b'01'"):
        parse_data_line(with_cc(b"01,2,00,1,-2,3"))
    with pytest.raises(ProtocolError, match=r"field 3 \(st1\).*uppercase hex.*got b'0a'"):
        parse_data_line(with_cc(b"1,2,0a,1,-2,3"))
    with pytest.raises(ProtocolError, match=r"checksum b'3f'.*uppercase hex"):
        parse_data_line(b"$1,2,00,1,-2,3*3f")


def test_a_leading_zero_seq_does_not_shadow_the_real_line():
    b = Banner()
    good = [format_data_line(i, 1000 * i, [0] * 3, [[i, 0, 0]] * 3) for i in range(3)]
    r = StreamReader()
    ev = r.feed(
        (b.format() + "\r\n").encode()
        + good[0]
        + with_cc(b"01,1000,00,9,9,9,00,9,9,9,00,9,9,9")
        + b"\r\n"
        + good[1]
        + good[2]
    )
    assert [e.raw_seq for e in ev if isinstance(e, Frame)] == [0, 1, 2]
    assert r.counters.seq_duplicates == 0 and r.counters.malformed == 1


# hypothesis: lines near the grammar, with their true checksum most of the time
_field_text = st.text(alphabet="0123456789ABCDEFabcdef+-_ .x*#", min_size=0, max_size=12)
_canonical = st.one_of(
    st.integers(0, 2**32 - 1).map(str),
    st.integers(-99999, 99999).map(str),
    st.integers(0, 255).map(lambda v: f"{v:02X}"),
)
_field = st.one_of(_canonical, _canonical, _canonical, _field_text)

GRAMMAR_EXAMPLES = 600


@settings(max_examples=GRAMMAR_EXAMPLES, deadline=None)
@given(
    fields=st.lists(_field, min_size=1, max_size=16),
    cc=st.one_of(
        st.none(),
        st.sampled_from([1, 2]),  # the true check in this version's form
        st.text(alphabet="0123456789ABCDEFabcdef", min_size=0, max_size=5),
    ),
    n_banner=st.sampled_from([1, 3]),
    version=st.sampled_from([1, 2]),
)
def test_parse_data_line_and_reader_accept_the_same_lines(fields, cc, n_banner, version):
    payload = ",".join(fields).encode("ascii")
    if cc is None or isinstance(cc, int):
        v = version if cc is None else cc
        cc = f"{checksum(payload, v):0{2 * v}X}"
    line = b"$" + payload + b"*" + cc.encode()
    banner = Banner(addresses=tuple(range(0x0C, 0x0C + n_banner)), version=version)
    r = StreamReader()
    got = [e for e in r.feed((banner.format() + "\r\n").encode() + line + b"\r\n")]
    frames = [e for e in got if isinstance(e, Frame)]
    batch = parse_data_lines([line], n_banner, version)
    try:
        d = parse_data_line(line, n_sensors=n_banner, version=version)
    except ProtocolError:
        assert frames == []
        assert r.counters.dropped_lines == 1
        assert batch.ok.tolist() == [False]
    else:
        assert batch.ok.tolist() == [True]
        assert (batch.seq[0], batch.t_us[0], tuple(batch.status[0])) == (d.seq, d.t_us, d.status)
        assert np.array_equal(batch.counts[0], d.counts)
        assert len(frames) == 1
        f = frames[0]
        assert (f.raw_seq, f.raw_t_us, f.status) == (d.seq, d.t_us, d.status)
        assert np.array_equal(f.counts, d.counts)
        assert format_data_line(d.seq, d.t_us, d.status, d.counts, version) == line + b"\r\n"


def test_format_data_line_refuses_counts_the_grammar_cannot_carry():
    with pytest.raises(ProtocolError, match="at most 5 digits"):
        format_data_line(1, 2, [0], [[100000, 0, 0]])


# --------------------------------------------------------------------------- strict banner
@pytest.mark.parametrize(
    ("text", "match"),
    [
        (SPEC_BANNER.replace("addr=0x0C", "addr=-0x0C"), "addr"),
        (SPEC_BANNER.replace("addr=0x0C", "addr=0x0c"), "addr"),
        (SPEC_BANNER.replace("addr=0x0C", "addr=0xC"), "addr"),
        (SPEC_BANNER.replace("addr=0x0C", "addr=0x80"), "7-bit"),
        (SPEC_BANNER.replace("rate=90", "rate=inf"), "rate"),
        (SPEC_BANNER.replace("rate=90", "rate=nan"), "rate"),
        (SPEC_BANNER.replace("rate=90", "rate=1e2"), "rate"),
        (SPEC_BANNER.replace("rate=90", "rate=-90"), "rate"),
        (SPEC_BANNER.replace("rate=90", "rate=0"), "rate"),
        (SPEC_BANNER.replace("rate=90", "rate=1" + "0" * 400), "rate"),
        (SPEC_BANNER.replace("sensors=3", "sensors=+3"), "sensors"),
        (SPEC_BANNER.replace("gain=0", "gain= 0"), "gain"),
        (SPEC_BANNER.replace("gain=0", "gain=0_0"), "gain"),
        (SPEC_BANNER.replace("hallconf=0xC", "hallconf=0xc"), "hallconf"),
        (SPEC_BANNER.replace("fw 1", "fw 01"), "version"),
        (SPEC_BANNER.replace("fw 1", "fw +1"), "version"),
        (SPEC_BANNER.replace(" gain", "  gain"), "single spaces"),
        (SPEC_BANNER + " ", "single spaces"),
        (SPEC_BANNER + " rate=91", "twice"),
        (SPEC_BANNER + " speed=3", "unknown field"),
        (SPEC_BANNER + "\t", "rate"),
    ],
)
def test_banner_grammar_is_strict(text, match):
    with pytest.raises(ProtocolError, match=match):
        Banner.parse(text)
    r = StreamReader()
    r.feed(text.encode() + b"\r\n")
    assert r.banner is None


@pytest.mark.parametrize("rate", [90.0, 45.5, 0.25, 1e-5, 2e6, 1 / 3])
def test_banner_format_round_trips_through_the_strict_grammar(rate):
    b = Banner(rate=rate)
    assert Banner.parse(b.format()) == b


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"addresses": (-12,)}, "7-bit"),
        ({"addresses": ()}, "at least one"),
        ({"rate": np.inf}, "rate"),
    ],
)
def test_banner_refuses_values_it_cannot_write(kw, match):
    with pytest.raises(InputError, match=match):
        Banner(**kw)


# --------------------------------------------------------------------------- protocol v2
def crc16_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE bit by bit, straight from its definition (the oracle)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def test_crc16_check_value_and_oracle(rng):
    assert crc16(b"123456789") == 0x29B1  # the catalogued check value
    assert crc16(b"") == 0xFFFF
    for n in (1, 2, 17, 90):
        data = rng.integers(0, 256, n).astype(np.uint8).tobytes()
        assert crc16(data) == crc16_bitwise(data)
    assert crc16(b"123456789") == 0x29B1 and xor8(b"123456789") == 0x31


def test_v2_data_line_round_trip(rng):
    counts = rng.integers(-32768, 32768, size=(3, 3))
    line = format_data_line(4294967295, 123456, [0x00, 0x10, 0xFF], counts, version=2)
    star = line.index(b"*")
    assert line[star + 1 : -2] == f"{crc16_bitwise(line[1:star]):04X}".encode()
    assert line == format_data_line(4294967295, 123456, [0x00, 0x10, 0xFF], counts)  # default
    for version in (2, None):
        d = parse_data_line(line, n_sensors=3, version=version)
        assert (d.seq, d.t_us, d.status) == (4294967295, 123456, (0, 0x10, 0xFF))
        assert np.array_equal(d.counts, counts)


def test_each_version_reads_only_its_own_checksum_form():
    v1 = format_data_line(7, 8, [0], [[1, -2, 3]], version=1)
    v2 = format_data_line(7, 8, [0], [[1, -2, 3]], version=2)
    assert v1.rstrip()[-3:-2] == b"*" and v2.rstrip()[-5:-4] == b"*"
    assert parse_data_line(v1, version=1).seq == parse_data_line(v1).seq == 7
    assert parse_data_line(v2, version=2).seq == parse_data_line(v2).seq == 7
    with pytest.raises(ProtocolError, match=r"'\*' and 4 uppercase hex digits \(protocol v2\)"):
        parse_data_line(v1, version=2)
    with pytest.raises(ProtocolError, match=r"'\*' and 2 uppercase hex digits \(protocol v1\)"):
        parse_data_line(v2, version=1)
    with pytest.raises(ProtocolError, match=r"CRC-16 checksum mismatch \(line says 0000"):
        parse_data_line(v2[: v2.index(b"*")] + b"*0000", version=2)
    with pytest.raises(ProtocolError, match="expected protocol version 1 or 2, got 3"):
        parse_data_line(v2, version=3)


def test_banner_carries_the_version():
    v2 = SPEC_BANNER.replace("fw 1", "fw 2")
    assert Banner.parse(SPEC_BANNER).version == 1
    assert Banner.parse(v2).version == 2 and Banner.parse(v2).format() == v2
    assert Banner().version == 2 and Banner().format().startswith("# hallnb-fw 2 ")
    with pytest.raises(ProtocolError, match="banner: expected protocol version 1 or 2, got 3"):
        Banner.parse(SPEC_BANNER.replace("fw 1", "fw 3"))
    with pytest.raises(InputError, match="banner version: expected protocol version 1 or 2, got 0"):
        Banner(version=0)


# --------------------------------------------------------------------------- one parser, two forms
def parse_batch(texts: list[bytes], n_sensors: int, version: int):
    """:func:`parse_data_spans` over ``texts`` laid end to end (any bytes inside a text,
    line ends included, stripped as :func:`parse_data_line` strips them)."""
    texts = [t.rstrip(b"\r\n") for t in texts]
    lens = np.array([len(t) for t in texts], dtype=np.int64)
    ends = np.cumsum(lens)
    arr = np.frombuffer(b"".join(texts) + b"\n", dtype=np.uint8)
    return parse_data_spans(arr, ends - lens, ends, n_sensors, version)


def assert_batch_equals_loop(texts: list[bytes], n_sensors: int, version: int) -> np.ndarray:
    """The batch parser accepts exactly the lines :func:`parse_data_line` accepts, with the
    same values; returns the ``ok`` mask."""
    got = parse_batch(texts, n_sensors, version)
    ref = []
    for t in texts:
        try:
            ref.append(parse_data_line(t, n_sensors, version))
        except ProtocolError:
            ref.append(None)
    assert got.ok.tolist() == [r is not None for r in ref]
    good = [r for r in ref if r is not None]
    assert got.seq.tolist() == [r.seq for r in good]
    assert got.t_us.tolist() == [r.t_us for r in good]
    assert [tuple(st) for st in got.status.tolist()] == [r.status for r in good]
    want = np.array([r.counts for r in good], dtype=np.int64).reshape(-1, n_sensors, 3)
    assert got.counts.dtype == np.int64 and np.array_equal(got.counts, want)
    return got.ok


def damaged(line: bytes, version: int) -> list[bytes]:
    """Damaged forms of a data line (CRLF included): each byte replaced by characters
    near the grammar, cut at every place, each byte deleted, neighbours swapped; each
    once as it is (the check mostly disagrees) and once with the check made right again
    (so the grammar alone decides)."""
    body = line.rstrip(b"\r\n")
    star = body.rindex(b"*")
    out = []
    for k in range(len(body)):
        for ch in b"0-a,*$ 9F":
            if body[k] != ch:
                out.append(body[:k] + bytes([ch]) + body[k + 1 :])
        out.append(body[:k])
        out.append(body[:k] + body[k + 1 :])
        out.append(body[:k] + body[k + 1 : k + 2] + body[k : k + 1] + body[k + 2 :])
    fixed = []
    for d in out:
        s = d.rfind(b"*")
        payload = d[1:s] if d[:1] == b"$" and s > 0 else d[1:star]
        fixed.append(with_cc(payload, version))
    return out + fixed


@pytest.mark.parametrize("version", [1, 2])
def test_batch_parser_equals_the_line_parser_on_intact_and_damaged_lines(rng, version):
    banner = Banner(version=version)
    s = make_stream(rng, 6, banner, seq0=UINT32 - 3, t0=UINT32 - 20_000)  # both wrap
    s.status[:] = [0x00, 0x10, 0xFF]
    lines = [
        format_data_line(s.seq[i], s.t_us[i], s.status[i], s.counts[i], version) for i in range(6)
    ]
    assert assert_batch_equals_loop(lines, 3, version).all()
    texts = [t for ln in lines[:2] for t in damaged(ln, version)]
    texts += [
        with_cc(b"4294967296,0,00,1,2,3" + GOOD_SENSOR * 2, version),  # seq past uint32
        with_cc(b"0,4294967296,00,1,2,3" + GOOD_SENSOR * 2, version),  # t_us past uint32
        with_cc(b"9999999999,0,00,1,2,3" + GOOD_SENSOR * 2, version),
        with_cc(b"0,0,00,99999,-99999,0" + GOOD_SENSOR * 2, version),  # the widest counts
        with_cc(b"0,0,00,1,2,3" + GOOD_SENSOR, version),  # two sensors
        with_cc(b"0,0,00,1,2,3" + GOOD_SENSOR * 3, version),  # four sensors
        with_cc(b"0,0,00,1,2,3" + GOOD_SENSOR * 2, 3 - version),  # the other version
        format_data_line(5, 6, [0x10], [[0, 0, 0]], version),  # one sensor
        b"",
        b"$",
        b"$*",
        b"*" + lines[0],
    ]
    ok = assert_batch_equals_loop(texts, 3, version)
    assert 0 < ok.sum() < len(ok)  # both outcomes occur
    assert_batch_equals_loop(texts, 1, version)  # under a one-sensor banner
    assert_batch_equals_loop(texts, 4, version)


@pytest.mark.parametrize("version", [1, 2])
def test_batch_parser_equals_the_line_parser(rng, version):
    banner = Banner(version=version)
    lines = make_stream(rng, 30, banner).lines
    other = make_stream(rng, 3, Banner(version=3 - version)).lines
    lines[7] = lines[7].replace(b"*", b"x")
    lines[9] = lines[9][:-4] + b"ZZ\r\n"
    lines[11] = lines[11][:-3] + (b"0" if lines[11][-3:-2] != b"0" else b"1") + b"\r\n"
    lines[13] = other[2]  # the other version's form
    lines[15] = lines[15][:1] + lines[15][2:3] + lines[15][1:2] + lines[15][3:]  # a swap
    seq, _, _, counts, ok = parse_data_lines(lines, 3, version)
    # XOR-8 cannot see the swap, CRC-16 can
    assert not ok[13] and not ok[11] and ok[15] == (version == 1) and ok.sum() == 25 + ok[15]
    assert ok.tolist() == assert_batch_equals_loop(lines, 3, version).tolist()
    good = [parse_data_line(ln, 3, version) for ln, o in zip(lines, ok) if o]
    assert np.array_equal(seq, [r.seq for r in good])
    assert np.array_equal(counts, np.stack([r.counts for r in good]))
    with pytest.raises(InputError, match="newline"):
        parse_data_lines([lines[0] + lines[1]], 3, version)
    with pytest.raises(InputError, match="expected protocol version 1 or 2, got 3"):
        parse_data_lines(lines, 3, 3)
    empty = parse_data_lines([], 3, version)
    assert empty.counts.shape == (0, 3, 3) and empty.ok.shape == (0,)


def test_xor_of_many_spans_equals_the_xor_of_each(rng):
    data = rng.integers(0, 256, 400).astype(np.uint8)
    ps = np.array([0, 0, 5, 17, 17, 100, 399, 250], dtype=np.int64)
    pe = np.array([0, 9, 17, 17, 90, 180, 400, 260], dtype=np.int64)  # empty, touching, last
    want_xor = [xor8(data[a:b].tobytes()) for a, b in zip(ps, pe)]
    assert xor8_spans(data, ps, pe).tolist() == want_xor
    ps, pe = np.array([0, 10, 30]), np.array([10, 25, 31])  # the reduceat path
    assert xor8_spans(data, ps, pe).tolist() == [xor8(data[a:b].tobytes()) for a, b in zip(ps, pe)]
    assert xor8_spans(data, ps[:0], pe[:0]).shape == (0,)


def test_line_spans_split_at_lf_and_drop_one_cr():
    arr, starts, ends = line_spans(b"ab\r\ncd\n\r\n\re\r\r\nf")
    got = [arr[a:b].tobytes() for a, b in zip(starts, ends)]
    assert got == [b"ab", b"cd", b"", b"\re\r", b"f"]
    arr, starts, ends = line_spans(b"")
    assert starts.tolist() == [0] and ends.tolist() == [0]


# --------------------------------------------------------------------------- one formatter
def format_by_hand(seq, t_us, status, counts, version) -> bytes:
    """The line written field by field from docs/protocol.md, with the bit-wise CRC."""
    fields = [str(int(seq) % UINT32), str(int(t_us) % UINT32)]
    for sb, (x, y, z) in zip(status, counts):
        fields += [f"{int(sb) & 0xFF:02X}", str(int(x)), str(int(y)), str(int(z))]
    payload = ",".join(fields).encode()
    check = crc16_bitwise(payload) if version == 2 else xor8(payload)
    return b"$" + payload + b"*" + f"{check:0{2 * version}X}".encode() + b"\r\n"


@pytest.mark.parametrize("version", [1, 2])
@pytest.mark.parametrize("n_sensors", [1, 3])
def test_format_data_lines_round_trips_and_equals_the_line_by_hand(rng, version, n_sensors):
    n = 64
    seq = rng.integers(0, 2**33, n)  # past uint32 too: written modulo 2**32
    t_us = rng.integers(0, 2**33, n)
    status = rng.integers(0, 512, (n, n_sensors))  # written modulo 256
    counts = rng.integers(-99999, 100000, (n, n_sensors, 3))
    counts[0] = 0
    counts[1] = [-99999, 99999, -1]
    lines = format_data_lines(seq, t_us, status, counts, version)
    assert len(lines) == n
    for i in range(n):
        want = format_by_hand(seq[i], t_us[i], status[i], counts[i], version)
        assert lines[i] == want
        assert format_data_line(seq[i], t_us[i], status[i], counts[i], version) == want
        assert (
            format_data_line(
                int(seq[i]), int(t_us[i]), status[i].tolist(), counts[i].tolist(), version
            )
            == want
        )
    back = parse_data_lines(lines, n_sensors, version)
    assert back.ok.all()
    assert np.array_equal(back.seq, seq % UINT32) and np.array_equal(back.t_us, t_us % UINT32)
    assert np.array_equal(back.status, status & 0xFF) and np.array_equal(back.counts, counts)
    assert format_data_lines(seq[:5], t_us[:5], status[:5], counts[:5], version) == lines[:5]
    if version == 2:
        assert lines == format_data_lines(seq, t_us, status, counts)  # the default
    assert format_data_lines(seq[:0], t_us[:0], status[:0], counts[:0], version) == []


def test_format_data_lines_refuses_what_the_grammar_cannot_carry():
    z = np.zeros((2, 3), dtype=np.int64)
    c = np.zeros((2, 3, 3), dtype=np.int64)
    with pytest.raises(ProtocolError, match="expected protocol version 1 or 2, got 3"):
        format_data_lines([1, 2], [1, 2], z, c, 3)
    with pytest.raises(ProtocolError, match=r"expected counts of shape \(2, 3, 3\)"):
        format_data_lines([1, 2], [1, 2], z, c[:, :2])
    with pytest.raises(ProtocolError, match=r"status of shape \(T, n_sensors\)"):
        format_data_lines([1, 2, 3], [1, 2], z, c)
    c[1, 2, 0] = -100000
    with pytest.raises(ProtocolError, match="at most 5 digits, got 100000"):
        format_data_lines([1, 2], [1, 2], z, c)
    with pytest.raises(ProtocolError, match="2 status bytes for 1 sensors"):
        format_data_line(1, 2, [0, 0], [[1, 2, 3]])


@pytest.mark.parametrize("version", [1, 2])
def test_batch_parser_in_blocks_equals_the_batch_parser_at_once(monkeypatch, rng, version):
    """parse_data_spans parses many lines in blocks of _SPAN_BLOCK: any block size gives the
    same result, blocks that end inside runs of damaged lines included."""
    import hallnb.rig.board.spans as spans

    lines = make_stream(rng, 60, Banner(version=version)).lines
    texts = [t for ln in lines[:3] for t in damaged(ln, version)][::7] + lines
    texts = [texts[i] for i in rng.permutation(len(texts))]
    whole = parse_batch(texts, 3, version)
    assert 0 < whole.ok.sum() < len(texts)
    for block in (1, 2, 7, 64):
        monkeypatch.setattr(spans, "_SPAN_BLOCK", block)
        got = parse_batch(texts, 3, version)
        for a, b in zip(got, whole):
            assert a.dtype == b.dtype and np.array_equal(a, b)
