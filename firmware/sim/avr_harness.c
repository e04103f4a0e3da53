/* simavr harness: the real firmware ELF on a simulated ATmega2560 at 16 MHz,
 * with the plant model (plant.h) closing the loop around its pins.
 *
 *   UART0          <-> a pty (its path is the first line on stdout)
 *   Timer1/Timer4  -> servo pulse widths and H-bridge duties, read from the
 *                     timer registers; DIR and EN from the port registers
 *   ADC            <- plant_encoder_mv() answered at each conversion start
 *   HX711 DOUT     <- plant_cell_raw(), shifted out on the firmware's SCK edges
 *   e-stop pin     <- stdin command or fault schedule
 *   GPIOR0 marks   -> CPU cycles of each control tick (stats)
 *
 * Pins and timers come from firmware/board/board_pins.h, the header the
 * firmware is built with. Runs in real time (--speed 1), at a multiple of it,
 * or as fast as it can (--speed 0). Fault injection through fault.h.
 * stdin takes one command per line: estop 1|0, fault SPEC, hang (stop the
 * tick interrupt, so the watchdog must reset the chip), state, stats, quit;
 * replies are single JSON lines on stdout. simavr's log goes to stderr.
 *
 * Boot path (--bootloader HEX, see docs/boot.md): the bootloader is loaded
 * into its boot section and the chip starts there, as a Mega's fuses make it
 * (BOOTRST); flash outside it starts erased unless an ELF is given too, so an
 * upload through the bootloader (avrdude -c wiring over the pty) is what puts
 * the application there. With --reset-on-open (implied by --bootloader) a
 * host opening the pty resets the chip, as the DTR pulse of the Mega's
 * USB-serial chip does: the reset sets EXTRF, and bytes that arrive within
 * the crystal's start-up time after it (65 ms) or while the receiver is off
 * are lost. The start-up time is not spent in CPU cycles.
 *
 * What it does not model: the UART's 2-byte hardware buffer overrunning
 * while interrupts are off (simavr's FIFO holds 64 bytes), baud-rate error
 * (simavr also frames every byte with 11 bits, so the link is ~9 % slower
 * than the real 10-bit frames), EEPROM write time (instant here, 3.4 ms a byte
 * on the chip), electrical effects (H-bridge dead time, servo supply sag,
 * ADC source impedance and noise beyond --noise), and HX711 gain/channel
 * selection other than channel A at gain 128. */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <pty.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_io.h>
#include <sim_irq.h>
#include <sim_cycle_timers.h>
#include <avr_adc.h>
#include <avr_eeprom.h>
#include <avr_extint.h>
#include <avr_ioport.h>
#include <avr_uart.h>

#include "board_pins.h"
#include "fault.h"
#include "plant.h"

#if BOARD_TICK_TIMER != BT_3
#error "the hang command assumes the tick on Timer3"
#endif

#define F_CPU 16000000u
#define PLANT_DT_US 500u              /* plant and pin sampling step */
#define HX711_SCK_POWERDOWN_US 60.0   /* SCK high this long powers the HX711 down */
#define RING 8192

/* ---- options ------------------------------------------------------------ */
static const char *opt_elf;
static double opt_speed = 1.0;        /* 1 real time, 0 unlimited */
static double opt_duration;           /* simulated s, 0 forever */
static const char *opt_eeprom;
static const char *opt_stats;
static const char *opt_trace;
static const char *opt_link;
static const char *opt_bootloader;    /* Intel hex of a bootloader, run from its boot section */
static int opt_reset_on_open;         /* a host opening the pty resets the chip (DTR) */
static double opt_noise;
static double opt_q0[CORE_JOINTS];
static int opt_have_q0;
static unsigned opt_seed = 1;
static int opt_watch_stdin;           /* exit when stdin closes (the parent died) */

static avr_t *avr;
static plant_t plant;
static fault_schedule_t sched;
static fault_link_t link_state;
static uint8_t estop_manual;
static volatile sig_atomic_t stop_flag;
static FILE *trace;

static void die(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    fprintf(stderr, "avr_harness: ");
    vfprintf(stderr, fmt, ap);
    fprintf(stderr, "\n");
    va_end(ap);
    exit(2);
}

static double sim_s(void) { return (double)avr->cycle / F_CPU; }

/* ---- byte rings ------------------------------------------------------------ */
typedef struct { uint8_t b[RING]; unsigned head, tail; } ring_t;
static unsigned ring_len(const ring_t *r) { return (r->head - r->tail) % RING; }
static int ring_put(ring_t *r, uint8_t v)
{
    if (ring_len(r) == RING - 1) return 0;
    r->b[r->head] = v; r->head = (r->head + 1) % RING; return 1;
}
static int ring_get(ring_t *r, uint8_t *v)
{
    if (r->head == r->tail) return 0;
    *v = r->b[r->tail]; r->tail = (r->tail + 1) % RING; return 1;
}

/* ---- statistics -------------------------------------------------------------- */
#define HIST_MAX (1u << 20)           /* cycles: 65 ms at 16 MHz */
typedef struct {
    uint32_t hist[HIST_MAX];          /* count per cycle value; the last bin: more */
    uint64_t n, sum, min, max;
} hist_t;

static void hist_add(hist_t *h, uint64_t v)
{
    h->hist[v < HIST_MAX - 1 ? v : HIST_MAX - 1]++;
    if (!h->n || v < h->min) h->min = v;
    if (v > h->max) h->max = v;
    h->n++;
    h->sum += v;
}

static uint64_t hist_quantile(const hist_t *h, double q)
{
    if (!h->n) return 0;
    uint64_t want = (uint64_t)ceil(q * (double)h->n), acc = 0;
    if (want < 1) want = 1;
    for (uint32_t i = 0; i < HIST_MAX; i++) {
        acc += h->hist[i];
        if (acc >= want) return i < HIST_MAX - 1 ? i : h->max;
    }
    return h->max;
}

