// hallnb-fw: N Melexis MLX90393 3-axis Hall sensors on I2C, serial protocol v2.
//
// After reset it configures every sensor (GAIN_SEL, RES, OSR, DIG_FILT; registers 0x00 and
// 0x02, read-modify-write with RR/WR), prints the banner, then at RATE_HZ triggers a single
// x, y, z measurement (SM) on all sensors, waits the conversion time, reads them (RM) and
// prints one data line:  $<seq>,<t_us>,<st1>,<x1>,<y1>,<z1>,...*HHHH (CRC-16)
// I2C failures print a "! " diagnostic and give that sensor status 0x10 (ERROR), counts 0.
// See firmware/README.md (wiring, build) and docs/protocol.md (the format).
#include <Wire.h>

#include "protocol_v2.h"

// ----------------------------------------------------------------- configuration
// 7-bit addresses, in the order the data line lists the sensors (0x0C | A1 << 1 | A0 for
// the MLX90393SLW-011; put sensors with equal addresses on separate buses or a mux).
// Each HALLNB_* macro may also be set at compile time (make DEFS="-DHALLNB_RATE_HZ=300 ...").
#ifndef HALLNB_ADDRS
#define HALLNB_ADDRS 0x0C, 0x0D, 0x0E
#endif
#ifndef HALLNB_OSR
#define HALLNB_OSR 0
#endif
#ifndef HALLNB_FILT
#define HALLNB_FILT 2
#endif
#ifndef HALLNB_RATE_HZ
#define HALLNB_RATE_HZ 90
#endif
#ifndef HALLNB_BAUD
#define HALLNB_BAUD 115200
#endif
#ifndef HALLNB_I2C_HZ
#define HALLNB_I2C_HZ 400000
#endif
// 1: send each instant's line during the next instant's conversion (one period later), so
// that formatting and the UART overlap the wait; for rates above about 250 Hz.
#ifndef HALLNB_OVERLAP
#define HALLNB_OVERLAP 0
#endif
static const uint8_t ADDRS[] = {HALLNB_ADDRS};
static const uint8_t N_SENSORS = sizeof(ADDRS) / sizeof(ADDRS[0]);
// gain, {res_x, res_y, res_z}, osr, dig_filt, hallconf. Must be legal: DIG_FILT 0-1 with
// OSR 0-1 is not allowed at HALLCONF 0xC. Low gain near a magnet, or the field clips.
static const hallnb::Settings SETTINGS = {0, {1, 1, 1}, HALLNB_OSR, HALLNB_FILT, 0xC};
static const uint16_t RATE_HZ = HALLNB_RATE_HZ;
static const uint32_t BAUD = HALLNB_BAUD;
static const uint32_t I2C_HZ = HALLNB_I2C_HZ;

// ----------------------------------------------------------------- state
static char line[hallnb::v2::max_data_line(N_SENSORS) > 128 ? hallnb::v2::max_data_line(N_SENSORS)
                                                             : 128];
static uint32_t seq = 0;
static uint32_t next_us = 0;
static uint32_t period_us = 1000000UL / RATE_HZ;
static bool halted = false;

static void i2c_error(uint8_t addr, const char* op, uint8_t err) {
  hallnb::emit(Serial, line, hallnb::format_i2c_error(line, sizeof line, addr, op, err));
}

// Send tx[0..n_tx), read n_rx bytes into rx. Returns 0, Wire's error code, or 5 (short read).
static uint8_t mlx_xfer(uint8_t addr, const uint8_t* tx, uint8_t n_tx, uint8_t* rx,
                        uint8_t n_rx) {
  Wire.beginTransmission(addr);
  Wire.write(tx, n_tx);
  uint8_t err = Wire.endTransmission();
  if (err) return err;
  if (Wire.requestFrom(addr, n_rx) != n_rx) return 5;
  for (uint8_t i = 0; i < n_rx; ++i) rx[i] = (uint8_t)Wire.read();
  return 0;
}

static uint8_t mlx_cmd(uint8_t addr, uint8_t cmd, uint8_t* status) {
  return mlx_xfer(addr, &cmd, 1, status, 1);
}

static uint8_t read_register(uint8_t addr, uint8_t reg, uint16_t* value) {
  uint8_t tx[2] = {hallnb::CMD_RR, (uint8_t)(reg << 2)};
  uint8_t rx[3];
  uint8_t err = mlx_xfer(addr, tx, 2, rx, 3);
  if (!err) *value = (uint16_t)((rx[1] << 8) | rx[2]);
  return err;
}

static uint8_t write_register(uint8_t addr, uint8_t reg, uint16_t value) {
  uint8_t tx[4] = {hallnb::CMD_WR, (uint8_t)(value >> 8), (uint8_t)(value & 0xFF),
                   (uint8_t)(reg << 2)};
  uint8_t status;
  return mlx_xfer(addr, tx, 4, &status, 1);
}

