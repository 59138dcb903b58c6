/* hallemu: the emulated board. Runs a firmware .elf (the sketch as `make` builds it) on
 * simavr's ATmega328P at 16 MHz with MLX90393 models on its TWI bus, fed true fields from a
 * file or pipe; the UART's bytes go to stdout, a file or a pty.
 *
 *   hallemu [options] build/hallnb_fw.elf
 *     --fields FILE|-      field source (default: zero field); see firmware/README.md
 *     --sensors LIST       7-bit addresses of the models (default 0x0C,0x0D,0x0E)
 *     --seconds S          emulated seconds to run, the output ending at the last complete
 *                          line (default: until the output is closed)
 *     --speed X            pace at X times real time (default 0: as fast as it runs)
 *     --out FILE|-         the UART's bytes (default -: stdout)
 *     --pty                the UART's bytes to a new pty; its path is printed on stdout
 *     --log FILE           the model's log (measurements, NACKs, violations, line ends)
 *     --fault ADDR:KIND:FROM_MS[:N]  nack (N address NACKs), dead (no answer from FROM_MS
 *                          on), error (ERROR bit in N RM replies); repeatable
 *     --overhead-us U      added to every conversion time (default 0: SPEC's formula)
 *     --strict             exit status 3 if the model saw any violation
 *
 * The log's lines (times in CPU cycles, 16 per microsecond): `sm CYCLE ADDR ZYXT CONV_US`,
 * `rm CYCLE ADDR STATUS X Y Z SM_CYCLE` (counts after the RES offset), `wr CYCLE ADDR REG
 * VALUE ok|refused`, `nack CYCLE ADDR`, `violation CYCLE ADDR TEXT`, `line CYCLE LENGTH`
 * (the UART's line end written), `end CYCLE key=value ...`.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_uart.h"
#include "mlx90393_model.h"
#include "sim_avr.h"
#include "sim_elf.h"

#define MAX_SENSORS 4

/* ----------------------------------------------------------------- field source */
typedef struct fields {
  FILE *f;
  const char *name;
  long line_no;
  int n;            /* sensors */
  int units_counts; /* from the "# units=" header: counts or tesla (default) */
  int eof;
  double t_cur, cur[MAX_SENSORS][3];
  double t_next, next[MAX_SENSORS][3];
  int have_cur, have_next;
} fields;

static void die(const char *fmt, const char *a, long b) {
  fprintf(stderr, "hallemu: ");
  fprintf(stderr, fmt, a, b);
  fputc('\n', stderr);
  exit(2);
}

/* Read the next data row into `next`; returns 0 at the end of the stream. */
static int fields_read(fields *s) {
  char buf[4096];
  while (fgets(buf, sizeof buf, s->f)) {
    ++s->line_no;
    char *p = buf;
    while (*p == ' ' || *p == '\t') ++p;
    if (*p == '#') {
      if (strstr(p, "units=counts")) s->units_counts = 1;
      else if (strstr(p, "units=tesla")) s->units_counts = 0;
      else if (strstr(p, "units=")) die("%s line %ld: expected units=counts or units=tesla", s->name, s->line_no);
      continue;
    }
    if (*p == '\n' || *p == '\r' || !*p) continue;
    double v[1 + 3 * MAX_SENSORS];
    int k = 0;
    char *end;
    while (k < 1 + 3 * MAX_SENSORS) {
      double x = strtod(p, &end);
      if (end == p) break;
      v[k++] = x;
      p = end;
    }
    while (*p == ' ' || *p == '\t' || *p == '\r' || *p == '\n') ++p;
    if (*p || k != 1 + 3 * s->n) {
      char want[64];
      snprintf(want, sizeof want, "%d numbers (t_s, then x y z per sensor)", 1 + 3 * s->n);
      fprintf(stderr, "hallemu: %s line %ld: expected %s, got %d%s\n", s->name, s->line_no,
              want, k, *p ? " and text" : "");
      exit(2);
    }
    if (s->have_next && v[0] < s->t_next)
      die("%s line %ld: expected times in increasing order", s->name, s->line_no);
    s->t_next = v[0];
    for (int i = 0; i < s->n; ++i)
      for (int j = 0; j < 3; ++j) s->next[i][j] = v[1 + 3 * i + j];
    s->have_next = 1;
    return 1;
  }
  s->eof = 1;
  return 0;
}