static void hist_json(FILE *f, const char *name, const hist_t *h)
{
    fprintf(f, "\"%s\":{\"n\":%llu,\"min\":%llu,\"median\":%llu,\"p99\":%llu,\"max\":%llu,\"mean\":%.1f}",
            name, (unsigned long long)h->n, (unsigned long long)h->min,
            (unsigned long long)hist_quantile(h, 0.5), (unsigned long long)hist_quantile(h, 0.99),
            (unsigned long long)h->max, h->n ? (double)h->sum / (double)h->n : 0.0);
}

static hist_t h_core, h_tick, h_rx, h_tx, h_interval;
static uint64_t resets;               /* chip resets after power-on (the watchdog's) */
static double last_reset_s = -1;     /* simulated time of the last of them */
static struct {
    uint64_t rx_bytes, tx_bytes, rx_dropped, tx_dropped, rx_lost_overflow, corrupted;
    uint64_t cell_readings[CORE_LOADCELLS], cell_errors, persist_writes, persist_cycles;
    double estop_at, drives_off_at, estop_latency_us;
    struct timespec wall0;
} st = {.estop_at = -1, .drives_off_at = -1, .estop_latency_us = -1};

/* ---- pins -------------------------------------------------------------------- */
static char port_letter(uint16_t pin_addr)
{
    static const struct { uint16_t a; char l; } t[] = {
        {BP_A, 'A'}, {BP_B, 'B'}, {BP_C, 'C'}, {BP_D, 'D'}, {BP_E, 'E'}, {BP_F, 'F'},
        {BP_G, 'G'}, {BP_H, 'H'}, {BP_J, 'J'}, {BP_K, 'K'}, {BP_L, 'L'}};
    for (unsigned i = 0; i < sizeof t / sizeof t[0]; i++)
        if (t[i].a == pin_addr) return t[i].l;
    die("board_pins.h names an unknown port register 0x%x", pin_addr);
    return 0;
}

static int port_out(uint16_t pin_addr, uint8_t bit)   /* driven high by the firmware */
{
    return (avr->data[pin_addr + 1] >> bit) & 1 && (avr->data[pin_addr + 2] >> bit) & 1;
}

static int port_ddr(uint16_t pin_addr, uint8_t bit) { return (avr->data[pin_addr + 1] >> bit) & 1; }

static avr_irq_t *pin_irq(uint16_t pin_addr, uint8_t bit)
{
    return avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(port_letter(pin_addr)), bit);
}

static int port_index(char l) { return l >= 'J' ? l - 'A' - 1 : l - 'A'; }   /* there is no port I */

/* An input driven from outside: the value also wins over the internal pull-up
 * (simavr re-asserts pull-ups on every PORT write otherwise). */
static struct { uint8_t mask, value; avr_irq_t *irq[8]; } ext[11];
static void drive_pin(uint16_t pin_addr, uint8_t bit, int level)
{
    char l = port_letter(pin_addr);
    int k = port_index(l);
    uint8_t m = (uint8_t)(1u << bit);
    uint8_t value = level ? (uint8_t)(ext[k].value | m) : (uint8_t)(ext[k].value & ~m);
    if (!(ext[k].mask & m) || value != ext[k].value) {
        ext[k].mask |= m;
        ext[k].value = value;
        avr_ioport_external_t e = {.name = (unsigned)l, .mask = ext[k].mask, .value = ext[k].value};
        avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL(l), &e);
    }
    if (!ext[k].irq[bit])
        ext[k].irq[bit] = pin_irq(pin_addr, bit);
    avr_raise_irq(ext[k].irq[bit], level ? 1 : 0);
}

/* ---- the joint slots, from the same table the firmware uses -------------------- */
typedef struct {
    int kind; uint16_t timer; uint8_t ch;
    uint16_t pwm_a; uint8_t pwm_b; uint16_t dir_a; uint8_t dir_b; uint16_t en_a; uint8_t en_b;
    uint8_t adc;
} slot_t;
#define SLOT_ROW(kind, t, ch, pwm, dir, en, adc) \
    {kind, t, ch, BP_ADDR(pwm), BP_BIT(pwm), BP_ADDR(dir), BP_BIT(dir), BP_ADDR(en), BP_BIT(en), adc},
static const slot_t slots[BOARD_MAX_SLOTS] = {BOARD_JOINT_SLOTS(SLOT_ROW)};

static uint16_t rd16(uint16_t a) { return (uint16_t)(avr->data[a] | (avr->data[a + 1] << 8)); }

static unsigned timer_prescale(uint16_t t)
{
    static const unsigned ps[8] = {0, 1, 8, 64, 256, 1024, 0, 0};   /* 6, 7: external clock */
    return ps[avr->data[BT_TCCRB(t)] & 7];
}

static int timer_mode(uint16_t t)
{
    return (avr->data[BT_TCCRA(t)] & 3) | ((avr->data[BT_TCCRB(t)] >> 1) & 0x0C);
}

static int channel_com(uint16_t t, uint8_t ch)
{
    return (avr->data[BT_TCCRA(t)] >> (BT_COM1_BIT(ch) - 1)) & 3;
}

/* Pulse the servo sees, us; 0 for none (pin idle, constant level or no 50 Hz frame). */
static uint16_t servo_pulse_us(const slot_t *s)
{
    unsigned ps = timer_prescale(s->timer);
    if (!ps || timer_mode(s->timer) != 14 || channel_com(s->timer, s->ch) != 2 || !port_ddr(s->pwm_a, s->pwm_b))
        return 0;
    uint32_t top = rd16(BT_ICR(s->timer)), ocr = rd16(BT_OCR(s->timer, s->ch));
    double period_us = (top + 1.0) * ps * 1e6 / F_CPU;
    if (period_us < 5000 || period_us > 40000 || ocr >= top)
        return 0;
    return (uint16_t)lround((ocr + 1.0) * ps * 1e6 / F_CPU);
}

