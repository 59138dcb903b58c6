// Host test driver for firmware/hallnb_fw/protocol_v1.h and protocol_v2.h (run by
// tests/test_firmware.py).
//
// Reads commands on stdin, one per line, and answers with what the firmware would send
// (protocol lines on stdout, through the Print shim) or with helper results (stderr):
//   V version                                          -> banner and data lines of that
//                                                         protocol from now on (1 or 2;
//                                                         default 1)
//   B n gain rx ry rz osr filt hallconf rate addr...   -> banner line
//   D n seq t_us st x y z [st x y z ...]               -> data line
//   C hexbytes                                         -> stderr "C <crc16>" (v2's CRC)
//   E addr op err                                      -> "! i2c ..." line
//   R raw res                                          -> stderr "R <counts>"
//   W old0 old2 gain rx ry rz osr filt hallconf        -> stderr "W reg0 reg2 legal conv_us"
#include <stdlib.h>
#include <string.h>

#include "../hallnb_fw/protocol_v1.h"
#include "../hallnb_fw/protocol_v2.h"
#include "arduino_shim.h"

static StdoutSerial Serial;

int main() {
  char cmd[4];
  char buf[1024];
  unsigned version = 1;
  while (scanf("%3s", cmd) == 1) {
    if (!strcmp(cmd, "V")) {
      if (scanf("%u", &version) != 1 || version < 1 || version > 2) return 2;
    } else if (!strcmp(cmd, "C")) {
      char hex[1024];
      if (scanf("%1023s", hex) != 1) return 2;
      size_t n = strlen(hex) / 2;
      for (size_t i = 0; i < n; ++i) {
        unsigned v;
        if (sscanf(hex + 2 * i, "%2x", &v) != 1) return 2;
        buf[i] = (char)v;
      }
      fprintf(stderr, "C %u\n", (unsigned)hallnb::v2::crc16(buf, n));
    } else if (!strcmp(cmd, "B")) {
      unsigned n, g, rx, ry, rz, osr, filt, hc, rate;
      if (scanf("%u %u %u %u %u %u %u %x %u", &n, &g, &rx, &ry, &rz, &osr, &filt, &hc, &rate) != 9)
        return 2;
      uint8_t addr[64];
      for (unsigned i = 0; i < n; ++i) {
        unsigned a;
        if (scanf("%x", &a) != 1) return 2;
        addr[i] = (uint8_t)a;
      }
      hallnb::Settings s = {(uint8_t)g, {(uint8_t)rx, (uint8_t)ry, (uint8_t)rz},
                            (uint8_t)osr, (uint8_t)filt, (uint8_t)hc};
      size_t len = version == 2
                       ? hallnb::v2::format_banner(buf, sizeof buf, (uint8_t)n, addr, s,
                                                   (uint16_t)rate)
                       : hallnb::format_banner(buf, sizeof buf, (uint8_t)n, addr, s,
                                               (uint16_t)rate);
      hallnb::emit(Serial, buf, len);
    } else if (!strcmp(cmd, "D")) {
      unsigned n;
      unsigned long seq, t;
      if (scanf("%u %lu %lu", &n, &seq, &t) != 3) return 2;
      uint8_t st[64];
      int32_t counts[3 * 64];
      for (unsigned i = 0; i < n; ++i) {
        unsigned s;
        long x, y, z;
        if (scanf("%x %ld %ld %ld", &s, &x, &y, &z) != 4) return 2;
        st[i] = (uint8_t)s;
        counts[3 * i] = (int32_t)x;
        counts[3 * i + 1] = (int32_t)y;
        counts[3 * i + 2] = (int32_t)z;
      }
      size_t len =
          version == 2
              ? hallnb::v2::format_data_line(buf, hallnb::v2::max_data_line((uint8_t)n),
                                             (uint32_t)seq, (uint32_t)t, (uint8_t)n, st, counts)
              : hallnb::format_data_line(buf, hallnb::max_data_line((uint8_t)n), (uint32_t)seq,
                                         (uint32_t)t, (uint8_t)n, st, counts);
      if (len == 0) fprintf(stderr, "overflow\n");
      hallnb::emit(Serial, buf, len);
    } else if (!strcmp(cmd, "E")) {
      unsigned a, err;
      char op[8];
      if (scanf("%x %7s %u", &a, op, &err) != 3) return 2;
      hallnb::emit(Serial, buf, hallnb::format_i2c_error(buf, sizeof buf, (uint8_t)a, op,
                                                         (uint8_t)err));
    } else if (!strcmp(cmd, "R")) {
      unsigned raw, res;
      if (scanf("%u %u", &raw, &res) != 2) return 2;
      fprintf(stderr, "R %ld\n", (long)hallnb::counts_from_raw((uint16_t)raw, (uint8_t)res));
    } else if (!strcmp(cmd, "W")) {
      unsigned o0, o2, g, rx, ry, rz, osr, filt, hc;
      if (scanf("%x %x %u %u %u %u %u %u %x", &o0, &o2, &g, &rx, &ry, &rz, &osr, &filt, &hc) != 9)
        return 2;
      hallnb::Settings s = {(uint8_t)g, {(uint8_t)rx, (uint8_t)ry, (uint8_t)rz},
                            (uint8_t)osr, (uint8_t)filt, (uint8_t)hc};
      fprintf(stderr, "W %u %u %d %lu\n", hallnb::reg0_word((uint16_t)o0, s),
              hallnb::reg2_word((uint16_t)o2, s), hallnb::settings_legal(s) ? 1 : 0,
              (unsigned long)hallnb::conversion_time_us(s));
    } else {
      return 3;
    }
  }
  fflush(stdout);
  return 0;
}
