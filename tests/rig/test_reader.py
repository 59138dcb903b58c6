"""StreamReader and read_capture: exact round trips, every fault counted, fuzzing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hallnb import InputError, ProtocolError
from hallnb.physics.mlx90393 import MLX90393Settings
from hallnb.rig.board.banner import Banner
from hallnb.rig.board.capture import _Batches, _Block, _read_capture_by_line, read_capture
from hallnb.rig.board.checksums import crc16
from hallnb.rig.board.lines import UINT32, format_data_line, parse_data_line
from hallnb.rig.board.reader import MAX_LINE, BannerEvent, Diagnostic, Frame, StreamReader
from hallnb.rig.sim import make_device, parse_faults, simulate_take
from tests.conftest import ROUND_OFF
from tests.rig.test_protocol import assert_batch_equals_loop
from tests.streams import checksum, make_stream

BANNERS = [
    Banner(),
    Banner(addresses=(0x0C,), settings=MLX90393Settings(gain=7, res=0, osr=2, filt=0), rate=100),
    Banner(
        addresses=(0x0C, 0x0D, 0x0E, 0x0F),
        settings=MLX90393Settings(gain=3, res=(2, 3, 1), osr=1, filt=5),
        rate=45.5,
    ),
]


def frames_of(events):
    return [e for e in events if isinstance(e, Frame)]


def feed_chunked(reader, data, rng, max_chunk=97):
    events = []
    i = 0
    while i < len(data):
        k = int(rng.integers(1, max_chunk + 1))
        events += reader.feed(data[i : i + k])
        i += k
    return events + reader.flush()


@pytest.mark.parametrize("banner", BANNERS, ids=["default", "one-sensor", "four-mixed-res"])
def test_round_trip_exact_counts_and_tesla(rng, banner):
    s = make_stream(rng, 500, banner, seq0=UINT32 - 200, t0=UINT32 - 1_000_000)
    r = StreamReader()
    frames = frames_of(feed_chunked(r, s.bytes(), rng))
    assert len(frames) == 500 and r.counters.frames == 500
    counts = np.stack([f.counts for f in frames])
    assert np.array_equal(counts, s.counts)
    assert np.array_equal([f.status for f in frames], s.status)
    # tesla: the model's own conversion (an independent call path)
    assert np.array_equal(np.stack([f.B for f in frames]), banner.settings.counts_to_tesla(counts))
    # unwrapped: strictly +1 and +period despite both uint32 wraps
    assert np.array_equal(np.diff([f.seq for f in frames]), np.ones(499))
    assert np.array_equal(np.diff([f.t_us for f in frames]), np.full(499, 11_111))
    assert frames[0].seq == UINT32 - 200 and frames[-1].seq == UINT32 + 299
    assert r.counters.seq_wraps == 1 and r.counters.t_wraps == 1
    assert r.counters.dropped_lines == 0 and r.counters.seq_gaps == 0
    err = (s.status & 0x10) != 0
    assert r.counters.error_bits == list(err.sum(axis=0))
    assert r.counters.error_frames == int(err.any(axis=1).sum())


def test_read_capture_matches_stream_and_dataframe(tmp_path, rng):
    s = make_stream(rng, 300)
    path = tmp_path / "serial.log"
    path.write_bytes(b"\x00\xffgarbage\r\n" + s.bytes() + b"! i2c addr=0x0D err=2\r\n")
    cap = read_capture(path)
    assert cap.banner == s.banner and cap.banners == (s.banner,)
    assert np.array_equal(cap.counts, s.counts) and np.array_equal(cap.status, s.status)
    assert np.array_equal(cap.B, s.banner.settings.counts_to_tesla(s.counts))
    assert np.array_equal(cap.seq, s.seq)
    assert np.allclose(cap.t_board_s, s.t_us * 1e-6, rtol=0, atol=ROUND_OFF)
    assert cap.diagnostics == ("i2c addr=0x0D err=2",)
    assert cap.counters.garbage_bytes_before_banner == len(b"\x00\xffgarbage")
    df = cap.to_dataframe()
    assert len(df) == 300 and list(df.columns[:4]) == ["segment", "seq", "t_board_s", "st1"]
    assert np.array_equal(df["cz3"], s.counts[:, 2, 2])
    assert np.array_equal(df["Bx1"], cap.B[:, 0, 0])
    assert cap.error.shape == (300, 3)
    with pytest.raises(ValueError, match="read-only"):
        cap.counts[0, 0, 0] = 1


def test_read_capture_errors_name_the_file(tmp_path):
    with pytest.raises(ProtocolError, match=r"nope\.log: no such file"):
        read_capture(tmp_path / "nope.log")
    p = tmp_path / "serial.log"
    p.write_bytes(b"hello\r\n" + format_data_line(1, 2, [0], [[1, 2, 3]]))
    with pytest.raises(ProtocolError, match=r"serial\.log: no protocol banner"):
        read_capture(p)


def test_every_fault_is_counted(rng):
    b = Banner()
    bl = (b.format() + "\r\n").encode()
    good = [format_data_line(i, 1000 * i, [0, 0, 0], [[i, -i, 7]] * 3) for i in range(10)]
    one = format_data_line(3, 3, [0], [[1, 2, 3]])
    bad_cc = good[4][:-4] + (b"00" if good[4][-4:-2] != b"00" else b"11") + b"\r\n"
    stream = (
        format_data_line(99, 99, [0, 0, 0], [[0, 0, 0]] * 3)  # data before banner
        + b"\xfe\xfe"
        + bl
        + good[0]
        + good[1]
        + good[1]  # duplicate
        + good[3]  # gap of 1
        + bad_cc
        + one  # wrong sensor count
        + b"! i2c error addr=0x0D\r\n"
        + b"$1,2,zz*00\r\n"  # malformed
        + good[6]
        + format_data_line(7, 7000, [0x10, 0, 0x10], [[0, 0, 0]] * 3)
        + (b"# hallnb-fw 1 sensors=2 addr=0x0C\r\n")  # bad banner
        + b"junk"
        + good[8][:-2]  # glued garbage, then LF-only / CR-only endings
        + b"\n"
        + good[9][:-2]
        + b"\r"
    )
    r = StreamReader()
    ev = r.feed(stream) + r.flush()
    c = r.counters
    assert [f.raw_seq for f in frames_of(ev)] == [0, 1, 3, 6, 7, 8, 9]
    assert c.data_before_banner == 1 and c.garbage_bytes_before_banner == 2
    assert c.seq_duplicates == 1 and c.seq_gaps == 2 and c.seq_missing == 1 + 2
    assert c.bad_checksum == 1 and c.wrong_sensor_count == 1 and c.malformed == 1
    assert c.bad_banner == 1 and c.garbage_bytes == 4
    assert c.diagnostics == 1 and c.error_frames == 1 and c.error_bits == [1, 0, 1]
    assert [e.text for e in ev if isinstance(e, Diagnostic)] == ["i2c error addr=0x0D"]
    assert c.dropped_lines == 1 + 1 + 1 + 1 + 1 + 1


def test_reset_new_banner_and_unannounced_reset(rng):
    s1 = make_stream(rng, 20, BANNERS[0], seq0=500)
    s2 = make_stream(rng, 20, BANNERS[2], seq0=0)
    s3_lines = make_stream(rng, 5, BANNERS[2], seq0=0).lines  # reset, banner lost
    r = StreamReader()
    ev = feed_chunked(r, s1.bytes() + s2.bytes() + b"".join(s3_lines), rng)
    banners = [e for e in ev if isinstance(e, BannerEvent)]
    assert [b.reset for b in banners] == [False, True]
    fr = frames_of(ev)
    assert [f.segment for f in fr] == [0] * 20 + [1] * 20 + [2] * 5
    assert fr[25].counts.shape == (4, 3)
    assert np.array_equal(fr[25].B, BANNERS[2].settings.counts_to_tesla(s2.counts[5]))
    c = r.counters
    assert c.resets == 2 and c.resets_unannounced == 1 and c.seq_backwards == 1
    assert len(c.error_bits) == 4


def test_read_capture_mixed_sensor_counts(tmp_path, rng):
    s1 = make_stream(rng, 10, BANNERS[1])
    s2 = make_stream(rng, 10, BANNERS[0])
    p = tmp_path / "serial.log"
    p.write_bytes(s1.bytes() + s2.bytes())
    cap = read_capture(p)
    assert cap.counts.shape == (20, 3, 3) and cap.n_sensors == 3
    assert np.array_equal(cap.counts[:10, 0], s1.counts[:, 0])
    assert np.all(cap.counts[:10, 1:] == 0) and np.all(np.isnan(cap.B[:10, 1:]))
    assert np.array_equal(cap.B[10:], BANNERS[0].settings.counts_to_tesla(s2.counts))
    assert np.array_equal(cap.segment, [0] * 10 + [1] * 10)


def test_micros_wrap_and_time_backwards():
    r = StreamReader()
    lines = [(Banner().format() + "\r\n").encode()]
    ts = [UINT32 - 5000, UINT32 - 1, 3, 11_114, 9_000]
    lines += [format_data_line(i, t, [0] * 3, [[0, 0, 0]] * 3) for i, t in enumerate(ts)]
    fr = frames_of(r.feed(b"".join(lines)))
    assert [f.t_us - ts[0] for f in fr] == [0, 4999, 5003, 16114, 14000]
    assert r.counters.t_wraps == 1 and r.counters.t_backwards == 1


def test_overlong_line_without_end_is_bounded(rng):
    s = make_stream(rng, 3)
    r = StreamReader()
    ev = r.feed(s.banner_line + b"x" * (3 * MAX_LINE)) + r.feed(b"".join(s.lines))
    assert len(r._buf) <= MAX_LINE
    assert len(frames_of(ev)) == 3 and r.counters.garbage_bytes == 3 * MAX_LINE


# --------------------------------------------------------------------------- fuzzing
FUZZ_EXAMPLES = 400
noise_byte = st.sampled_from([0x00, 0xFF, 0x0D, 0x0A, 0x24, 0x2A, 0x2C, 0x30, 0x39, 0x41, 0x2D])
garbage = st.binary(min_size=1, max_size=30) | st.lists(noise_byte, min_size=1, max_size=5).map(
    bytes
)
# per line: (kind, position fraction, payload)
op = st.tuples(
    st.sampled_from(["none", "none", "none", "flip", "truncate", "garbage", "noise"]),
    st.floats(0, 1),
    garbage,
)


@settings(
    max_examples=FUZZ_EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(
    ops=st.lists(op, min_size=1, max_size=40),
    seed=st.integers(0, 2**32 - 1),
    pre=garbage,
    banner_i=st.integers(0, len(BANNERS) - 1),
    max_chunk=st.integers(1, 300),
)
def test_fuzz_never_raises_and_recovers_every_intact_line(ops, seed, pre, banner_i, max_chunk):
    rng = np.random.default_rng(seed)
    s = make_stream(rng, len(ops), BANNERS[banner_i], seq0=int(rng.integers(0, UINT32)))
    out = [pre, s.banner_line]
    intact = []
    for i, ((kind, frac, junk), line) in enumerate(zip(ops, s.lines)):
        k = int(frac * (len(line) - 1))
        if kind == "flip":
            old = line[k]
            line = line[:k] + bytes([(old + 1 + junk[0] % 255) % 256]) + line[k + 1 :]
        elif kind == "truncate":
            line = line[:k]
        elif kind == "noise":
            line = line[:k] + junk + line[k:]
        elif kind == "garbage":
            line = junk + line
        if kind in ("none", "garbage"):
            intact.append(i)
        out.append(line)
    r = StreamReader()
    frames = frames_of(feed_chunked(r, b"".join(out), rng, max_chunk))
    got = {(f.raw_seq, f.raw_t_us, f.status, f.counts.tobytes()) for f in frames}
    want = {
        (int(s.seq[i]), int(s.t_us[i]), tuple(s.status[i]), s.counts[i].astype(np.int64).tobytes())
        for i in intact
    }
    assert want <= got
    # anything else accepted came from a damaged line (XOR-8 cannot see every change)
    assert len(got - want) <= len(ops) - len(intact)
    assert r.counters.frames == len(frames)


ARBITRARY_EXAMPLES = 200


@settings(max_examples=ARBITRARY_EXAMPLES, deadline=None)
@given(chunks=st.lists(st.binary(max_size=200), max_size=20), with_banner=st.booleans())
def test_fuzz_arbitrary_bytes_never_raise(chunks, with_banner):
    r = StreamReader()
    head = (Banner().format() + "\r\n").encode() if with_banner else b""
    r.feed(head)
    for ch in chunks:
        r.feed(ch)
    r.flush()
    assert r.counters.bytes == len(head) + sum(map(len, chunks))
    assert r.counters.banners == int(with_banner)
    assert r.counters.frames <= r.counters.lines


def test_checksum_detects_single_byte_change():
    line = format_data_line(12, 34, [0], [[1, -2, 3]])
    payload = line[1 : line.index(b"*")]
    for k in range(len(payload)):
        changed = payload[:k] + bytes([payload[k] ^ 0x01]) + payload[k + 1 :]
        assert checksum(changed) != checksum(payload)


def test_docs_example_parses_as_described():
    """The example block of docs/protocol.md reads as its annotations say."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()
    block = text.split("## Example")[1].split("```")[1]
    lines = [ln.split("  <-")[0].rstrip() for ln in block.strip().splitlines()]
    lines[0] = "\x00\xfe boot"
    r = StreamReader()
    ev = r.feed("\r\n".join(lines).encode("latin-1") + b"\r\n")
    assert [f.raw_seq for f in frames_of(ev)] == [0, 1, 3]
    c = r.counters
    assert c.dropped_lines == 0 and c.garbage_bytes_before_banner == len("\x00\xfe boot")
    assert c.error_frames == 1 and c.seq_missing == 1 and c.diagnostics == 1