/* Fraction of time the PWM pin is high, per mille. */
static int pwm_duty(const slot_t *s)
{
    if (!port_ddr(s->pwm_a, s->pwm_b))
        return 0;
    int com = channel_com(s->timer, s->ch);
    if (com == 0 || !timer_prescale(s->timer))
        return port_out(s->pwm_a, s->pwm_b) ? 1000 : 0;
    if (com != 2 || timer_mode(s->timer) != 14)
        return 0;   /* not the configuration the board uses: count it as off */
    uint32_t top = rd16(BT_ICR(s->timer)), ocr = rd16(BT_OCR(s->timer, s->ch));
    if (ocr >= top)
        return 1000;
    return (int)lround((ocr + 1.0) * 1000.0 / (top + 1.0));
}

static int joint_enabled(const slot_t *s)
{
    return port_ddr(s->en_a, s->en_b) && port_out(s->en_a, s->en_b) == BOARD_EN_ACTIVE;
}

static plant_drive_t read_drive(void)
{
    plant_drive_t d;
    memset(&d, 0, sizeof d);
    for (int j = 0; j < CORE_JOINTS; j++) {
        const slot_t *s = &slots[j];
        if (!joint_enabled(s))
            continue;
        d.enable = 1;
        if (s->kind == BOARD_SERVO) {
            d.servo_us[j] = servo_pulse_us(s);
        } else {
            int duty = pwm_duty(s);
            int positive = port_out(s->dir_a, s->dir_b) == BOARD_DIR_POSITIVE;
            d.duty[j] = (int16_t)(positive ? duty : -duty);
        }
    }
    return d;
}

static int drives_all_off(const plant_drive_t *d)
{
    for (int j = 0; j < CORE_JOINTS; j++)
        if (d->servo_us[j] || d->duty[j]) return 0;
    for (int j = 0; j < CORE_JOINTS; j++)
        if (joint_enabled(&slots[j])) return 0;
    return 1;
}

/* The instant the last driver enable drops after the e-stop edge (exact, from the pin). */
static uint8_t estop_level = 0xFF;
static void note_drives_off(void)
{
    if (estop_level != 1 || st.drives_off_at >= 0)
        return;
    for (int j = 0; j < CORE_JOINTS; j++)
        if (joint_enabled(&slots[j])) return;
    st.drives_off_at = sim_s();
    st.estop_latency_us = (st.drives_off_at - st.estop_at) * 1e6;
}

static void en_change(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)value; (void)param;
    note_drives_off();
}

/* ---- ADC --------------------------------------------------------------------- */
static avr_irq_t *adc_in[8];

static void adc_trigger(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    union { avr_adc_mux_t mux; uint32_t v; } e = {.v = value};
    if (e.mux.kind != ADC_MUX_SINGLE)
        return;
    for (int j = 0; j < CORE_JOINTS; j++)
        if (slots[j].adc == e.mux.src && e.mux.src < 8) {   /* simavr 1.6 models ADC0..7 */
            if (!adc_in[e.mux.src])
                adc_in[e.mux.src] = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + e.mux.src);
            avr_raise_irq(adc_in[e.mux.src], plant_encoder_mv(&plant, (uint8_t)j));
            return;
        }
}

/* ---- HX711 ------------------------------------------------------------------- */
enum { CELL_CONVERTING, CELL_READY, CELL_SHIFTING };
typedef struct {
    uint16_t sck_a, dout_a; uint8_t sck_b, dout_b;
    int state, pulses;
    uint32_t word;                   /* 24-bit two's complement being shifted out */
    avr_cycle_count_t ready_at, sck_rise;
} cell_t;
#define CELL_ROW(i, sck, dout) {BP_ADDR(sck), BP_ADDR(dout), BP_BIT(sck), BP_BIT(dout), 0, 0, 0, 0, 0},
static cell_t cells[CORE_LOADCELLS] = {BOARD_CELLS(CELL_ROW)};

static avr_cycle_count_t cell_period(void) { return (avr_cycle_count_t)(F_CPU / plant_params.cell_hz); }

static void cell_sck(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    cell_t *c = param;
    int i = (int)(c - cells);
    if ((plant.cell_unplugged_mask | plant.cell_shorted_mask) & (1u << i))
        return;                    /* the wire is off or shorted: the chip is not heard */
    if (value) {
        c->sck_rise = avr->cycle;
        if (c->state == CELL_READY) {
            c->state = CELL_SHIFTING;
            c->pulses = 0;
            c->word = (uint32_t)plant_cell_raw(&plant, (uint8_t)i) & 0xFFFFFFu;
        }
        if (c->state != CELL_SHIFTING) {
            st.cell_errors++;      /* clocked while converting */
            return;
        }
        c->pulses++;
        if (c->pulses <= 24) {
            drive_pin(c->dout_a, c->dout_b, (c->word >> (24 - c->pulses)) & 1);
        } else {                   /* 25th pulse: gain 128 on channel A, DOUT back high */
            drive_pin(c->dout_a, c->dout_b, 1);
            c->state = CELL_CONVERTING;
            c->ready_at = avr->cycle + cell_period();
            st.cell_readings[i]++;
        }
    } else if (c->sck_rise) {
        double high_us = (double)(avr->cycle - c->sck_rise) * 1e6 / F_CPU;
        if (high_us > HX711_SCK_POWERDOWN_US) {   /* the chip powers down and restarts */
            st.cell_errors++;
            c->state = CELL_CONVERTING;
            drive_pin(c->dout_a, c->dout_b, 1);
            c->ready_at = avr->cycle + 4 * cell_period();
        }
    }
}

