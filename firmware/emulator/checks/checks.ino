// Wrong sequences and forbidden register values sent on purpose to the emulated board's
// MLX90393 models (tests/test_firmware_emulated.py checks that each one is refused with the
// ERROR status bit and a violation in the model's log; the real sketch never sends them).
// Prints "check <name> st=<status hex> err=<Wire error>" per step, then "checks done".
#include <Wire.h>

static const uint8_t A = 0x0C;

static uint8_t xfer(const uint8_t* tx, uint8_t n_tx, uint8_t* rx, uint8_t n_rx) {
  Wire.beginTransmission(A);
  Wire.write(tx, n_tx);
  uint8_t err = Wire.endTransmission();
  if (err) return err;
  if (Wire.requestFrom(A, n_rx) != n_rx) return 5;
  for (uint8_t i = 0; i < n_rx; ++i) rx[i] = (uint8_t)Wire.read();
  return 0;
}

// Results are kept and printed at the end: printing takes milliseconds at 115200 baud and
// would let the conversions finish between the steps.
static const char* names[24];
static uint8_t sts[24], errs[24], n_steps = 0;

static void report(const char* name, uint8_t st, uint8_t err) {
  names[n_steps] = name;
  sts[n_steps] = st;
  errs[n_steps++] = err;
}

static void cmd(const char* name, uint8_t c) {
  uint8_t st = 0;
  uint8_t err = xfer(&c, 1, &st, 1);
  report(name, st, err);
}

static void wr(const char* name, uint8_t reg, uint16_t v) {
  uint8_t tx[4] = {0x60, (uint8_t)(v >> 8), (uint8_t)(v & 0xFF), (uint8_t)(reg << 2)};
  uint8_t st = 0;
  uint8_t err = xfer(tx, 4, &st, 1);
  report(name, st, err);
}

static void rm(const char* name) {
  uint8_t c = 0x4E, rx[7] = {0};
  uint8_t err = xfer(&c, 1, rx, 7);
  report(name, rx[0], err);
}

void setup() {
  Serial.begin(115200);
  Wire.begin();
  Wire.setClock(400000);
  cmd("rt", 0xF0);
  delay(2);
  cmd("sm_unconfigured", 0x3E);     // power-on OSR 0 / DIG_FILT 0: refused
  wr("wr_osr0_filt1", 0x02, 0x0004);  // DIG_FILT 1 with OSR 0: forbidden
  wr("wr_hallconf0", 0x00, 0x0000);   // HALLCONF 0x0: not the modelled 0xC
  wr("wr_legal", 0x02, 0x02A8);       // OSR 0, DIG_FILT 2, RES 1/1/1
  rm("rm_without_sm");
  cmd("sm", 0x3E);
  rm("rm_too_early");  // right after SM: the conversion takes 1.35 ms
  cmd("sm_again_in_sm_mode", 0x3E);
  delay(3);
  rm("rm_after_wait");
  cmd("sm2", 0x3E);
  delay(3);
  rm("rm_ok");
  cmd("sb", 0x1E);  // burst mode, back to back (BURST_DATA_RATE 0)
  rm("rm_burst_too_early");
  cmd("sm_in_burst", 0x3E);
  delay(3);
  rm("rm_burst");
  cmd("ex", 0x80);
  cmd("nop", 0x00);
  Wire.beginTransmission(0x0F);  // no device there
  report("no_device", 0, Wire.endTransmission());
  for (uint8_t i = 0; i < n_steps; ++i) {
    Serial.print("check ");
    Serial.print(names[i]);
    Serial.print(" st=");
    Serial.print(sts[i], HEX);
    Serial.print(" err=");
    Serial.print(errs[i]);
    Serial.print("\r\n");
  }
  Serial.print("checks done\r\n");
}

void loop() {}