def test_banner_or_diagnostic_that_lost_its_line_end(rng):
    s = make_stream(rng, 3)
    stream = s.banner_line[:-2] + s.lines[0] + b"! i2c addr=0x0C op=RM err=2" + s.lines[1]
    stream += b"xx" + s.lines[2]
    r = StreamReader()
    ev = r.feed(stream) + r.flush()
    assert isinstance(ev[0], BannerEvent) and ev[0].banner == s.banner
    assert [f.raw_seq for f in frames_of(ev)] == [0, 1, 2]
    assert [e.text for e in ev if isinstance(e, Diagnostic)] == ["i2c addr=0x0C op=RM err=2"]
    assert r.counters.garbage_bytes == 2 and r.counters.data_before_banner == 0


def test_feed_refuses_text_but_takes_bytearray():
    r = StreamReader()
    with pytest.raises(InputError, match="expected bytes, got str"):
        r.feed("# hallnb-fw 1")
    assert isinstance(r.feed(bytearray((Banner().format() + "\r\n").encode()))[0], BannerEvent)


def test_data_line_that_lost_its_line_end_before_a_reset_banner(rng):
    s1 = make_stream(rng, 4, BANNERS[0], seq0=10)
    s2 = make_stream(rng, 3, BANNERS[1], seq0=0)
    cut = s1.lines[2][:20]  # a line cut short by the reset
    stream = (
        s1.bytes()[: -len(s1.lines[3]) - len(s1.lines[2])]
        + cut  # its tail and line end lost
        + s1.lines[3][:-2]  # intact, line end lost just before the banner
        + s2.bytes()
    )
    r = StreamReader()
    ev = feed_chunked(r, stream, rng)
    fr = frames_of(ev)
    assert [(f.segment, f.raw_seq) for f in fr] == [(0, 10), (0, 11), (0, 13)] + [
        (1, i) for i in range(3)
    ]
    assert np.array_equal(fr[2].counts, s1.counts[3])
    c = r.counters
    assert c.resets == 1 and c.seq_gaps == 1 and c.seq_missing == 1
    assert c.garbage_bytes == len(cut) and c.malformed == 0 and c.dropped_lines == 0