/* Injected faults: a dead cell stops converting with DOUT high; an unplugged
 * one leaves DOUT undriven, so it reads the pin's pull-up if the firmware set
 * one, else low (a floating input may read either; low is the reading that
 * looks "ready" and clocks out zeros); a shorted one holds DOUT low. */
static void cells_step(void)
{
    for (int i = 0; i < CORE_LOADCELLS; i++) {
        cell_t *c = &cells[i];
        if (plant.cell_shorted_mask & (1u << i)) {
            drive_pin(c->dout_a, c->dout_b, 0);
            c->state = CELL_CONVERTING;
            c->ready_at = avr->cycle + cell_period();
            continue;
        }
        if (plant.cell_unplugged_mask & (1u << i)) {
            int pulled = !port_ddr(c->dout_a, c->dout_b) && ((avr->data[c->dout_a + 2] >> c->dout_b) & 1);
            drive_pin(c->dout_a, c->dout_b, pulled);
            c->state = CELL_CONVERTING;
            c->ready_at = avr->cycle + cell_period();
            continue;
        }
        if ((plant.cell_dead_mask & (1u << i)) && c->state != CELL_SHIFTING) {
            if (c->state == CELL_READY)
                drive_pin(c->dout_a, c->dout_b, 1);
            c->state = CELL_CONVERTING;
            c->ready_at = avr->cycle + cell_period();
            continue;
        }
        if (c->state == CELL_CONVERTING && avr->cycle >= c->ready_at) {
            c->state = CELL_READY;
            drive_pin(c->dout_a, c->dout_b, 0);
        } else if (c->state == CELL_CONVERTING) {
            drive_pin(c->dout_a, c->dout_b, 1);   /* converting: DOUT high (again, after a fault) */
        }
    }
}

/* ---- UART0 <-> pty ------------------------------------------------------------ */
#define RESET_STARTUP_S 0.065         /* crystal start-up after a reset (fuses SUT=11) */
#define UCSR0B 0xC1
#define RXEN0 4
static int pty_master = -1, pty_slave = -1;
static int peer_open;                 /* a host holds the pty open (reset-on-open mode) */
static int reset_pending;             /* the host just opened the port: reset the chip */
static uint64_t opens;                /* host opens seen (reset-on-open mode) */
static double opened_at = -1;         /* simulated time of the last of them */
static avr_flashaddr_t boot_start;    /* first byte of the bootloader, 0 without one */
static ring_t to_avr, to_host;
static int uart_xoff;
static avr_irq_t *uart_in;

static void uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    uint8_t b = (uint8_t)value;
    st.tx_bytes++;
    if (trace) fprintf(trace, "T %llu %02x%s\n", (unsigned long long)avr->cycle, b,
                       boot_start && avr->pc >= boot_start ? " boot" : "");
    if (link_state.mute) { st.tx_dropped++; return; }
    st.corrupted += fault_corrupt(&link_state, &b, 1);
    if (!ring_put(&to_host, b)) st.tx_dropped++;
}

static void uart_xon(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    if (value) uart_xoff = 0;
}

static void uart_xoff_cb(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    if (value) uart_xoff = 1;
}

/* One byte time of the firmware's UART setting (as simavr paces it: 11 bits). */
static avr_cycle_count_t uart_byte_cycles(void)
{
    uint16_t ubrr = (uint16_t)((avr->data[0xC5] & 0x0F) << 8 | avr->data[0xC4]);
    int u2x = (avr->data[0xC0] >> 1) & 1;
    return (avr_cycle_count_t)(ubrr + 1) * (u2x ? 8 : 16) * 11;
}

/* Feeds host bytes to UART0 at the line rate, never past simavr's FIFO. */
static avr_cycle_count_t uart_feed(struct avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)a; (void)param;
    uint8_t b;
    if (!uart_xoff && ring_get(&to_avr, &b)) {
        st.rx_bytes++;
        int starting = opened_at >= 0 && sim_s() < opened_at + RESET_STARTUP_S;
        if (link_state.deaf || starting || !(avr->data[UCSR0B] & (1u << RXEN0))) {
            st.rx_dropped++;
        } else {
            st.corrupted += fault_corrupt(&link_state, &b, 1);
            if (trace) fprintf(trace, "R %llu %02x\n", (unsigned long long)avr->cycle, b);
            avr_raise_irq(uart_in, b);
        }
    }
    return when + uart_byte_cycles();
}

static void pty_open(void)
{
    char name[256];
    if (openpty(&pty_master, &pty_slave, name, NULL, NULL) < 0)
        die("openpty: %s", strerror(errno));
    struct termios t;
    tcgetattr(pty_slave, &t);
    cfmakeraw(&t);
    tcsetattr(pty_slave, TCSANOW, &t);
    fcntl(pty_master, F_SETFL, fcntl(pty_master, F_GETFL) | O_NONBLOCK);
    if (opt_reset_on_open) {     /* the master reads EIO while no host holds the slave open */
        close(pty_slave);
        pty_slave = -1;
    }
    if (opt_link) {
        unlink(opt_link);
        if (symlink(name, opt_link) < 0)
            die("symlink %s: %s", opt_link, strerror(errno));
    }
    printf("%s\n", name);
    fflush(stdout);
}