/* The field at `cycle`: the last row at or before it (zero-order hold; the first row
 * before the first time). */
static void field_at(void *ctx, int sensor, uint64_t cycle, double out[3]) {
  fields *s = (fields *)ctx;
  double t = (double)cycle / 16e6;
  if (!s->have_cur && s->have_next) {
    s->t_cur = s->t_next;
    memcpy(s->cur, s->next, sizeof s->cur);
    s->have_cur = 1;
    s->have_next = 0;
    if (!s->eof) fields_read(s);
  }
  while (s->have_next && s->t_next <= t) {
    s->t_cur = s->t_next;
    memcpy(s->cur, s->next, sizeof s->cur);
    s->have_next = 0;
    if (!s->eof) fields_read(s);
  }
  for (int j = 0; j < 3; ++j) out[j] = s->have_cur ? s->cur[sensor][j] : 0.0;
}

/* ----------------------------------------------------------------- UART */
typedef struct uart_out {
  int fd;
  FILE *log;
  avr_t *avr;
  unsigned char buf[512];
  size_t n;
  size_t line_len;
  int closed;
} uart_out;

static void out_flush(uart_out *o) {
  size_t done = 0;
  while (done < o->n && !o->closed) {
    ssize_t w = write(o->fd, o->buf + done, o->n - done);
    if (w < 0) {
      if (errno == EINTR) continue;
      o->closed = 1; /* EPIPE: the reader went away */
      break;
    }
    done += (size_t)w;
  }
  o->n = 0;
}

static void uart_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  uart_out *o = (uart_out *)param;
  o->buf[o->n++] = (unsigned char)value;
  ++o->line_len;
  if (value == '\n') {
    if (o->log)
      fprintf(o->log, "line %llu %zu\n", (unsigned long long)o->avr->cycle, o->line_len);
    o->line_len = 0;
  }
  if (value == '\n' || o->n == sizeof o->buf) out_flush(o);
}

static int open_pty(void) {
  int fd = posix_openpt(O_RDWR | O_NOCTTY);
  if (fd < 0 || grantpt(fd) || unlockpt(fd)) {
    perror("hallemu: pty");
    exit(2);
  }
  const char *name = ptsname(fd);
  int slave = open(name, O_RDWR | O_NOCTTY); /* kept open: writes never fail for lack of a reader */
  struct termios t;
  if (slave >= 0 && tcgetattr(slave, &t) == 0) {
    cfmakeraw(&t);
    tcsetattr(slave, TCSANOW, &t);
  }
  printf("%s\n", name);
  fflush(stdout);
  return fd;
}

/* simavr's own messages ("Loaded ... .text", traces) would mix with the UART's bytes on
 * stdout: only its errors pass, to stderr. */
static void quiet_logger(avr_t *avr, const int level, const char *fmt, va_list ap) {
  (void)avr;
  if (level <= LOG_ERROR) vfprintf(stderr, fmt, ap);
}

/* simavr 1.6 counts a parity bit in every character, parity or not (11 bits for 8N1): the
 * sketch's Serial is 8N1, so the character time is corrected to 10 bits, the hardware's. */
static avr_uart_t *find_uart(avr_t *avr) {
  for (avr_io_t *io = avr->io_port; io; io = io->next)
    if (io->kind && !strcmp(io->kind, "uart") && ((avr_uart_t *)io)->name == '0')
      return (avr_uart_t *)io;
  return NULL;
}