def test_damaged_line_before_a_banner_is_counted(rng):
    s = make_stream(rng, 3)
    bad = s.lines[2][:-4] + (b"00" if s.lines[2][-4:-2] != b"00" else b"11")
    cut = s.lines[2][:25]
    for tail, counter in ((bad, "bad_checksum"), (cut, "malformed")):
        r = StreamReader()
        ev = r.feed(s.banner_line + b"".join(s.lines[:2]) + tail + s.bytes())
        assert [f.raw_seq for f in frames_of(ev)] == [0, 1, 0, 1, 2]
        assert getattr(r.counters, counter) == 1 and r.counters.dropped_lines == 1
        assert r.counters.garbage_bytes == 0 and r.counters.resets == 1


# --------------------------------------------------------------------------- seeded fuzz run
#: The seeded fuzz run and what it measured (docs/protocol.md, "Fuzz tests of the reader").
SEEDED_FUZZ_SEED = 20240501
SEEDED_FUZZ_CASES = 8000
#: The kinds of damage, in the order ``damage`` draws them (an equal share each).
DAMAGE_KINDS = (
    "byte changed",
    "line cut",
    "noise inserted",
    "1-8 bytes deleted",
    "neighbours swapped",
    "two equal bytes lost",
    "two bytes reordered",
    "same bit flipped in two bytes",
)
#: Damaged lines drawn of each kind (the same for both versions: one seed).
SEEDED_FUZZ_KIND_CASES = {
    "byte changed": 1006,
    "line cut": 1028,
    "noise inserted": 965,
    "1-8 bytes deleted": 1009,
    "neighbours swapped": 996,
    "two equal bytes lost": 984,
    "two bytes reordered": 1044,
    "same bit flipped in two bytes": 968,
}
#: Damaged lines accepted, per protocol version and kind (measured; docs/protocol.md).
SEEDED_FUZZ_ACCEPTED = {
    1: {
        "1-8 bytes deleted": 10,
        "neighbours swapped": 635,
        "two equal bytes lost": 566,
        "two bytes reordered": 596,
        "same bit flipped in two bytes": 173,
    },
    2: {},
}
#: Intact lines the reader lost: an accepted damaged line took their seq (a duplicate).
SEEDED_FUZZ_INTACT_LOST = {1: 2, 2: 0}
NOISE = np.array([0x00, 0xFF, 0x0D, 0x0A, 0x24, 0x2A, 0x2C, 0x30, 0x39, 0x41, 0x2D], np.uint8)