static void pty_io(void)
{
    uint8_t buf[512];
    /* without reset-on-open the harness keeps the slave open, so a host closing
     * its end is not EOF; with it, EIO means no host has the port open */
    for (;;) {
        unsigned room = RING - 1 - ring_len(&to_avr);
        if (!room) break;
        ssize_t n = read(pty_master, buf, room < sizeof buf ? room : sizeof buf);
        if (opt_reset_on_open) {
            int now_open = !(n < 0 && errno == EIO);
            if (now_open && !peer_open) reset_pending = 1;
            peer_open = now_open;
        }
        if (n <= 0) break;
        for (ssize_t i = 0; i < n; i++) ring_put(&to_avr, buf[i]);
    }
    if (opt_reset_on_open && !peer_open) {   /* nobody listening: the bytes are lost */
        to_host.tail = to_host.head;
        return;
    }
    while (ring_len(&to_host)) {
        unsigned n = 0;
        while (n < sizeof buf && ring_get(&to_host, &buf[n])) n++;
        ssize_t w = write(pty_master, buf, n);
        if (w < (ssize_t)n) {   /* nobody reading and the pty is full: the bytes are lost */
            st.rx_lost_overflow += n - (w > 0 ? (unsigned)w : 0);
            break;
        }
    }
}

/* ---- GPIOR0 marks ------------------------------------------------------------- */
static uint8_t mark;
static avr_cycle_count_t t_tick, t_core, t_rx, t_tx, t_persist, t_last_tick;

static void mark_write(struct avr_t *a, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)param;
    a->data[addr] = v;
    avr_cycle_count_t c = a->cycle;
    switch (v) {
    case BOARD_MARK_TICK:
        if (t_last_tick) hist_add(&h_interval, c - t_last_tick);
        t_last_tick = t_tick = c;
        break;
    case BOARD_MARK_CORE: t_core = c; break;
    case BOARD_MARK_OUT: if (mark == BOARD_MARK_CORE) hist_add(&h_core, c - t_core); break;
    case BOARD_MARK_RX: t_rx = c; break;
    case BOARD_MARK_TX: t_tx = c; break;
    case BOARD_MARK_PERSIST: t_persist = c; break;
    default: break;
    }
    if (mark == BOARD_MARK_OUT && v == BOARD_MARK_IDLE) hist_add(&h_tick, c - t_tick);
    if (mark == BOARD_MARK_RX && v != BOARD_MARK_PERSIST) hist_add(&h_rx, c - t_rx);
    /* core_rx returned (the board's loop marks idle after it; a yield inside
     * it marks a tick or a send and restores the mark): the reply to the
     * frame it handled is queued by then */
    if (trace && mark == BOARD_MARK_RX && v == BOARD_MARK_IDLE)
        fprintf(trace, "D %llu\n", (unsigned long long)c);
    if (mark == BOARD_MARK_TX) hist_add(&h_tx, c - t_tx);
    if (mark == BOARD_MARK_PERSIST && v != BOARD_MARK_PERSIST) {
        st.persist_writes++;
        st.persist_cycles += c - t_persist;
    }
    mark = v;
}

/* ---- sleep: the firmware idles between interrupts; simavr skips those cycles ---- */
static uint64_t sleep_cycles;
static void on_sleep(struct avr_t *a, avr_cycle_count_t how_long)
{
    (void)a;
    sleep_cycles += how_long + 1;   /* pacing is step()'s job, so no usleep here */
}

/* ---- output -------------------------------------------------------------------- */
static double wall_s(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)(t.tv_sec - st.wall0.tv_sec) + 1e-9 * (double)(t.tv_nsec - st.wall0.tv_nsec);
}

static void write_stats(FILE *f)
{
    fprintf(f, "{\"sim_s\":%.6f,\"wall_s\":%.3f,\"joints\":%d,\"f_cpu\":%u,\"cpu_load\":%.4f,", sim_s(), wall_s(),
            CORE_JOINTS, F_CPU, avr->cycle ? 1.0 - (double)sleep_cycles / (double)avr->cycle : 0.0);
    hist_json(f, "core_tick_cycles", &h_core); fputc(',', f);
    hist_json(f, "tick_cycles", &h_tick); fputc(',', f);
    hist_json(f, "tick_interval_cycles", &h_interval); fputc(',', f);
    hist_json(f, "rx_cycles", &h_rx); fputc(',', f);
    hist_json(f, "tx_cycles", &h_tx); fputc(',', f);
    fprintf(f, "\"uart\":{\"byte_cycles\":%llu,\"rx_bytes\":%llu,\"tx_bytes\":%llu,\"rx_dropped\":%llu,"
               "\"tx_dropped\":%llu,\"pty_overflow\":%llu,\"corrupted\":%llu},",
            (unsigned long long)uart_byte_cycles(), (unsigned long long)st.rx_bytes,
            (unsigned long long)st.tx_bytes, (unsigned long long)st.rx_dropped,
            (unsigned long long)st.tx_dropped, (unsigned long long)st.rx_lost_overflow,
            (unsigned long long)st.corrupted);
    fprintf(f, "\"cells\":{\"readings\":[");
    for (int i = 0; i < CORE_LOADCELLS; i++)
        fprintf(f, "%s%llu", i ? "," : "", (unsigned long long)st.cell_readings[i]);
    fprintf(f, "],\"errors\":%llu},", (unsigned long long)st.cell_errors);
    fprintf(f, "\"persist\":{\"writes\":%llu,\"cycles\":%llu},", (unsigned long long)st.persist_writes,
            (unsigned long long)st.persist_cycles);
    fprintf(f, "\"opens\":%llu,\"opened_at\":%.6f,\"in_bootloader\":%d,", (unsigned long long)opens, opened_at,
            boot_start && avr->pc >= boot_start);
    fprintf(f, "\"resets\":%llu,\"reset_at\":%.6f,\"estop_latency_us\":%.1f}\n", (unsigned long long)resets,
            last_reset_s, st.estop_latency_us);
}

