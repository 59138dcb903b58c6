/* A register-level model of the Melexis MLX90393 on simavr's TWI bus (see the header).
 *
 * simavr 1.6's master expects a slave to answer from inside the IRQ callback that carries
 * the master's START (address), WRITE (data byte) and READ (byte request) messages: the
 * ACK, and for a read the data byte, are raised back on TWI_IRQ_INPUT before the callback
 * returns. A command is executed at the STOP (or repeated START) that ends the write
 * phase; the following read phase returns its reply: the status byte, then the data.
 */
#include "mlx90393_model.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "avr_twi.h"

/* Sensitivity at HALLCONF 0xC, RES 0, microtesla per LSB, by GAIN_SEL (datasheet table). */
static const double SENS_XY_UT[8] = {0.751, 0.601, 0.451, 0.376, 0.300, 0.250, 0.200, 0.150};
static const double SENS_Z_UT[8] = {1.210, 0.968, 0.726, 0.605, 0.484, 0.403, 0.323, 0.242};
static const double ANALOG_RANGE_T = 50e-3;
/* Register values after power-on and RT in this model (a stated choice, not read from a
 * part): 0x00 HALLCONF 0xC, GAIN_SEL 7; 0x01 0; 0x02 0 (OSR 0, DIG_FILT 0: not a legal
 * combination at HALLCONF 0xC, so a sensor that was never configured refuses SM). */
static const uint16_t REG0_DEFAULT = 0x007C;

static void violation(mlx90393 *m, const char *what) {
  ++*m->violations;
  if (m->log)
    fprintf(m->log, "violation %llu 0x%02X %s\n", (unsigned long long)m->avr->cycle, m->addr,
            what);
}

static void reset_registers(mlx90393 *m) {
  memset(m->reg, 0, sizeof m->reg);
  m->reg[0] = REG0_DEFAULT;
  m->mode = 0;
  m->have_data = 0;
  m->cfg_error = 0;
  m->rs = 1;
}

void mlx_init(mlx90393 *m, avr_t *avr, uint8_t addr, int index) {
  memset(m, 0, sizeof *m);
  m->avr = avr;
  m->addr = addr;
  m->index = index;
  reset_registers(m);
}

int mlx_config_legal(uint16_t reg0, uint16_t reg2, char *why, size_t n) {
  unsigned hallconf = reg0 & 0xF, osr = reg2 & 3, filt = (reg2 >> 2) & 7;
  if (hallconf != 0xC) {
    snprintf(why, n, "HALLCONF 0x%X: only 0xC is modelled (expected 0xC)", hallconf);
    return 0;
  }
  if (filt <= 1 && osr <= 1) {
    snprintf(why, n,
             "DIG_FILT %u with OSR %u is not allowed at HALLCONF 0xC (expected DIG_FILT >= 2 "
             "or OSR >= 2)",
             filt, osr);
    return 0;
  }
  return 1;
}

double mlx_conversion_us(const mlx90393 *m, uint8_t zyxt) {
  unsigned osr = m->reg[2] & 3, filt = (m->reg[2] >> 2) & 7, osr2 = (m->reg[2] >> 11) & 3;
  double axis = 67.0 + 64.0 * (double)(1u << osr) * (2.0 + (double)(1u << filt));
  double t = 0;
  for (int k = 1; k < 4; ++k)
    if (zyxt & (1 << k)) t += axis;
  if (zyxt & 1) t += 67.0 + 192.0 * (double)(1u << osr2);
  return t + m->overhead_us;
}

/* Signed counts -> the raw word the sensor sends, after clipping to what RES represents. */
static uint16_t raw_from_counts(double c, unsigned res, int32_t *clipped) {
  double lo = res == 3 ? -0x4000 : -32768, hi = res == 3 ? 0xFFFF - 0x4000 : 32767;
  double r = rint(c);
  if (r < lo) r = lo;
  if (r > hi) r = hi;
  int32_t v = (int32_t)r;
  *clipped = v;
  if (res <= 1) return (uint16_t)(int16_t)v;
  if (res == 2) return (uint16_t)(v + 0x8000);
  return (uint16_t)(v + 0x4000);
}