def damage(line: bytes, rng: np.random.Generator) -> tuple[str, bytes]:
    """One random change to a data line (CRLF included) and its kind (:data:`DAMAGE_KINDS`):
    a byte changed, the line cut, noise inserted, bytes deleted, two neighbours swapped,
    and, inside the payload, two equal bytes lost, two bytes far apart swapped, or the
    same bit flipped in two bytes (the last four keep an XOR-8 checksum)."""
    body = line[:-2]
    star = body.rindex(b"*")
    k = int(rng.integers(0, len(body) - 1))
    kind = int(rng.integers(len(DAMAGE_KINDS)))
    name = DAMAGE_KINDS[kind]
    if kind == 0:
        new = (body[k] + int(rng.integers(1, 256))) % 256
        return name, body[:k] + bytes([new]) + body[k + 1 :] + b"\r\n"
    if kind == 1:
        return name, body[:k] + (b"\r\n" if rng.random() < 0.5 else b"")
    if kind == 2:  # inside the line (garbage in front of it costs nothing)
        junk = bytes(rng.choice(NOISE, size=int(rng.integers(1, 6))))
        return name, body[: k + 1] + junk + body[k + 1 :] + b"\r\n"
    if kind == 3:
        return name, body[:k] + body[k + int(rng.integers(1, 9)) :] + b"\r\n"
    b = bytearray(body)
    while True:  # two positions in the payload (between '$' and '*')
        i, j = sorted(int(v) for v in rng.integers(1, star, size=2))
        if kind == 4:
            j = i + 1
            if j < star and b[i] != b[j]:
                break
        elif kind == 5:
            if i != j and b[i] == b[j]:
                break
        elif kind == 6:
            if j > i + 1 and b[i] != b[j]:
                break
        elif i != j:
            break
    if kind in (4, 6):
        b[i], b[j] = b[j], b[i]
    elif kind == 5:
        del b[j], b[i]
    else:
        bit = 1 << int(rng.integers(8))
        b[i] ^= bit
        b[j] ^= bit
    return name, bytes(b) + b"\r\n"


def seeded_fuzz_run(seed: int, n: int, version: int) -> dict:
    """``n`` damaged data lines of protocol ``version``, each between two intact ones,
    through parse_data_line and the reader; returns what they accepted and refused, in
    all and per kind of damage."""
    rng = np.random.default_rng(seed)
    b = BANNERS[0]
    banner = Banner(addresses=b.addresses, settings=b.settings, rate=b.rate, version=version)
    s = make_stream(rng, 2 * n + 1, banner)
    refused = accepted = 0
    cases = dict.fromkeys(DAMAGE_KINDS, 0)
    kinds_accepted = dict.fromkeys(DAMAGE_KINDS, 0)
    out = [s.banner_line, s.lines[0]]
    damaged = []
    for i in range(n):
        kind, bad = damage(s.lines[2 * i + 1], rng)
        damaged.append(bad)
        cases[kind] += 1
        try:
            parse_data_line(bad, n_sensors=3, version=version)
            accepted += 1
            kinds_accepted[kind] += 1
        except ProtocolError:
            refused += 1
        out += [bad, s.lines[2 * i + 2]]
    batch_ok = assert_batch_equals_loop(damaged, 3, version)  # the vectorised parser agrees
    r = StreamReader()
    frames = frames_of(feed_chunked(r, b"".join(out), rng))
    key = lambda q, t, st, c: (int(q), int(t), tuple(map(int, st)), np.asarray(c).tobytes())  # noqa: E731
    intact = {key(s.seq[i], s.t_us[i], s.status[i], s.counts[i]) for i in range(0, 2 * n + 1, 2)}
    got = [key(f.raw_seq, f.raw_t_us, f.status, f.counts) for f in frames]
    return {
        "cases": n,
        "batch_accepted": int(batch_ok.sum()),
        "refused": refused,
        "accepted": accepted,
        "intact_lost": len(intact - set(got)),
        "reader_accepted_damaged": sum(1 for g in got if g not in intact),
        "kind_cases": cases,
        "kind_accepted": {k: v for k, v in kinds_accepted.items() if v},
    }


