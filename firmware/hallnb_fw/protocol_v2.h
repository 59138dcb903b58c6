// hallnb serial protocol v2: the lines of protocol v1 with a CRC-16 instead of the XOR-8.
//
// Data lines end "*HHHH": the CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF,
// no reflection, no final XOR; check value 0x29B1 for "123456789") of every byte between
// '$' and '*', as four uppercase hex digits. The banner says "# hallnb-fw 2 ...". Settings,
// register words, RES offsets, diagnostics and the line builder are protocol_v1.h's.
//
// Plain C++ (C++11, no Arduino, no heap, no printf, no table): the sketch hallnb_fw.ino
// uses it on the board, and tests/test_firmware.py compiles it on the host and checks its
// lines byte for byte against hallnb.rig.board.protocol. docs/protocol.md describes the format.
#ifndef HALLNB_PROTOCOL_V2_H
#define HALLNB_PROTOCOL_V2_H

#include "protocol_v1.h"

namespace hallnb {
namespace v2 {

const uint8_t PROTOCOL_VERSION = 2;

// One byte into a CRC-16/CCITT-FALSE: the byte-wise form of the polynomial 0x1021
// (x^16 + x^12 + x^5 + 1) without a table, a few shifts per byte on an 8-bit AVR.
inline uint16_t crc16_update(uint16_t crc, uint8_t byte) {
  uint8_t x = (uint8_t)((crc >> 8) ^ byte);
  x ^= (uint8_t)(x >> 4);
  return (uint16_t)((crc << 8) ^ ((uint16_t)x << 12) ^ ((uint16_t)x << 5) ^ x);
}

// CRC-16/CCITT-FALSE of n bytes.
inline uint16_t crc16(const char* p, size_t n) {
  uint16_t crc = 0xFFFF;
  for (size_t i = 0; i < n; ++i) crc = crc16_update(crc, (uint8_t)p[i]);
  return crc;
}

// The banner, CRLF included: protocol v1's with version 2,
// "# hallnb-fw 2 sensors=3 addr=0x0C,0x0D,0x0E gain=0 res=1 osr=0 filt=2 hallconf=0xC rate=90".
// Returns the length, or 0 if `cap` is too small.
inline size_t format_banner(char* buf, size_t cap, uint8_t n, const uint8_t* addr,
                            const Settings& s, uint16_t rate_hz) {
  size_t len = hallnb::format_banner(buf, cap, n, addr, s, rate_hz);
  // "# hallnb-fw " is 12 characters; v1 writes its one-digit version right after them.
  if (len > 12) buf[12] = (char)('0' + PROTOCOL_VERSION);
  return len;
}

// A data line, CRLF included: "$<seq>,<t_us>,<st1>,<x1>,<y1>,<z1>,...*HHHH".
// `status` has n bytes, `counts` n * 3 values (x, y, z per sensor).
// Returns the length, or 0 if `cap` is too small.
inline size_t format_data_line(char* buf, size_t cap, uint32_t seq, uint32_t t_us, uint8_t n,
                               const uint8_t* status, const int32_t* counts) {
  LineBuilder b(buf, cap);
  put_payload(b, seq, t_us, n, status, counts);
  if (!b.ok()) return b.finish();
  uint16_t crc = crc16(b.data() + 1, b.len() - 1);
  b.put('*');
  b.hex2((uint8_t)(crc >> 8));
  b.hex2((uint8_t)(crc & 0xFF));
  b.str("\r\n");
  return b.finish();
}

// Longest data line for n sensors: protocol v1's and two more check digits.
constexpr size_t max_data_line(uint8_t n) { return hallnb::max_data_line(n) + 2; }

}  // namespace v2
}  // namespace hallnb

#endif  // HALLNB_PROTOCOL_V2_H