static void fix_uart_timing(avr_uart_t *u, avr_cycle_count_t *seen) {
  if (!u || u->cycles_per_byte == *seen) return;
  if (u->cycles_per_byte % 11 == 0) u->cycles_per_byte = u->cycles_per_byte / 11 * 10;
  *seen = u->cycles_per_byte;
}

/* ----------------------------------------------------------------- main */
static double wall(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

int main(int argc, char **argv) {
  const char *elf = NULL, *fields_path = NULL, *out_path = "-", *log_path = NULL;
  const char *fault_spec[16];
  int n_fault = 0, use_pty = 0, strict = 0;
  double seconds = -1, speed = 0, overhead = 0;
  uint8_t addrs[MAX_SENSORS] = {0x0C, 0x0D, 0x0E};
  int n_sensors = 3;

  for (int i = 1; i < argc; ++i) {
    const char *a = argv[i];
    const char *val = i + 1 < argc ? argv[i + 1] : NULL;
#define NEED()                                                  \
  do {                                                          \
    if (!val) die("option %s: expected a value%.0ld", a, 0L);   \
    ++i;                                                        \
  } while (0)
    if (!strcmp(a, "--fields")) { NEED(); fields_path = val; }
    else if (!strcmp(a, "--out")) { NEED(); out_path = val; }
    else if (!strcmp(a, "--log")) { NEED(); log_path = val; }
    else if (!strcmp(a, "--seconds")) { NEED(); seconds = atof(val); }
    else if (!strcmp(a, "--speed")) { NEED(); speed = atof(val); }
    else if (!strcmp(a, "--overhead-us")) { NEED(); overhead = atof(val); }
    else if (!strcmp(a, "--pty")) use_pty = 1;
    else if (!strcmp(a, "--strict")) strict = 1;
    else if (!strcmp(a, "--fault")) { NEED(); if (n_fault < 16) fault_spec[n_fault++] = val; }
    else if (!strcmp(a, "--sensors")) {
      NEED();
      n_sensors = 0;
      char *copy = strdup(val), *tok, *save;
      for (tok = strtok_r(copy, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) {
        char *end;
        long v = strtol(tok, &end, 0);
        if (*end || v < 0 || v > 0x7F || n_sensors == MAX_SENSORS)
          die("--sensors: expected up to 4 addresses such as 0x0C,0x0D, got %s%.0ld", val, 0L);
        addrs[n_sensors++] = (uint8_t)v;
      }
      free(copy);
    } else if (a[0] == '-' && a[1]) die("unknown option %s%.0ld", a, 0L);
    else elf = a;
  }
  if (!elf) die("expected a firmware .elf (usage: hallemu [options] FIRMWARE.elf)%s%.0ld", "", 0L);

  signal(SIGPIPE, SIG_IGN);
  avr_global_logger_set(quiet_logger);
  elf_firmware_t fw;
  memset(&fw, 0, sizeof fw);
  if (elf_read_firmware(elf, &fw)) die("%s: cannot read the firmware%.0ld", elf, 0L);
  avr_t *avr = avr_make_mcu_by_name("atmega328p");
  if (!avr) die("simavr has no atmega328p%s%.0ld", "", 0L);
  avr_init(avr);
  avr->log = 0; /* simavr's own chatter (unknown I/O, TWI traces) off */
  avr_load_firmware(avr, &fw);
  avr->frequency = 16000000;

  FILE *log = NULL;
  if (log_path) {
    log = fopen(log_path, "w");
    if (!log) die("--log %s: cannot open%.0ld", log_path, 0L);
    fprintf(log, "# hallemu f_cpu=16000000 sensors=%d\n", n_sensors);
  }

  fields src;
  memset(&src, 0, sizeof src);
  src.n = n_sensors;
  if (fields_path) {
    src.name = fields_path;
    src.f = strcmp(fields_path, "-") ? fopen(fields_path, "r") : stdin;
    if (!src.f) die("--fields %s: cannot open%.0ld", fields_path, 0L);
    fields_read(&src);
  }

  int violations = 0;
  mlx90393 sens[MAX_SENSORS];
  for (int i = 0; i < n_sensors; ++i) {
    mlx_init(&sens[i], avr, addrs[i], i);
    sens[i].field = fields_path ? field_at : NULL;
    sens[i].field_ctx = &src;
    sens[i].units_counts = src.units_counts;
    sens[i].overhead_us = overhead;
    sens[i].log = log;
    sens[i].violations = &violations;
    mlx_attach(&sens[i]);
  }
  for (int k = 0; k < n_fault; ++k) {
    char buf[64];
    const char *s = fault_spec[k], *colon = strchr(s, ':');
    long addr = colon ? strtol(s, NULL, 0) : -1;
    int ok = 0;
    for (int i = 0; i < n_sensors && colon; ++i)
      if (sens[i].addr == addr) {
        snprintf(buf, sizeof buf, "%s", colon + 1);
        ok = mlx_add_fault(&sens[i], buf) == 0;
      }
    if (!ok)
      die("--fault %s: expected ADDR:nack|dead|error:FROM_MS[:N] with ADDR a modelled sensor%.0ld",
          s, 0L);
  }

  uart_out out;
  memset(&out, 0, sizeof out);
  out.avr = avr;
  out.log = log;
  if (use_pty) out.fd = open_pty();
  else if (!strcmp(out_path, "-")) out.fd = 1;
  else if ((out.fd = open(out_path, O_WRONLY | O_CREAT | O_TRUNC, 0644)) < 0)
    die("--out %s: cannot open%.0ld", out_path, 0L);
  uint32_t flags = 0;
  avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
  flags &= ~AVR_UART_FLAG_STDIO;
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                          uart_hook, &out);

  uint64_t limit = seconds >= 0 ? (uint64_t)(seconds * 16e6) : UINT64_MAX;
  double t0 = wall();
  uint64_t next_pace = 16000;
  int state = cpu_Running;
  avr_uart_t *uart = find_uart(avr);
  avr_cycle_count_t uart_seen = 0;
  while (avr->cycle < limit && !out.closed) {
    state = avr_run(avr);
    fix_uart_timing(uart, &uart_seen);
    if (state == cpu_Done || state == cpu_Crashed) break;
    if (speed > 0 && avr->cycle >= next_pace) {
      next_pace = avr->cycle + 16000; /* every emulated millisecond */
      double ahead = (double)avr->cycle / 16e6 / speed - (wall() - t0);
      if (ahead > 0.002) usleep((useconds_t)(ahead * 1e6));
    }
  }
  /* --seconds ends the output at the last complete line (a line cut at the limit is not
   * sent; bytes before it already went out at each line end). */
  if (avr->cycle >= limit) {
    size_t keep = out.n;
    while (keep && out.buf[keep - 1] != '\n') --keep;
    out.n = keep;
  }
  out_flush(&out);
  if (log) {
    fprintf(log, "end %llu violations=%d state=%d", (unsigned long long)avr->cycle, violations,
            state);
    for (int i = 0; i < n_sensors; ++i)
      fprintf(log, " 0x%02X:sm=%ld,rm=%ld,nack=%ld,error=%ld,i2c_bytes=%ld", sens[i].addr,
              sens[i].n_sm, sens[i].n_rm, sens[i].n_nack, sens[i].n_error_injected,
              sens[i].n_bytes);
    fprintf(log, " wall_s=%.3f\n", wall() - t0);
    fclose(log);
  }
  if (state == cpu_Crashed) {
    fprintf(stderr, "hallemu: the firmware crashed at cycle %llu\n",
            (unsigned long long)avr->cycle);
    return 4;
  }
  if (strict && violations) {
    fprintf(stderr, "hallemu: %d violations of the MLX90393's protocol (see the log)\n",
            violations);
    return 3;
  }
  return 0;
}