@pytest.mark.parametrize("version", [1, 2])
def test_seeded_fuzz_run_measures_what_the_docs_say(version):
    got = seeded_fuzz_run(SEEDED_FUZZ_SEED, SEEDED_FUZZ_CASES, version)
    assert got["refused"] + got["accepted"] == SEEDED_FUZZ_CASES
    assert got["batch_accepted"] == got["accepted"]
    # one grammar for both; an accepted damaged line can still be dropped as a duplicate,
    # or take the seq of the intact line after it
    assert got["reader_accepted_damaged"] <= got["accepted"]
    assert got["intact_lost"] == SEEDED_FUZZ_INTACT_LOST[version] <= got["accepted"]
    if got["accepted"] == 0:
        assert got["reader_accepted_damaged"] == 0
    assert got["kind_cases"] == SEEDED_FUZZ_KIND_CASES
    assert got["kind_accepted"] == SEEDED_FUZZ_ACCEPTED[version]


def test_docs_fuzz_table_matches_the_tests():
    """docs/protocol.md keeps the fuzz tests' case counts and the seeded run's measured
    counts; a change in either shows here."""
    from pathlib import Path

    from tests.rig.test_protocol import GRAMMAR_EXAMPLES

    text = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()
    section = text.split("## Fuzz tests of the reader")[1].split("\n## ")[0]
    table = next(b for b in section.split("\n\n") if b.startswith("| test |"))
    rows = {}
    for line in table.splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0].strip("`").split("::")[-1]] = cells
    want = {
        "test_fuzz_never_raises_and_recovers_every_intact_line": FUZZ_EXAMPLES,
        "test_fuzz_arbitrary_bytes_never_raise": ARBITRARY_EXAMPLES,
        "test_parse_data_line_and_reader_accept_the_same_lines": GRAMMAR_EXAMPLES,
        "test_seeded_fuzz_run_measures_what_the_docs_say": SEEDED_FUZZ_CASES,
        "test_random_corruptions_keep_the_check_at_its_rate": RANDOM_CORRUPTIONS,
        "test_fuzz_batch_reader_equals_the_line_reader": BATCH_EXAMPLES,
        "test_fuzz_batch_reader_equals_the_line_reader_on_arbitrary_bytes": ARBITRARY_EXAMPLES,
    }
    assert set(rows) == set(want)
    for name, n in want.items():
        assert rows[name][1].startswith(f"{n:,} "), (name, rows[name][1])
    row = rows["test_seeded_fuzz_run_measures_what_the_docs_say"]
    assert f"seed {SEEDED_FUZZ_SEED}" in row[1]
    for v in (1, 2):
        acc = sum(SEEDED_FUZZ_ACCEPTED[v].values())
        assert f"v{v}: {SEEDED_FUZZ_CASES - acc:,} refused, {acc:,} accepted" in row[3]
        assert f"{SEEDED_FUZZ_INTACT_LOST[v]} intact lost" in row[3]
    row = rows["test_random_corruptions_keep_the_check_at_its_rate"]
    assert f"seed {RANDOM_CORRUPTIONS_SEED}" in row[1]
    assert f"v1: {RANDOM_CORRUPTIONS_KEPT[1]:,} kept" in row[3]
    assert f"v2: {RANDOM_CORRUPTIONS_KEPT[2]:,} kept" in row[3]
    # the table of damage kinds, v1 and v2 side by side
    kinds = next(b for b in section.split("\n\n") if b.startswith("| damage |"))
    got = {}
    for line in kinds.splitlines()[2:]:
        cells = [c.strip().strip("*") for c in line.strip("|").split("|")]
        got[cells[0]] = tuple(int(c.replace(",", "")) for c in cells[1:4])
    want = {
        k: (n, SEEDED_FUZZ_ACCEPTED[1].get(k, 0), SEEDED_FUZZ_ACCEPTED[2].get(k, 0))
        for k, n in SEEDED_FUZZ_KIND_CASES.items()
    }
    want["all"] = tuple(sum(w[i] for w in want.values()) for i in range(3))
    assert got == want