static void measure(mlx90393 *m) {
  double b[3] = {0, 0, 0};
  if (m->field) m->field(m->field_ctx, m->index, m->t_start, b);
  unsigned gain = (m->reg[0] >> 4) & 7;
  unsigned res[3] = {(m->reg[2] >> 5) & 3, (m->reg[2] >> 7) & 3, (m->reg[2] >> 9) & 3};
  m->data[0] = 46244; /* 25 deg C */
  m->clip = 0;
  for (int k = 0; k < 3; ++k) {
    double c;
    if (m->units_counts) {
      c = b[k];
    } else {
      double s = (k < 2 ? SENS_XY_UT[gain] : SENS_Z_UT[gain]) * 1e-6 * pow(2.0, res[k]);
      double bt = b[k];
      if (bt > ANALOG_RANGE_T) bt = ANALOG_RANGE_T;
      if (bt < -ANALOG_RANGE_T) bt = -ANALOG_RANGE_T;
      c = bt / s;
    }
    int32_t v;
    m->data[1 + k] = raw_from_counts(c, res[k], &v);
    /* clipped: at the counts limits, or at the analog range (hallnb.physics.mlx90393 .clipped) */
    double s = (k < 2 ? SENS_XY_UT[gain] : SENS_Z_UT[gain]) * 1e-6 * pow(2.0, res[k]);
    int32_t lo = res[k] == 3 ? -0x4000 : -32768, hi = res[k] == 3 ? 0xFFFF - 0x4000 : 32767;
    if (v <= lo || v >= hi || fabs((double)v) >= rint(ANALOG_RANGE_T / s)) m->clip = 1;
  }
}

static int32_t counts_of(uint16_t raw, unsigned res) {
  if (res <= 1) return (int16_t)raw;
  if (res == 2) return (int32_t)raw - 0x8000;
  return (int32_t)raw - 0x4000;
}

/* In burst (and wake-on-change, modelled as a burst) mode the sensor measures every
 * max(BURST_DATA_RATE * 20 ms, conversion time) from the SB/SW; RM returns the latest
 * finished measurement. Returns 0 if none has finished yet. */
static int burst_latest(mlx90393 *m) {
  uint64_t conv = m->t_done - m->burst_t0; /* the first measurement's */
  uint64_t period = m->burst_period > conv ? m->burst_period : conv;
  if (m->avr->cycle < m->burst_t0 + conv) return 0;
  uint64_t k = (m->avr->cycle - m->burst_t0 - conv) / period;
  m->t_start = m->burst_t0 + k * period;
  measure(m);
  return 1;
}

static uint8_t status_byte(mlx90393 *m, uint8_t d, int error) {
  uint8_t st = m->mode | (d & 3) | (error ? MLX_ST_ERROR : 0);
  if (m->rs) st |= MLX_ST_RS;
  m->rs = 0;
  return st;
}

static int fault_active(mlx90393 *m, int kind) {
  for (int i = 0; i < m->n_faults; ++i) {
    mlx_fault *f = &m->faults[i];
    if (f->kind != kind || m->avr->cycle < f->t_from) continue;
    if (kind == MLX_FAULT_DEAD) return 1;
    if (f->count > 0) {
      --f->count;
      return 1;
    }
  }
  return 0;
}

static void start_measurement(mlx90393 *m, uint8_t zyxt, uint8_t mode) {
  m->zyxt = zyxt;
  m->mode = mode;
  m->t_start = m->avr->cycle;
  m->t_done = m->t_start + (uint64_t)(mlx_conversion_us(m, zyxt) * m->avr->frequency / 1e6);
  m->have_data = 1;
  measure(m);
}