static void write_state(FILE *f)
{
    plant_drive_t d = read_drive();
    fprintf(f, "{\"t\":%.6f,\"q_deg\":[", sim_s());
    for (int j = 0; j < CORE_JOINTS; j++) fprintf(f, "%s%.4f", j ? "," : "", plant.q[j] * 180.0 / M_PI);
    fprintf(f, "],\"v_deg_s\":[");
    for (int j = 0; j < CORE_JOINTS; j++) fprintf(f, "%s%.4f", j ? "," : "", plant.v[j] * 180.0 / M_PI);
    fprintf(f, "],\"force_n\":[");
    for (int i = 0; i < CORE_LOADCELLS; i++) fprintf(f, "%s%.3f", i ? "," : "", plant.force[i]);
    fprintf(f, "],\"enable\":%d,\"servo_us\":[", d.enable);
    for (int j = 0; j < CORE_JOINTS; j++) fprintf(f, "%s%u", j ? "," : "", d.servo_us[j]);
    fprintf(f, "],\"duty\":[");
    for (int j = 0; j < CORE_JOINTS; j++) fprintf(f, "%s%d", j ? "," : "", d.duty[j]);
    fprintf(f, "],\"estop\":%d,\"drives_off\":%d,\"estop_latency_us\":%.1f}\n",
            estop_manual || link_state.estop, drives_all_off(&d), st.estop_latency_us);
}

/* ---- stdin commands ---------------------------------------------------------------- */
static char cmd_buf[512];
static size_t cmd_len;
static int stdin_open = 1;

static void command(char *line)
{
    char err[160];
    if (!strncmp(line, "estop", 5)) {
        estop_manual = atoi(line + 5) ? 1 : 0;
        printf("{\"ok\":\"estop\",\"t\":%.6f,\"estop\":%d}\n", sim_s(), estop_manual);
    } else if (!strncmp(line, "fault ", 6)) {
        /* times in a command are relative to now */
        fault_schedule_t one;
        fault_link_t dummy;
        fault_init(&one, &dummy, 0);
        if (fault_parse(&one, line + 6, err, sizeof err) < 0) {
            for (char *c = err; *c; c++)
                if (*c == '"' || *c == '\\') *c = '\'';
            printf("{\"error\":\"%s\"}\n", err);
        } else {
            double now = sim_s();
            for (int i = 0; i < one.n; i++) {
                one.ev[i].t += now;
                if (sched.n < FAULT_MAX_EVENTS) sched.ev[sched.n++] = one.ev[i];
            }
            /* keep the pending part in time order */
            for (int i = sched.next + 1; i < sched.n; i++)
                for (int k = i; k > sched.next && sched.ev[k - 1].t > sched.ev[k].t; k--) {
                    fault_event_t tmp = sched.ev[k]; sched.ev[k] = sched.ev[k - 1]; sched.ev[k - 1] = tmp;
                }
            printf("{\"ok\":\"fault\",\"t\":%.6f,\"events\":%d}\n", now, one.n);
        }
    } else if (!strcmp(line, "hang")) {
        /* a hung control loop: the tick interrupt stops, so the watchdog is no longer fed */
        avr->data[0x71] = 0;   /* TIMSK3: board_tick.c's interrupt mask */
        printf("{\"ok\":\"hang\",\"t\":%.6f}\n", sim_s());
    } else if (!strcmp(line, "state")) {
        write_state(stdout);
    } else if (!strcmp(line, "stats")) {
        write_stats(stdout);
    } else if (!strcmp(line, "quit")) {
        stop_flag = 1;
        printf("{\"ok\":\"quit\"}\n");
    } else if (line[0]) {
        for (char *c = line; *c; c++)
            if (*c == '"' || *c == '\\' || (unsigned char)*c < ' ') *c = '?';
        printf("{\"error\":\"unknown command: %s (estop 1|0, fault SPEC, hang, state, stats, quit)\"}\n", line);
    }
    fflush(stdout);
}

static void stdin_poll(void)
{
    if (!stdin_open) return;
    char buf[256];
    ssize_t n = read(0, buf, sizeof buf);
    if (n == 0) {                 /* no controller any more */
        stdin_open = 0;
        if (opt_watch_stdin) stop_flag = 1;
        return;
    }
    for (ssize_t i = 0; i < n; i++) {
        if (buf[i] == '\n') {
            cmd_buf[cmd_len] = 0;
            command(cmd_buf);
            cmd_len = 0;
        } else if (cmd_len < sizeof cmd_buf - 1) {
            cmd_buf[cmd_len++] = buf[i];
        }
    }
}

/* ---- the periodic step: faults, inputs to the firmware, plant, host link, pace ---------- */

static avr_cycle_count_t step(struct avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)a; (void)param;
    double t = sim_s();
    fault_apply(&sched, t, &plant, &link_state);

    uint8_t asserted = estop_manual || link_state.estop;
    if (asserted != estop_level) {
        estop_level = asserted;
        drive_pin(BP_ADDR(BOARD_PIN_ESTOP), BP_BIT(BOARD_PIN_ESTOP), asserted ? BOARD_ESTOP_ACTIVE : !BOARD_ESTOP_ACTIVE);
        if (asserted) {
            st.estop_at = t;
            st.drives_off_at = -1;
            st.estop_latency_us = -1;
            note_drives_off();     /* already off: zero */
        }
    }
    plant_drive_t d = read_drive();
    plant_step(&plant, &d, PLANT_DT_US * 1e-6);
    cells_step();
    pty_io();
    stdin_poll();
    if (opt_duration > 0 && t >= opt_duration) stop_flag = 1;
    if (opt_speed > 0) {
        double ahead = t / opt_speed - wall_s();
        if (ahead > 0.002) {
            struct timespec ts = {0, (long)(ahead * 1e9)};
            nanosleep(&ts, NULL);
        }
    }
    return when + (avr_cycle_count_t)PLANT_DT_US * (F_CPU / 1000000u);
}

