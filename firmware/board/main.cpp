/* The Arduino Mega firmware: setup() brings the hardware up in a safe state
 * and the core to boot state; loop() runs the control tick when the timer
 * says so and otherwise moves serial bytes and samples sensors, never
 * waiting on anything. With nothing left to do it sleeps in idle mode until
 * the next interrupt (tick, serial, ADC conversion, Timer0): every timer and
 * the UART keep running, and the tick starts without the delay of a busy
 * loop pass. */
#include <Arduino.h>
#include <avr/sleep.h>
#include <avr/wdt.h>

extern "C" {
#include "board.h"
#include "board_gpio.h"
#include "core.h"
#include "yield.h"
}

#if BOARD_WDT_MS == 15
#define WDT_TIMEOUT WDTO_15MS
#elif BOARD_WDT_MS == 30
#define WDT_TIMEOUT WDTO_30MS
#elif BOARD_WDT_MS == 60
#define WDT_TIMEOUT WDTO_60MS
#elif BOARD_WDT_MS == 120
#define WDT_TIMEOUT WDTO_120MS
#elif BOARD_WDT_MS == 250
#define WDT_TIMEOUT WDTO_250MS
#elif BOARD_WDT_MS == 500
#define WDT_TIMEOUT WDTO_500MS
#elif BOARD_WDT_MS == 1000
#define WDT_TIMEOUT WDTO_1S
#elif BOARD_WDT_MS == 2000
#define WDT_TIMEOUT WDTO_2S
#else
#error "BOARD_WDT_MS must be one of the AVR watchdog periods"
#endif

static core_inputs_t in;
static core_outputs_t out;
static uint32_t period_us;
static uint8_t wiring_bad;   /* 1 + joint whose wired actuator differs from the configuration */
static uint8_t adc_stale[CORE_JOINTS];   /* ticks in a row without a new conversion */

static void run_tick(uint8_t periods)
{
    BOARD_MARK(BOARD_MARK_TICK);
    for (uint8_t i = 1; i < periods; i++)
        core_note_overrun();
    uint32_t now = micros();
    const uint8_t converted = board_adc_take(in.enc_raw);
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        if (converted & (1u << j))
            adc_stale[j] = 0;
        else if (adc_stale[j] < BOARD_ADC_STALE_TICKS)
            adc_stale[j]++;
        if (adc_stale[j] >= BOARD_ADC_STALE_TICKS)
            in.enc_raw[j] = 0;   /* reads as a rail: ENC_RAIL, the joint off */
    }
    in.cells_fresh = board_cells_take(in.cell_raw);
    /* a wiring table that disagrees with the configuration must never drive:
     * it is reported as a held e-stop */
    uint8_t stop = board_estop() || wiring_bad;
    in.estop = stop;

    BOARD_MARK(BOARD_MARK_CORE);
    board_scope(1);
    core_tick(now, &in, &out);
    board_scope(0);
    BOARD_MARK(BOARD_MARK_OUT);

    board_act_apply(&out, stop);   /* e-stop also cuts the drivers here, whatever the core said */
    board_led(wiring_bad ? 3 : out.led, millis());
    uint32_t p = core_tick_period_us();
    if (p != period_us) {
        period_us = p;
        board_tick_set_period(p);
    }
    uint16_t peak = board_stack_scan();
    if (peak)
        core_note_stack_peak(peak);
    wdt_reset();
    BOARD_MARK(BOARD_MARK_IDLE);
}

static void serial_rx(void)
{
    uint8_t buf[32], discard;
    uint8_t n = board_uart_read(buf, sizeof buf, &discard);
    if (discard)
        core_rx_discard();
    core_note_rx_lost(board_uart_lost());
    if (n) {
        BOARD_MARK(BOARD_MARK_RX);
        core_rx(buf, n, micros());
        BOARD_MARK(BOARD_MARK_IDLE);
    }
}

static void serial_tx(void)
{
    uint8_t room = board_uart_room();   /* writing no more than this never blocks */
    if (room == 0)
        return;
    uint8_t buf[32];
    BOARD_MARK(BOARD_MARK_TX);
    size_t n = core_tx(buf, room < sizeof buf ? room : sizeof buf);
    if (n)
        board_uart_write(buf, (uint8_t)n);
    BOARD_MARK(BOARD_MARK_IDLE);
}

/* Called by the core inside long computations (segment validation): a due
 * tick runs on time, sensors and serial output keep moving. No serial input:
 * the decoder is busy with the frame being handled. A tick taken late means
 * the work took more than the period leaves (at 1 kHz a tick uses ~70 % of
 * it): the work waits for the next tick, run on time, or the lateness would
 * pile up to missed periods (19 late in ~180 ticks during one MOVE at 1 kHz). */
static void board_yield(void)
{
    const uint8_t mark = _SFR_MEM8(BOARD_MARK_ADDR);   /* the caller's (core_rx), put back after */
    uint8_t wait = 0;   /* 1: until the next tick has run */
    do {
        const uint8_t periods = board_tick_take();
        if (periods) {
            const uint8_t late = !wait && (periods > 1 || board_tick_late());
            run_tick(periods);
            wait = late;
        }
        board_adc_poll();
        board_cells_poll();
        serial_tx();
    } while (wait);
    BOARD_MARK(mark);
}

static void idle(void)
{
    if (board_cells_busy() || board_uart_pending())
        return;
    set_sleep_mode(SLEEP_MODE_IDLE);
    cli();
    if (!board_tick_due()) {
        sleep_enable();
        sei();          /* the instruction after sei runs before any interrupt: no lost wake-up */
        sleep_cpu();
        sleep_disable();
    }
    sei();
}

void setup()
{
    BOARD_MARK(BOARD_MARK_IDLE);
    wiring_bad = board_act_init();   /* drivers off before anything else */
    board_panel_init();
    board_cells_init();
    board_adc_init();
    board_uart_init(BOARD_BAUD);
    core_init(micros(), board_reset_flags & 0x0F);
    core_set_yield(board_yield);
    period_us = core_tick_period_us();
    board_tick_start(period_us);
    wdt_enable(WDT_TIMEOUT);
}

void loop()
{
    uint8_t periods = board_tick_take();
    if (periods)
        run_tick(periods);
    board_adc_poll();
    board_cells_poll();
    /* the tick's telemetry frame starts on the line before a request that
     * came meanwhile is handled: its bytes go out while the board works,
     * and the reply waits for the rest of it only */
    serial_tx();
    serial_rx();
    serial_tx();
    idle();
}