static void execute(mlx90393 *m) {
  char why[160];
  uint8_t c = m->cmd[0], hi = c & 0xF0, zyxt = c & 0x0F;
  int n = m->n_cmd;
  m->n_reply = m->i_reply = 0;
  m->reply_valid = 1;
  if (hi == 0x30 || hi == 0x10 || hi == 0x20) { /* SM, SB, SW */
    int err = 0;
    if (n != 1) {
      violation(m, "SB/SW/SM: expected a 1-byte command");
      err = 1;
    } else if (m->mode) {
      violation(m, "SB/SW/SM while a mode is active (expected EX first, or the SM to be read)");
      err = 1;
    } else if (!zyxt) {
      violation(m, "SB/SW/SM with no axis selected (expected zyxt != 0)");
      err = 1;
    } else if (!mlx_config_legal(m->reg[0], m->reg[2], why, sizeof why)) {
      char msg[200];
      snprintf(msg, sizeof msg, "measurement refused: %s", why);
      violation(m, msg);
      err = 1;
    }
    m->cfg_error = err;
    if (!err) {
      uint8_t mode = hi == 0x30 ? MLX_ST_SM : hi == 0x10 ? MLX_ST_BURST : MLX_ST_WOC;
      if (mode != MLX_ST_SM) {
        unsigned rate = m->reg[1] & 0x3F;
        m->burst_period = (uint64_t)rate * 20000u * (m->avr->frequency / 1000000u);
      }
      start_measurement(m, zyxt, mode);
      m->burst_t0 = m->t_start;
      ++m->n_sm;
      if (m->log)
        fprintf(m->log, "sm %llu 0x%02X %X %.3f\n", (unsigned long long)m->avr->cycle, m->addr,
                zyxt, mlx_conversion_us(m, zyxt));
    }
    m->reply[m->n_reply++] = status_byte(m, 0, err);
  } else if (hi == 0x40) { /* RM */
    int err = 0, k;
    char msg[200];
    ++m->n_rm;
    if (n != 1) {
      violation(m, "RM: expected a 1-byte command");
      err = 1;
    } else if (!m->have_data) {
      violation(m, m->cfg_error ? "RM without a measurement (the SM was refused)"
                                : "RM without a measurement (missing SM)");
      err = 1;
    } else if (m->mode & (MLX_ST_BURST | MLX_ST_WOC)) {
      if (!burst_latest(m)) {
        violation(m, "RM before the first burst measurement finished");
        err = 1;
      }
    } else if (m->avr->cycle < m->t_done) {
      snprintf(msg, sizeof msg, "RM %.1f us before the conversion finished (%.1f us)",
               (double)(m->t_done - m->avr->cycle) * 1e6 / m->avr->frequency,
               (double)(m->t_done - m->t_start) * 1e6 / m->avr->frequency);
      violation(m, msg);
      err = 1;
    } else if ((zyxt & ~m->zyxt) != 0) {
      snprintf(msg, sizeof msg, "RM of axes 0x%X, measured 0x%X", zyxt, m->zyxt);
      violation(m, msg);
      err = 1;
    }
    int injected = !err && fault_active(m, MLX_FAULT_ERROR);
    if (injected) ++m->n_error_injected;
    int nd = 0;
    for (k = 0; k < 4; ++k)
      if (zyxt & (1 << k)) ++nd;
    /* The status of the reply still shows the SM mode; the sensor is idle after it. An
     * axis at its clipping limit sets ERROR (as hallnb's simulator does). */
    m->reply[m->n_reply++] =
        status_byte(m, nd ? (uint8_t)(nd - 1) : 0, err || injected || (!err && m->clip));
    if (m->mode == MLX_ST_SM && !err) m->mode = 0;
    unsigned res[3] = {(m->reg[2] >> 5) & 3, (m->reg[2] >> 7) & 3, (m->reg[2] >> 9) & 3};
    int32_t cnt[3] = {0, 0, 0};
    for (k = 0; k < 4; ++k) {
      if (!(zyxt & (1 << k))) continue;
      uint16_t w = err ? 0 : m->data[k];
      m->reply[m->n_reply++] = (uint8_t)(w >> 8);
      m->reply[m->n_reply++] = (uint8_t)(w & 0xFF);
      if (k) cnt[k - 1] = err ? 0 : counts_of(w, res[k - 1]);
    }
    if (!err && !(m->mode & (MLX_ST_BURST | MLX_ST_WOC))) m->have_data = 0;
    if (m->log)
      fprintf(m->log, "rm %llu 0x%02X %02X %d %d %d %llu\n", (unsigned long long)m->avr->cycle,
              m->addr, m->reply[0], cnt[0], cnt[1], cnt[2], (unsigned long long)m->t_start);
  } else if (c == 0x50) { /* RR */
    int err = 0;
    uint16_t v = 0;
    if (n != 2 || (m->cmd[1] & 3) || (m->cmd[1] >> 2) > 0x1F) {
      violation(m, "RR: expected 0x50, reg << 2 (reg 0x00..0x1F)");
      err = 1;
    } else {
      v = m->reg[m->cmd[1] >> 2];
    }
    m->reply[m->n_reply++] = status_byte(m, 0, err);
    m->reply[m->n_reply++] = (uint8_t)(v >> 8);
    m->reply[m->n_reply++] = (uint8_t)(v & 0xFF);
  } else if (c == 0x60) { /* WR */
    int err = 0;
    if (n != 4 || (m->cmd[3] & 3) || (m->cmd[3] >> 2) > 0x1F) {
      violation(m, "WR: expected 0x60, value hi, value lo, reg << 2 (reg 0x00..0x1F)");
      err = 1;
    } else if (m->mode) {
      violation(m, "WR while a measurement mode is active (expected EX first)");
      err = 1;
    } else {
      unsigned r = m->cmd[3] >> 2;
      uint16_t v = (uint16_t)((m->cmd[1] << 8) | m->cmd[2]);
      uint16_t r0 = r == 0 ? v : m->reg[0], r2 = r == 2 ? v : m->reg[2];
      /* The combination is checked when register 0x02 changes (OSR, DIG_FILT), and when
       * register 0x00 changes HALLCONF; a register 0x00 write that keeps HALLCONF is fine
       * while register 0x02 still holds its power-on value. */
      int check = r == 2 || (r == 0 && (v & 0xF) != 0xC);
      if (check && !mlx_config_legal(r0, r2, why, sizeof why)) {
        char msg[220];
        snprintf(msg, sizeof msg, "WR reg 0x%02X = 0x%04X refused: %s", r, v, why);
        violation(m, msg);
        err = 1;
      } else {
        m->reg[r] = v;
      }
      if (m->log)
        fprintf(m->log, "wr %llu 0x%02X %02X %04X %s\n", (unsigned long long)m->avr->cycle,
                m->addr, r, v, err ? "refused" : "ok");
    }
    m->reply[m->n_reply++] = status_byte(m, 0, err);
  } else if (c == 0x80) { /* EX */
    m->mode = 0;
    m->have_data = 0;
    m->reply[m->n_reply++] = status_byte(m, 0, 0);
  } else if (c == 0xF0) { /* RT */
    reset_registers(m);
    m->reply[m->n_reply++] = status_byte(m, 0, 0);
  } else if (c == 0x00 && n == 1) { /* NOP */
    m->reply[m->n_reply++] = status_byte(m, 0, 0);
  } else {
    char msg[80];
    snprintf(msg, sizeof msg, "unknown command 0x%02X (%d bytes)", c, n);
    violation(m, msg);
    m->reply[m->n_reply++] = status_byte(m, 0, 1);
  }
}