# --------------------------------------------------------------------------- v1 and v2
def test_v1_capture_and_the_same_samples_as_v2_read_the_same(tmp_path, rng):
    b2 = BANNERS[2]
    b1 = Banner(addresses=b2.addresses, settings=b2.settings, rate=b2.rate, version=1)
    s = make_stream(rng, 200, b2)
    v1 = b1.format().encode() + b"\r\n"
    v1 += b"".join(
        format_data_line(s.seq[i], s.t_us[i], s.status[i], s.counts[i], version=1)
        for i in range(200)
    )
    assert v1 != s.bytes() and s.lines[0].rstrip()[-5:-4] == b"*"
    (tmp_path / "v1.log").write_bytes(v1)
    (tmp_path / "v2.log").write_bytes(s.bytes())
    c1, c2 = read_capture(tmp_path / "v1.log"), read_capture(tmp_path / "v2.log")
    assert c1.banner.version == 1 and c2.banner.version == 2
    assert c1.n_frames == c2.n_frames == 200
    for name in ("seq", "t_us", "t_board_s", "counts", "B", "status", "segment"):
        assert np.array_equal(getattr(c1, name), getattr(c2, name)), name
    assert np.array_equal(c2.counts, s.counts)
    assert c1.counters.as_dict() == {**c2.counters.as_dict(), "bytes": c1.counters.bytes}


def test_the_latest_banner_sets_the_version(rng):
    b1 = Banner(version=1)
    one = [format_data_line(i, 10 * i, [0] * 3, [[i, 2, 3]] * 3, version=1) for i in range(4)]
    two = [format_data_line(i, 10 * i, [0] * 3, [[i, 2, 3]] * 3, version=2) for i in range(4)]
    stream = (
        (b1.format() + "\r\n").encode()
        + one[0]
        + two[1]  # a v2 line under a v1 banner: malformed
        + one[2]
        + (Banner().format() + "\r\n").encode()  # reset into v2
        + two[0]
        + one[1]  # a v1 line under a v2 banner: malformed
        + two[2]
        + two[3][:-6]
        + b"0000\r\n"  # a wrong CRC
    )
    r = StreamReader()
    ev = feed_chunked(r, stream, rng, 11)
    assert [(f.segment, f.raw_seq) for f in frames_of(ev)] == [(0, 0), (0, 2), (1, 0), (1, 2)]
    assert [b.version for b in r.banners] == [1, 2]
    c = r.counters
    assert c.malformed == 2 and c.bad_checksum == 1 and c.dropped_lines == 3


def test_before_any_banner_a_line_is_judged_by_its_own_check(rng):
    good = [format_data_line(i, i, [0], [[1, 2, 3]], version=v) for v in (1, 2) for i in (0, 1)]
    bad = [ln[:-3] + (b"0" if ln[-3:-2] != b"0" else b"1") + b"\r\n" for ln in good[::2]]
    r = StreamReader()
    r.feed(b"".join(good + bad))
    c = r.counters
    assert c.data_before_banner == 4 and c.frames == 0
    assert c.garbage_bytes_before_banner == sum(len(ln) - 2 for ln in bad)


# --------------------------------------------------------------------------- the checks' rate
#: Random corruptions of data line payloads (seeded), and how many kept the line's check.
RANDOM_CORRUPTIONS = 1 << 20
RANDOM_CORRUPTIONS_SEED = 20240502
RANDOM_CORRUPTIONS_KEPT = {1: 3941, 2: 14}


def _crc16_rows(rows: np.ndarray) -> np.ndarray:
    """CRC-16/CCITT-FALSE of each row of uint8 ``rows`` (a table over the byte values)."""
    table = np.arange(256, dtype=np.int64) << 8
    for _ in range(8):
        table = np.where(table & 0x8000, (table << 1) ^ 0x1021, table << 1) & 0xFFFF
    crc = np.full(rows.shape[0], 0xFFFF, dtype=np.int64)
    for j in range(rows.shape[1]):
        crc = ((crc << 8) & 0xFFFF) ^ table[(crc >> 8) ^ rows[:, j]]
    return crc


def random_corruptions(seed: int, n: int) -> dict[int, int]:
    """``n`` payloads of random data lines, each with 2-8 of its bytes replaced by random
    values (at least one of them changed); returns per protocol version how many still
    have the check of the intact payload."""
    rng = np.random.default_rng(seed)
    kept = {1: 0, 2: 0}
    block, width = 1 << 16, 60
    lines = make_stream(rng, 4096, BANNERS[0]).lines
    payloads = np.zeros((len(lines), width), dtype=np.uint8)
    for i, ln in enumerate(lines):
        p = ln[1 : ln.index(b"*")][:width]
        payloads[i, : len(p)] = np.frombuffer(p, np.uint8)  # zero-padded: one length
    for a in range(0, n, block):
        m = min(block, n - a)
        rows = payloads[rng.integers(0, len(lines), size=m)]
        bad = rows.copy()
        k = rng.integers(2, 9, size=m)
        for j in range(8):
            pos = rng.integers(0, width, size=m)
            val = rng.integers(0, 256, size=m).astype(np.uint8)
            sel = j < k
            bad[np.flatnonzero(sel), pos[sel]] = val[sel]
        changed = (bad != rows).any(axis=1)
        xor_kept = np.bitwise_xor.reduce(bad, axis=1) == np.bitwise_xor.reduce(rows, axis=1)
        crc_kept = _crc16_rows(bad) == _crc16_rows(rows)
        kept[1] += int((xor_kept & changed).sum())
        kept[2] += int((crc_kept & changed).sum())
        if a == 0:  # the table-driven CRC is the protocol's
            assert all(_crc16_rows(rows[:50])[i] == crc16(rows[i].tobytes()) for i in range(50))
    return kept