static void configure(uint8_t addr) {
  uint8_t status;
  uint16_t r0 = 0, r2 = 0;
  uint8_t err;
  mlx_cmd(addr, hallnb::CMD_EX, &status);  // leave any burst/WOC mode
  delay(2);
  if ((err = mlx_cmd(addr, hallnb::CMD_RT, &status))) i2c_error(addr, "RT", err);
  delay(2);
  if ((err = read_register(addr, 0x00, &r0))) i2c_error(addr, "RR", err);
  if ((err = write_register(addr, 0x00, hallnb::reg0_word(r0, SETTINGS))))
    i2c_error(addr, "WR", err);
  if ((err = read_register(addr, 0x02, &r2))) i2c_error(addr, "RR", err);
  if ((err = write_register(addr, 0x02, hallnb::reg2_word(r2, SETTINGS))))
    i2c_error(addr, "WR", err);
}

void setup() {
  Serial.begin(BAUD);
  uint32_t t0 = millis();
  while (!Serial && millis() - t0 < 2000) {
  }  // native USB boards: wait for the host to open the port
  Wire.begin();
  Wire.setClock(I2C_HZ);
  if (!hallnb::settings_legal(SETTINGS)) {
    Serial.print("! settings not legal (DIG_FILT 0-1 with OSR 0-1, or out of range)\r\n");
    halted = true;
    return;
  }
  for (uint8_t i = 0; i < N_SENSORS; ++i) configure(ADDRS[i]);
  hallnb::emit(Serial, line,
               hallnb::v2::format_banner(line, sizeof line, N_SENSORS, ADDRS, SETTINGS, RATE_HZ));
  // The loop's time besides the conversion (an estimate from the emulated board at 400 kHz
  // I2C, firmware/README.md): with HALLNB_OVERLAP the sensors' SM and RM transfers, about
  // 450 us each; without it also the line's formatting and sending.
  const uint32_t loop_us = HALLNB_OVERLAP ? 100UL + 450UL * N_SENSORS : 2000UL;
  if (hallnb::conversion_time_us(SETTINGS) + loop_us > period_us)
    Serial.print("! conversion time exceeds the period: the rate will be lower\r\n");
  next_us = micros();
}

// One sampling instant: what the data line carries.
struct FrameData {
  uint32_t seq, t_us;
  uint8_t status[N_SENSORS];
  int32_t counts[3 * N_SENSORS];
};
static FrameData frame;
#if HALLNB_OVERLAP
static FrameData prev;  // read, its line not sent yet
static bool have_prev = false;
#endif

static void send_line(const FrameData& f) {
  hallnb::emit(Serial, line, hallnb::v2::format_data_line(line, sizeof line, f.seq, f.t_us, N_SENSORS,
                                                      f.status, f.counts));
}

void loop() {
  if (halted) return;
  if ((int32_t)(micros() - next_us) < 0) return;
  next_us += period_us;
  frame.seq = seq;
  frame.t_us = micros();
  uint8_t* status = frame.status;
  int32_t* counts = frame.counts;
  bool ok[N_SENSORS];
  uint32_t sm_us[N_SENSORS];
  for (uint8_t i = 0; i < N_SENSORS; ++i) {
    sm_us[i] = micros();
    uint8_t err = mlx_cmd(ADDRS[i], hallnb::CMD_SM | hallnb::AXES_XYZ, &status[i]);
    ok[i] = err == 0;
    if (!ok[i]) i2c_error(ADDRS[i], "SM", err);
  }
#if HALLNB_OVERLAP
  if (have_prev) send_line(prev);  // the previous instant's line, while these convert
#endif
  // Each sensor is read once its own conversion has had its time (counted from before its
  // SM was sent), so the later sensors' waits overlap the earlier ones' reads.
  uint32_t wait = hallnb::conversion_time_us(SETTINGS) + 100;
  for (uint8_t i = 0; i < N_SENSORS; ++i) {
    while (micros() - sm_us[i] < wait) {
    }
    uint8_t rx[7];
    uint8_t cmd = hallnb::CMD_RM | hallnb::AXES_XYZ;
    uint8_t err = ok[i] ? mlx_xfer(ADDRS[i], &cmd, 1, rx, 7) : 0;
    if (ok[i] && err) i2c_error(ADDRS[i], "RM", err);
    if (!ok[i] || err) {
      status[i] = hallnb::STATUS_ERROR;
      counts[3 * i] = counts[3 * i + 1] = counts[3 * i + 2] = 0;
      continue;
    }
    status[i] = rx[0];
    for (uint8_t k = 0; k < 3; ++k) {
      uint16_t raw = (uint16_t)((rx[1 + 2 * k] << 8) | rx[2 + 2 * k]);
      counts[3 * i + k] = hallnb::counts_from_raw(raw, SETTINGS.res[k]);
    }
  }
#if HALLNB_OVERLAP
  prev = frame;
  have_prev = true;
#else
  send_line(frame);
#endif
  ++seq;
  if ((int32_t)(micros() - next_us) > (int32_t)period_us) next_us = micros();  // fell behind
}