/* ---- a reset of the chip (the watchdog's): simavr clears the I/O space and
 * every cycle timer, so the harness re-arms its own and re-drives its inputs ---- */
static void (*chip_reset)(struct avr_t *a);

static void on_reset(struct avr_t *a)
{
    if (chip_reset) chip_reset(a);
    resets++;
    last_reset_s = sim_s();
    uart_xoff = 0;
    mark = BOARD_MARK_IDLE;
    t_last_tick = 0;
    estop_level = 0xFF;                 /* step() drives the e-stop pin again */
    memset(ext, 0, sizeof ext);
    for (int i = 0; i < CORE_LOADCELLS; i++) {
        cells[i].state = CELL_CONVERTING;
        cells[i].sck_rise = 0;
        cells[i].ready_at = a->cycle + cell_period();
        drive_pin(cells[i].dout_a, cells[i].dout_b, 1);
    }
    avr_cycle_timer_register(a, 1, step, NULL);
    avr_cycle_timer_register(a, 1, uart_feed, NULL);
}

/* ---- main ------------------------------------------------------------------------------ */
static void on_signal(int s) { (void)s; stop_flag = 1; }

static void logger(struct avr_t *a, const int level, const char *fmt, va_list ap)
{
    (void)a;
    if (level <= LOG_WARNING) vfprintf(stderr, fmt, ap);
}

static void usage(void)
{
    fprintf(stderr,
            "usage: avr_harness [options] FIRMWARE.elf\n"
            "  --speed X       simulated seconds per wall second (1 real time, 0 as fast as possible)\n"
            "  --duration S    stop after S simulated seconds\n"
            "  --fault SPEC    fault schedule (fault.h grammar, e.g. estop@4s encoder2:rail@3.5s), repeatable\n"
            "  --q0 A,B,C      initial joint angles, deg (default: middle of each range)\n"
            "  --noise C       encoder noise, counts RMS\n"
            "  --seed N        corruption and noise seed\n"
            "  --eeprom FILE   load EEPROM from FILE (if it exists) and save it back at exit\n"
            "  --stats FILE    write cycle and link statistics as JSON at exit\n"
            "  --trace FILE    log every UART byte: R|T cycle hex (R: the byte enters the\n"
            "                  line; the firmware can read it one byte time later), D cycle\n"
            "                  (core_rx returned: replies to what it handled are queued),\n"
            "                  O cycle (the host opened the port)\n"
            "  --link PATH     also make PATH a symlink to the pty\n"
            "  --watch-stdin   exit when stdin closes (else keep serving)\n"
            "  --bootloader HEX  start from this bootloader (Intel hex) in the boot section;\n"
            "                  FIRMWARE.elf is then optional (flash starts erased without it)\n"
            "  --reset-on-open a host opening the pty resets the chip, as DTR does on a Mega\n"
            "                  (implied by --bootloader)\n"
            "stdin commands: estop 1|0, fault SPEC (times from now), hang, state, stats, quit\n");
    exit(2);
}

static void parse_args(int argc, char **argv)
{
    char err[160];
    fault_init(&sched, &link_state, opt_seed);
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
#define NEED() do { if (!v) usage(); i++; } while (0)
        if (!strcmp(a, "--speed")) { NEED(); opt_speed = atof(v); }
        else if (!strcmp(a, "--duration")) { NEED(); opt_duration = atof(v); }
        else if (!strcmp(a, "--fault")) {
            NEED();
            if (fault_parse(&sched, v, err, sizeof err) < 0) die("--fault: %s", err);
        }
        else if (!strcmp(a, "--q0")) {
            NEED();
            char *s = (char *)v, *end;
            for (int j = 0; j < CORE_JOINTS; j++) {
                opt_q0[j] = strtod(s, &end) * M_PI / 180.0;
                if (end == s) die("--q0 wants %d comma-separated angles in degrees", CORE_JOINTS);
                s = *end == ',' ? end + 1 : end;
            }
            opt_have_q0 = 1;
        }
        else if (!strcmp(a, "--noise")) { NEED(); opt_noise = atof(v); }
        else if (!strcmp(a, "--seed")) { NEED(); opt_seed = (unsigned)strtoul(v, NULL, 0); link_state.rng = opt_seed; }
        else if (!strcmp(a, "--eeprom")) { NEED(); opt_eeprom = v; }
        else if (!strcmp(a, "--stats")) { NEED(); opt_stats = v; }
        else if (!strcmp(a, "--trace")) { NEED(); opt_trace = v; }
        else if (!strcmp(a, "--link")) { NEED(); opt_link = v; }
        else if (!strcmp(a, "--watch-stdin")) opt_watch_stdin = 1;
        else if (!strcmp(a, "--bootloader")) { NEED(); opt_bootloader = v; opt_reset_on_open = 1; }
        else if (!strcmp(a, "--reset-on-open")) opt_reset_on_open = 1;
        else if (a[0] == '-') usage();
        else opt_elf = a;
#undef NEED
    }
    if (!opt_elf && !opt_bootloader) usage();
}

/* Intel hex records 00 (data), 01 (end), 02 (segment) and 04 (linear base)
 * into flash; returns the lowest address written. */