def test_random_corruptions_keep_the_check_at_its_rate():
    kept = random_corruptions(RANDOM_CORRUPTIONS_SEED, RANDOM_CORRUPTIONS)
    assert kept == RANDOM_CORRUPTIONS_KEPT
    for version, bits in ((1, 8), (2, 16)):  # about 2**-bits, within 4 standard deviations
        mean = RANDOM_CORRUPTIONS / 2**bits
        assert abs(kept[version] - mean) < 4 * mean**0.5, (version, kept[version], mean)


# --------------------------------------------------------------------------- batch vs per-line
def assert_same_capture(got, want) -> None:
    """Two Captures are the same, byte for byte: every array (dtype, shape, bytes, read-only),
    the banners, the diagnostics and every counter."""
    assert got.path == want.path and got.banners == want.banners
    for name in ("seq", "t_board_s", "t_us", "counts", "B", "status", "segment"):
        a, b = getattr(got, name), getattr(want, name)
        assert (a.dtype, a.shape) == (b.dtype, b.shape), name
        assert a.tobytes() == b.tobytes(), name
        assert not a.flags.writeable, name
    assert got.diagnostics == want.diagnostics
    assert got.counters.as_dict() == want.counters.as_dict()


def both_readers(path, chunk_size: int = 1 << 22):
    """read_capture and the per-line reader it replaced (every line through the
    StreamReader): the same Capture, or the same error. Returns the Capture (or None)."""
    try:
        want = _read_capture_by_line(path, chunk_size=chunk_size)
    except ProtocolError as exc:
        with pytest.raises(ProtocolError) as got:
            read_capture(path, chunk_size=chunk_size)
        assert str(got.value) == str(exc)
        return None
    got = read_capture(path, chunk_size=chunk_size)
    assert_same_capture(got, want)
    return got


def batched_frames(data: bytes) -> int:
    """Frames the batch path unwrapped as arrays (not line by line) for ``data``."""
    parts = _Batches(StreamReader(), data, 1 << 22).read()
    return sum(p.seq.size for p in parts if isinstance(p, _Block))


SIM_FAULTS = [
    "none",
    "",  # the default: garbage before the banner
    "corrupt:0.05,drop:0.05,diag:0.02,garbage:64,error:0.05,stall:4/2",
    "corrupt:0.3,drop:0.3,diag:0.1",
]


