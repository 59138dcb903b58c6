// hallnb serial protocol v1: banner and data lines, XOR checksum, MLX90393 register words.
//
// Plain C++ (C++11, no Arduino, no heap, no printf): the sketch hallnb_fw.ino uses it on the
// board, and tests/test_firmware.py compiles it on the host against a small shim and checks
// that hallnb's reader parses the output exactly. docs/protocol.md describes the format.
#ifndef HALLNB_PROTOCOL_V1_H
#define HALLNB_PROTOCOL_V1_H

#include <stddef.h>
#include <stdint.h>

namespace hallnb {

const uint8_t PROTOCOL_VERSION = 1;
const uint8_t STATUS_ERROR = 0x10;  // MLX90393 status byte, bit 4

// MLX90393 commands (datasheet; SPEC section 4).
const uint8_t CMD_SM = 0x30, CMD_RM = 0x40, CMD_RR = 0x50, CMD_WR = 0x60;
const uint8_t CMD_EX = 0x80, CMD_RT = 0xF0;
const uint8_t AXES_XYZ = 0x0E;  // z=8, y=4, x=2 (no temperature)

// Measurement settings (registers 0x00 and 0x02).
struct Settings {
  uint8_t gain;      // GAIN_SEL 0..7
  uint8_t res[3];    // RES_X, RES_Y, RES_Z 0..3
  uint8_t osr;       // OSR 0..3
  uint8_t filt;      // DIG_FILT 0..7
  uint8_t hallconf;  // 0xC
};

// A legal combination: ranges, HALLCONF 0xC, and not DIG_FILT 0-1 with OSR 0-1.
inline bool settings_legal(const Settings& s) {
  if (s.gain > 7 || s.osr > 3 || s.filt > 7 || s.hallconf != 0xC) return false;
  for (int i = 0; i < 3; ++i)
    if (s.res[i] > 3) return false;
  return !(s.filt <= 1 && s.osr <= 1);
}

// Register 0x00: HALLCONF[3:0], GAIN_SEL[6:4]; other bits kept from `old`.
inline uint16_t reg0_word(uint16_t old, const Settings& s) {
  return (uint16_t)((old & ~0x007Fu) | ((s.gain & 7u) << 4) | (s.hallconf & 0xFu));
}

// Register 0x02: OSR[1:0], DIG_FILT[4:2], RES_X[6:5], RES_Y[8:7], RES_Z[10:9]; others kept.
inline uint16_t reg2_word(uint16_t old, const Settings& s) {
  return (uint16_t)((old & ~0x07FFu) | (s.osr & 3u) | ((s.filt & 7u) << 2) |
                    ((s.res[0] & 3u) << 5) | ((s.res[1] & 3u) << 7) | ((s.res[2] & 3u) << 9));
}

// Signed counts after the RES offset: RES 0/1 int16, RES 2 uint16 - 0x8000, RES 3 - 0x4000.
inline int32_t counts_from_raw(uint16_t raw, uint8_t res) {
  if (res <= 1) return (int32_t)(int16_t)raw;
  if (res == 2) return (int32_t)raw - 0x8000;
  return (int32_t)raw - 0x4000;
}

// Conversion time of one x, y, z measurement in microseconds:
// 3 * (67 + 64 * 2^OSR * (2 + 2^DIG_FILT)).
inline uint32_t conversion_time_us(const Settings& s) {
  return 3ul * (67ul + 64ul * (1ul << s.osr) * (2ul + (1ul << s.filt)));
}

// XOR of n bytes.
inline uint8_t xor_checksum(const char* p, size_t n) {
  uint8_t c = 0;
  for (size_t i = 0; i < n; ++i) c ^= (uint8_t)p[i];
  return c;
}

// A bounded text builder over a caller's buffer; `ok` turns false on overflow.
class LineBuilder {
 public:
  LineBuilder(char* buf, size_t cap) : buf_(buf), cap_(cap), len_(0), ok_(cap > 0) {}
  void put(char c) {
    if (len_ + 1 < cap_) buf_[len_++] = c; else ok_ = false;
  }
  void str(const char* s) { while (*s) put(*s++); }
  // Decimal digits by subtracting powers of ten: no 32-bit division, which costs an AVR
  // about 40 us per digit (the emulated board's timing, firmware/README.md).
  void u32(uint32_t v) {
    static const uint32_t P10[9] = {1000000000ul, 100000000ul, 10000000ul, 1000000ul,
                                    100000ul,     10000ul,     1000ul,     100ul, 10ul};
    bool started = false;
    for (int i = 0; i < 9; ++i) {
      char d = '0';
      while (v >= P10[i]) { v -= P10[i]; ++d; }
      if (d != '0' || started) { put(d); started = true; }
    }
    put((char)('0' + v));
  }
  void i32(int32_t v) {
    if (v < 0) { put('-'); u32((uint32_t)(-(int64_t)v)); } else { u32((uint32_t)v); }
  }
  void hex2(uint8_t v) {
    static const char H[] = "0123456789ABCDEF";
    put(H[v >> 4]);
    put(H[v & 0xF]);
  }
  size_t len() const { return len_; }
  bool ok() const { return ok_; }
  const char* data() const { return buf_; }
  // Terminates the text; returns its length, or 0 if it did not fit.
  size_t finish() {
    if (!ok_) { len_ = 0; if (cap_) buf_[0] = 0; return 0; }
    buf_[len_] = 0;
    return len_;
  }

