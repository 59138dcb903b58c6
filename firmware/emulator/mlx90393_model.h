/* A register-level model of the Melexis MLX90393 on simavr's TWI bus.
 *
 * Written from the datasheet (rev. 008) as SPEC section 4 summarises it: the command set
 * (SB 0x1_, SW 0x2_, SM 0x3_, RM 0x4_, RR 0x50, WR 0x60, EX 0x80, RT 0xF0, NOP 0x00), the
 * status byte (BURST, WOC, SM, ERROR, SED, RS, D1:D0), the configuration registers (0x00
 * HALLCONF, GAIN_SEL; 0x01 BURST_DATA_RATE; 0x02 OSR, DIG_FILT, RES_X/Y/Z, OSR2), the
 * conversion time per axis 67 + 64 * 2^OSR * (2 + 2^DIG_FILT) us (temperature 67 + 192 *
 * 2^OSR2), clipping at the analog range (50 mT) and at the counts the RES setting can
 * represent. See firmware/README.md, "The emulated board".
 */
#ifndef HALLEMU_MLX90393_MODEL_H
#define HALLEMU_MLX90393_MODEL_H

#include <stdint.h>
#include <stdio.h>

#include "sim_avr.h"
#include "sim_irq.h"

#define MLX_ST_BURST 0x80
#define MLX_ST_WOC 0x40
#define MLX_ST_SM 0x20
#define MLX_ST_ERROR 0x10
#define MLX_ST_SED 0x08
#define MLX_ST_RS 0x04

enum mlx_fault_kind { MLX_FAULT_NACK = 1, MLX_FAULT_DEAD, MLX_FAULT_ERROR };

/* A fault: from emulated time t_from (cycles) on, `count` events of `kind`
 * (NACK the address / set ERROR in an RM reply); DEAD: NACK every address from then on. */
typedef struct mlx_fault {
  int kind;
  uint64_t t_from;
  int count;
} mlx_fault;

/* Where the true field comes from: the emulator's field source, per sensor index. */
typedef void (*mlx_field_fn)(void *ctx, int sensor, uint64_t cycle, double out[3]);

typedef struct mlx90393 {
  avr_t *avr;
  avr_irq_t *irq; /* TWI_IRQ_INPUT, TWI_IRQ_OUTPUT (our side) */
  uint8_t addr;   /* 7-bit */
  int index;      /* sensor index in the field source */
  int units_counts; /* 1: the field source gives counts, 0: tesla */
  double overhead_us; /* added to every conversion (0: the SPEC formula alone) */
  mlx_field_fn field;
  void *field_ctx;
  FILE *log;
  int *violations; /* shared counter */

  /* registers 0x00..0x1F (customer area) */
  uint16_t reg[32];
  /* mode and status */
  uint8_t mode;     /* MLX_ST_BURST / MLX_ST_WOC / MLX_ST_SM or 0 */
  uint8_t rs;       /* RS pending in the next status */
  uint8_t zyxt;     /* axes of the measurement in progress / held */
  int have_data;    /* a measurement has been started and not read out */
  int cfg_error;    /* the last SM was refused (illegal configuration) */
  uint64_t t_start, t_done; /* cycles */
  uint16_t data[4]; /* T, X, Y, Z raw words of the measurement */
  int clip;         /* an axis of it clipped */
  uint64_t burst_period; /* cycles, 0: back to back */
  uint64_t burst_t0;     /* cycle of the SB/SW */

  /* the I2C transaction */
  int selected;      /* 1 write, 2 read, 0 not addressed */
  uint8_t cmd[8];
  int n_cmd;
  uint8_t reply[16];
  int n_reply, i_reply;
  int reply_valid;

  mlx_fault faults[8];
  int n_faults;
  long n_sm, n_rm, n_nack, n_error_injected, n_bytes;
} mlx90393;

void mlx_init(mlx90393 *m, avr_t *avr, uint8_t addr, int index);
/* Connect to the AVR's TWI (port '0'). */
void mlx_attach(mlx90393 *m);
/* Parse "nack:FROM_MS[:N]", "dead:FROM_MS", "error:FROM_MS[:N]"; returns 0 or -1. */
int mlx_add_fault(mlx90393 *m, const char *spec);
/* Conversion time in microseconds of a measurement of `zyxt` at the current registers. */
double mlx_conversion_us(const mlx90393 *m, uint8_t zyxt);
/* 1 if OSR / DIG_FILT / HALLCONF in the registers are a legal combination. */
int mlx_config_legal(uint16_t reg0, uint16_t reg2, char *why, size_t n);

#endif