@pytest.mark.parametrize("faults", SIM_FAULTS, ids=["none", "default", "mixed", "heavy"])
@pytest.mark.parametrize("protocol", [1, 2])
def test_batch_reader_equals_the_line_reader_on_simulated_takes(tmp_path, faults, protocol):
    rng = np.random.default_rng([protocol, len(faults)])
    takes = [
        simulate_take(
            make_device(n_seg, 0), "train", 12.0, 3 + n_seg, parse_faults(faults), protocol=protocol
        ).serial
        for n_seg in (1, 3)
    ]
    one, three = takes
    cut = int(rng.integers(len(three) // 3, len(three)))
    streams = {
        "take": three,
        "reset": three + three,  # a second banner, the same settings
        "other sensors": one + three + one,  # resets to 1, 3 and 1 sensors
        "torn before a reset": three[:cut] + three,
        "cut at the end": three[:cut],
        "LF only": three.replace(b"\r\n", b"\n"),
        "CR only": three.replace(b"\r\n", b"\r"),
    }
    totals = dict.fromkeys(["frames", "bad_checksum", "malformed", "diagnostics", "resets"], 0)
    for data in streams.values():
        path = tmp_path / "serial.log"
        path.write_bytes(data)
        for chunk in (1 << 22, 4096, 257):
            cap = both_readers(path, chunk)
        for k in totals:
            totals[k] += getattr(cap.counters, k)
    assert totals["frames"] > 0 and totals["resets"] > 0
    if "0.3" not in faults:  # most intact lines come in runs: the batch path reads them
        (tmp_path / "serial.log").write_bytes(three)
        assert batched_frames(three) > 0.5 * read_capture(tmp_path / "serial.log").n_frames
    if faults.startswith("corrupt"):  # the faults reach the state machine
        assert totals["bad_checksum"] > 0 and totals["malformed"] > 0
        assert totals["diagnostics"] > 0


@pytest.mark.parametrize("version", [1, 2])
def test_batch_reader_equals_the_line_reader_on_the_seeded_damage_run(tmp_path, version):
    """The stream of :func:`seeded_fuzz_run` (every other line damaged), read both ways."""
    rng = np.random.default_rng(SEEDED_FUZZ_SEED)
    b = BANNERS[0]
    banner = Banner(addresses=b.addresses, settings=b.settings, rate=b.rate, version=version)
    n = SEEDED_FUZZ_CASES
    s = make_stream(rng, 2 * n + 1, banner)
    out = [s.banner_line, s.lines[0]]
    for i in range(n):
        out += [damage(s.lines[2 * i + 1], rng)[1], s.lines[2 * i + 2]]
    # the intact lines in runs too: 50 lines, then the damaged ones, then duplicates
    out += [b"".join(s.lines[:50]), *out[2:400], s.lines[398] * 3]
    path = tmp_path / "serial.log"
    path.write_bytes(b"".join(out))
    cap = both_readers(path)
    assert cap.counters.malformed + cap.counters.bad_checksum > n // 2
    assert cap.counters.seq_backwards > 0 and cap.counters.seq_duplicates > 0


def swapped(line: bytes, delim: bytes, version: int = 2) -> bytes:
    """A data line whose third comma is ``delim``, with the check made right again."""
    body = line[1 : line.rindex(b"*")]
    i = [k for k, c in enumerate(body) if c == ord(",")][2]
    body = body[:i] + delim + body[i + 1 :]
    return b"$" + body + b"*" + f"{checksum(body, version):0{2 * version}X}".encode() + b"\r\n"


def test_batch_reader_equals_the_line_reader_on_edge_streams(tmp_path, rng):
    b1 = BANNERS[1]
    s = make_stream(rng, 40, seq0=UINT32 - 20, t0=UINT32 - 200_000)  # both wrap
    lines = list(s.lines)
    dup = [*lines[:12], lines[11], lines[11], *lines[12:]]  # duplicates inside a run
    back = lines[:15] + lines[3:40]  # seq goes backwards: an unannounced reset
    t_back = [
        format_data_line(i, t, [0] * 3, [[1, 2, 3]] * 3)
        for i, t in enumerate([50_000 * k for k in range(12)] + [10, 20] + [700_000] * 12)
    ]
    many = Banner(addresses=tuple(i % 0x80 for i in range(230)), settings=MLX90393Settings(res=0))
    wide = make_stream(rng, 12, many)  # data lines longer than MAX_LINE
    assert len(wide.lines[0]) > MAX_LINE
    streams = [
        s.bytes(),
        s.banner_line + b"".join(dup),
        s.banner_line + b"".join(back),
        s.banner_line + b"".join(t_back),
        wide.bytes() + s.bytes(),
        b"".join(lines[:5]) + s.bytes(),  # data before any banner
        s.bytes() + make_stream(rng, 30, b1).bytes() + b"".join(lines[:20]),
        s.banner_line + b"x" * (3 * MAX_LINE) + b"".join(lines),  # over-long garbage
        s.banner_line + b"".join(lines[:20]) + b"$" + b"7" * (2 * MAX_LINE) + b"".join(lines),
        s.banner_line + b"".join(lines[:20]) + (b"#" * 5000) + s.banner_line[:-2] + lines[20],
        s.banner_line + b"".join(ln[:-2] + b"\n\r\n" for ln in lines),
        s.banner_line + b"".join(lines)[:-2],  # the last line without its line end
        s.banner_line,  # a banner and no data
        s.banner_line + b"".join(lines[:20]) + swapped(lines[20], b"$") + b"".join(lines[21:]),
        s.banner_line + b"".join(lines[:20]) + swapped(lines[20], b"*") + b"".join(lines[21:]),
    ]
    for data in streams:
        path = tmp_path / "serial.log"
        path.write_bytes(data)
        for chunk in (1 << 22, MAX_LINE, 1000, 97):
            both_readers(path, chunk)


BATCH_EXAMPLES = 200
stream_op = st.tuples(
    st.sampled_from(
        ["none"] * 6
        + ["flip", "truncate", "garbage", "noise", "dup", "back", "reset", "diag", "long", "crlf"]
        + ["delim"]
    ),
    st.floats(0, 1),
    garbage,
)


@settings(
    max_examples=BATCH_EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(
    ops=st.lists(stream_op, min_size=1, max_size=60),
    seed=st.integers(0, 2**32 - 1),
    pre=garbage,
    banner_i=st.integers(0, len(BANNERS) - 1),
    chunk=st.sampled_from([1 << 22, 4096, 300, 17]),
)
def test_fuzz_batch_reader_equals_the_line_reader(tmp_path, ops, seed, pre, banner_i, chunk):
    rng = np.random.default_rng(seed)
    s = make_stream(rng, len(ops), BANNERS[banner_i], seq0=int(rng.integers(0, UINT32)))
    out = [pre, s.banner_line]
    for (kind, frac, junk), line in zip(ops, s.lines):
        k = int(frac * (len(line) - 1))
        if kind == "flip":
            line = line[:k] + bytes([(line[k] + 1 + junk[0] % 255) % 256]) + line[k + 1 :]
        elif kind == "truncate":
            line = line[:k]
        elif kind == "noise":
            line = line[:k] + junk + line[k:]
        elif kind == "garbage":
            line = junk + line
        elif kind == "dup":
            line = line + line
        elif kind == "back":
            line = s.lines[0] + line
        elif kind == "reset":
            line = BANNERS[int(frac * 2.99)].format().encode() + b"\r\n" + line
        elif kind == "diag":
            line = b"! i2c addr=0x0D op=RM err=2\r\n" + line
        elif kind == "long":
            line = junk * (MAX_LINE // len(junk) + 1) + line
        elif kind == "crlf":
            line = line[:-2] + junk[:1] * 3
        elif kind == "delim":  # a comma becomes "$" or "*", the check made right again
            body = line[1 : line.rindex(b"*")]
            commas = [i for i, c in enumerate(body) if c == ord(",")]
            i = commas[int(frac * (len(commas) - 1))]
            body = body[:i] + (b"$" if junk[0] % 2 else b"*") + body[i + 1 :]
            v = s.banner.version
            line = b"$" + body + b"*" + f"{checksum(body, v):0{2 * v}X}".encode() + b"\r\n"
        out.append(line)
    path = tmp_path / "serial.log"
    path.write_bytes(b"".join(out))
    both_readers(path, chunk)


@settings(
    max_examples=ARBITRARY_EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=st.binary(max_size=3000), with_banner=st.booleans())
def test_fuzz_batch_reader_equals_the_line_reader_on_arbitrary_bytes(tmp_path, data, with_banner):
    head = (Banner().format() + "\r\n").encode() if with_banner else b""
    path = tmp_path / "serial.log"
    path.write_bytes(head + data)
    both_readers(path, 64)