 private:
  char* buf_;
  size_t cap_, len_;
  bool ok_;
};

// The banner, CRLF included:
// "# hallnb-fw 1 sensors=3 addr=0x0C,0x0D,0x0E gain=0 res=1 osr=0 filt=2 hallconf=0xC rate=90"
// (res as "x:y:z" when the axes differ). Returns the length, or 0 if `cap` is too small.
inline size_t format_banner(char* buf, size_t cap, uint8_t n, const uint8_t* addr,
                            const Settings& s, uint16_t rate_hz) {
  LineBuilder b(buf, cap);
  b.str("# hallnb-fw ");
  b.u32(PROTOCOL_VERSION);
  b.str(" sensors=");
  b.u32(n);
  b.str(" addr=");
  for (uint8_t i = 0; i < n; ++i) {
    if (i) b.put(',');
    b.str("0x");
    b.hex2(addr[i]);
  }
  b.str(" gain=");
  b.u32(s.gain);
  b.str(" res=");
  if (s.res[0] == s.res[1] && s.res[1] == s.res[2]) {
    b.u32(s.res[0]);
  } else {
    b.u32(s.res[0]); b.put(':'); b.u32(s.res[1]); b.put(':'); b.u32(s.res[2]);
  }
  b.str(" osr=");
  b.u32(s.osr);
  b.str(" filt=");
  b.u32(s.filt);
  b.str(" hallconf=0x");
  static const char H[] = "0123456789ABCDEF";
  b.put(H[s.hallconf & 0xF]);
  b.str(" rate=");
  b.u32(rate_hz);
  b.str("\r\n");
  return b.finish();
}

// "$<seq>,<t_us>,<st1>,<x1>,<y1>,<z1>,..." into `b`: the part of a data line before the
// check, the same in protocol v1 and v2 (protocol_v2.h).
inline void put_payload(LineBuilder& b, uint32_t seq, uint32_t t_us, uint8_t n,
                        const uint8_t* status, const int32_t* counts) {
  b.put('$');
  b.u32(seq);
  b.put(',');
  b.u32(t_us);
  for (uint8_t i = 0; i < n; ++i) {
    b.put(',');
    b.hex2(status[i]);
    for (uint8_t k = 0; k < 3; ++k) {
      b.put(',');
      b.i32(counts[3 * i + k]);
    }
  }
}

// A data line, CRLF included: "$<seq>,<t_us>,<st1>,<x1>,<y1>,<z1>,...*CC".
// `status` has n bytes, `counts` n * 3 values (x, y, z per sensor).
// Returns the length, or 0 if `cap` is too small.
inline size_t format_data_line(char* buf, size_t cap, uint32_t seq, uint32_t t_us, uint8_t n,
                               const uint8_t* status, const int32_t* counts) {
  LineBuilder b(buf, cap);
  put_payload(b, seq, t_us, n, status, counts);
  if (!b.ok()) return b.finish();
  uint8_t cc = xor_checksum(b.data() + 1, b.len() - 1);
  b.put('*');
  b.hex2(cc);
  b.str("\r\n");
  return b.finish();
}

// A diagnostic line "! i2c addr=0x0D op=RM err=2\r\n" (err: Wire's endTransmission code,
// or 5 for a short read). Returns the length, or 0 if `cap` is too small.
inline size_t format_i2c_error(char* buf, size_t cap, uint8_t addr, const char* op, uint8_t err) {
  LineBuilder b(buf, cap);
  b.str("! i2c addr=0x");
  b.hex2(addr);
  b.str(" op=");
  b.str(op);
  b.str(" err=");
  b.u32(err);
  b.str("\r\n");
  return b.finish();
}

// Send a built line to an Arduino-style stream (Serial, or the host shim's Print).
template <class Out>
inline void emit(Out& out, const char* buf, size_t n) {
  if (n) out.write(reinterpret_cast<const uint8_t*>(buf), n);
}

// Longest data line for n sensors: "$" + 2 * 10 digits + 2 commas + n * (3 + 3 * 7) + "*CC\r\n".
constexpr size_t max_data_line(uint8_t n) { return 1 + 22 + (size_t)n * 24 + 5 + 1; }

}  // namespace hallnb

#endif  // HALLNB_PROTOCOL_V1_H