static void twi_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  mlx90393 *m = (mlx90393 *)param;
  avr_twi_msg_irq_t v;
  v.u.v = value;
  uint8_t msg = v.u.twi.msg;

  if (msg & (TWI_COND_STOP | TWI_COND_START)) {
    if (m->selected == 1) {
      if (m->n_cmd) {
        execute(m);
      } else {
        m->reply_valid = 0;
      }
    }
    if (msg & TWI_COND_STOP) m->selected = 0;
  }
  if (msg & TWI_COND_START) {
    m->selected = 0;
    if ((v.u.twi.addr >> 1) != m->addr) return;
    ++m->n_bytes;
    if (fault_active(m, MLX_FAULT_DEAD) || fault_active(m, MLX_FAULT_NACK)) {
      ++m->n_nack;
      if (m->log)
        fprintf(m->log, "nack %llu 0x%02X\n", (unsigned long long)m->avr->cycle, m->addr);
      return; /* no ACK: the master sees a NACK */
    }
    avr_raise_irq(m->irq + TWI_IRQ_INPUT, avr_twi_irq_msg(TWI_COND_ACK, v.u.twi.addr, 1));
    if (v.u.twi.addr & 1) {
      m->selected = 2;
      if (!m->reply_valid) violation(m, "read with no command before it");
    } else {
      m->selected = 1;
      m->n_cmd = 0;
    }
    return;
  }
  if (m->selected == 1 && (msg & TWI_COND_WRITE)) {
    ++m->n_bytes;
    if (m->n_cmd < (int)sizeof m->cmd) m->cmd[m->n_cmd++] = v.u.twi.data;
    avr_raise_irq(m->irq + TWI_IRQ_INPUT, avr_twi_irq_msg(TWI_COND_ACK, v.u.twi.addr, 1));
  } else if (m->selected == 2 && (msg & TWI_COND_READ)) {
    ++m->n_bytes;
    uint8_t b = 0xFF;
    if (m->reply_valid && m->i_reply < m->n_reply) b = m->reply[m->i_reply++];
    avr_raise_irq(m->irq + TWI_IRQ_INPUT, avr_twi_irq_msg(TWI_COND_READ, v.u.twi.addr, b));
  }
}

static const char *irq_names[2] = {
    [TWI_IRQ_INPUT] = "8>mlx90393.out",
    [TWI_IRQ_OUTPUT] = "32<mlx90393.in",
};

void mlx_attach(mlx90393 *m) {
  m->irq = avr_alloc_irq(&m->avr->irq_pool, 0, 2, irq_names);
  avr_irq_register_notify(m->irq + TWI_IRQ_OUTPUT, twi_hook, m);
  avr_connect_irq(m->irq + TWI_IRQ_INPUT, avr_io_getirq(m->avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT));
  avr_connect_irq(avr_io_getirq(m->avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT),
                  m->irq + TWI_IRQ_OUTPUT);
}

int mlx_add_fault(mlx90393 *m, const char *spec) {
  char kind[16];
  double from_ms = 0;
  int count = 1;
  int got = sscanf(spec, "%15[a-z]:%lf:%d", kind, &from_ms, &count);
  if (got < 2 || m->n_faults >= 8 || from_ms < 0 || count < 1) return -1;
  mlx_fault *f = &m->faults[m->n_faults];
  if (!strcmp(kind, "nack"))
    f->kind = MLX_FAULT_NACK;
  else if (!strcmp(kind, "dead"))
    f->kind = MLX_FAULT_DEAD;
  else if (!strcmp(kind, "error"))
    f->kind = MLX_FAULT_ERROR;
  else
    return -1;
  f->t_from = (uint64_t)(from_ms * 1e-3 * m->avr->frequency);
  f->count = count;
  ++m->n_faults;
  return 0;
}