static avr_flashaddr_t load_ihex(const char *path)
{
    FILE *f = fopen(path, "r");
    if (!f) die("cannot read the bootloader %s: %s", path, strerror(errno));
    char line[600];
    uint32_t base = 0, low = UINT32_MAX;
    int lineno = 0;
    while (fgets(line, sizeof line, f)) {
        lineno++;
        if (line[0] != ':') continue;
        unsigned n, addr, type, sum = 0;
        if (sscanf(line + 1, "%2x%4x%2x", &n, &addr, &type) != 3 || strlen(line) < 11 + 2 * n)
            die("%s:%d: not an Intel hex record", path, lineno);
        uint8_t data[256];
        for (unsigned i = 0; i < n + 5; i++) {
            unsigned v;
            sscanf(line + 1 + 2 * i, "%2x", &v);
            sum += v;
            if (i >= 4 && i < n + 4) data[i - 4] = (uint8_t)v;
        }
        if (sum & 0xFF) die("%s:%d: checksum error", path, lineno);
        if (type == 0) {
            uint32_t at = base + addr;
            if (at + n > avr->flashend + 1) die("%s:%d: address 0x%x is past the flash", path, lineno, at);
            memcpy(avr->flash + at, data, n);
            if (at < low) low = at;
        } else if (type == 1) {
            break;
        } else if (type == 2) {
            base = (uint32_t)(data[0] << 8 | data[1]) << 4;
        } else if (type == 4) {
            base = (uint32_t)(data[0] << 8 | data[1]) << 16;
        }
    }
    fclose(f);
    if (low == UINT32_MAX) die("%s holds no data", path);
    return low;
}

static void eeprom_io(int save)
{
    static uint8_t ee[BOARD_EEPROM_SIZE];
    avr_eeprom_desc_t d = {.ee = ee, .offset = 0, .size = sizeof ee};
    if (save) {
        avr_ioctl(avr, AVR_IOCTL_EEPROM_GET, &d);   /* simavr 1.6 returns -1 even when it copied */
        FILE *f = fopen(opt_eeprom, "wb");
        if (!f) { fprintf(stderr, "avr_harness: cannot write %s: %s\n", opt_eeprom, strerror(errno)); return; }
        fwrite(d.ee, 1, d.size, f);
        fclose(f);
    } else {
        FILE *f = fopen(opt_eeprom, "rb");
        if (!f) return;               /* first run: blank EEPROM (0xFF) */
        size_t n = fread(ee, 1, sizeof ee, f);
        fclose(f);
        if (n) { d.size = (uint32_t)n; avr_ioctl(avr, AVR_IOCTL_EEPROM_SET, &d); }
    }
}

int main(int argc, char **argv)
{
    parse_args(argc, argv);
    avr_global_logger_set(logger);
    setvbuf(stdout, NULL, _IOLBF, 0);
    clock_gettime(CLOCK_MONOTONIC, &st.wall0);

    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (opt_elf && elf_read_firmware(opt_elf, &fw) != 0)
        die("cannot read %s (build it with make firmware)", opt_elf);
    avr = avr_make_mcu_by_name("atmega2560");
    if (!avr) die("simavr has no atmega2560");
    avr_init(avr);
    if (opt_elf)
        avr_load_firmware(avr, &fw);
    if (opt_bootloader) {
        boot_start = load_ihex(opt_bootloader);
        avr->codeend = avr->flashend;
        avr->reset_pc = avr->pc = boot_start;
    }
    avr->data[0x54] |= 1u << 0;    /* MCUSR: PORF, as at power-on */
    avr->frequency = F_CPU;        /* the ELF has no .mmcu section */
    avr->vcc = avr->avcc = avr->aref = 5000;
    avr->sleep = on_sleep;
    /* a low INT pin in level mode (the e-stop's, before setup() picks edges)
     * would otherwise be polled by simavr every cycle */
    for (uint8_t i = 0; i < 8; i++)
        avr_extint_set_strict_lvl_trig(avr, i, 0);

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), uart_xon, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), uart_xoff_cb, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_OUT_TRIGGER), adc_trigger, NULL);
    for (int i = 0; i < CORE_LOADCELLS; i++) {
        avr_irq_register_notify(pin_irq(cells[i].sck_a, cells[i].sck_b), cell_sck, &cells[i]);
        drive_pin(cells[i].dout_a, cells[i].dout_b, 1);
        cells[i].ready_at = cell_period();
    }
    avr_register_io_write(avr, BOARD_MARK_ADDR, mark_write, NULL);
    for (int j = 0; j < CORE_JOINTS; j++)
        avr_irq_register_notify(pin_irq(slots[j].en_a, slots[j].en_b), en_change, NULL);

    plant_init(&plant, opt_have_q0 ? opt_q0 : NULL);
    plant.enc_noise = opt_noise;
    if (opt_seed) plant.rng = opt_seed;
    if (opt_eeprom) eeprom_io(0);
    if (opt_trace && !(trace = fopen(opt_trace, "w")))
        die("cannot write %s: %s", opt_trace, strerror(errno));

    fcntl(0, F_SETFL, fcntl(0, F_GETFL) | O_NONBLOCK);
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    signal(SIGPIPE, SIG_IGN);
    pty_open();

    avr_cycle_timer_register(avr, 1, step, NULL);
    avr_cycle_timer_register(avr, 1, uart_feed, NULL);
    chip_reset = avr->reset;
    avr->reset = on_reset;
    int state = cpu_Running;
    while (!stop_flag && state != cpu_Done && state != cpu_Crashed) {
        state = avr_run(avr);
        if (reset_pending) {       /* the host opened the port: DTR pulses the reset pin */
            reset_pending = 0;
            opens++;
            opened_at = sim_s();
            if (trace) fprintf(trace, "O %llu\n", (unsigned long long)avr->cycle);
            avr_reset(avr);
            avr->data[0x54] |= 1u << 1;    /* MCUSR: EXTRF */
        }
    }
    if (state == cpu_Crashed)
        fprintf(stderr, "avr_harness: the firmware crashed at pc 0x%x\n", avr->pc);

    if (opt_eeprom) eeprom_io(1);
    if (opt_stats) {
        FILE *f = fopen(opt_stats, "w");
        if (f) { write_stats(f); fclose(f); }
    }
    if (trace) fclose(trace);
    if (opt_link) unlink(opt_link);
    return state == cpu_Crashed ? 1 : 0;
}
