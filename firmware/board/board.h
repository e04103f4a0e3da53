/* The board layer's modules as main.cpp drives them. Everything that names
 * a register lives in firmware/board; the core never sees it. */
#ifndef BOARD_H
#define BOARD_H

#include <stdint.h>
#include "core.h"

#ifdef __cplusplus
extern "C" {
#endif

/* board_reset.c: MCUSR as it was at boot (bit 0 power-on, 1 external,
 * 2 brown-out, 3 watchdog, 4 JTAG), read before anything cleared it. */
extern uint8_t board_reset_flags;

/* board_tick.c: Timer3 compare interrupt counts control periods. */
void board_tick_start(uint32_t period_us);
void board_tick_set_period(uint32_t period_us);
/* Periods elapsed since the last call (0: not yet time); more than 1 means ticks were missed. */
uint8_t board_tick_take(void);
/* A period has elapsed and not been taken yet (call with interrupts off to sleep safely). */
uint8_t board_tick_due(void);
/* More than a quarter of the current period has passed since it began. */
uint8_t board_tick_late(void);

/* board_adc.c: encoders, converted one channel after another without waiting. */
void board_adc_init(void);
void board_adc_poll(void);
/* Latest readings into raw; returns the mask of joints converted since the last call. */
uint8_t board_adc_take(uint16_t raw[CORE_JOINTS]);

/* board_cells.c: HX711 load cells, a few bits per loop pass. */
void board_cells_init(void);
void board_cells_poll(void);
/* A reading is being clocked out (the loop must not sleep). */
uint8_t board_cells_busy(void);
/* Latest readings into raw; returns the mask of cells with a new reading since the last call. */
uint8_t board_cells_take(int32_t raw[CORE_LOADCELLS]);

/* board_act.c: servo pulses and H-bridges. init returns 0, or 1 + the first
 * joint whose wired actuator differs from the core's configuration. apply
 * runs with interrupts off, so the e-stop interrupt's board_act_off() can
 * never be undone by a half-finished write; it also keeps everything off
 * while the e-stop has tripped and the tick has not taken it yet. */
uint8_t board_act_init(void);
void board_act_apply(const core_outputs_t *out, uint8_t force_off);
void board_act_off(void);

/* board_panel.c: e-stop input, status LED, scope marker pin. board_estop():
 * asserted now, or tripped the interrupt since the last call (which it clears). */
void board_panel_init(void);
uint8_t board_estop(void);
uint8_t board_estop_tripped(void);
void board_led(uint8_t pattern, uint32_t now_ms);
void board_scope(uint8_t on);

/* board_uart.c: the host link. read and write never wait: read returns the
 * bytes received so far (up to max), write takes at most board_uart_room().
 * *discard: buf[0] is a delimiter ending a chunk that lost bytes (the
 * receive ring was full): the chunk is to be dropped; a read stops before the
 * next such delimiter. lost: the frames lost that way since boot. */
void board_uart_init(uint32_t baud);
uint8_t board_uart_read(uint8_t *buf, uint8_t max, uint8_t *discard);
uint16_t board_uart_lost(void);
uint8_t board_uart_pending(void);
uint8_t board_uart_room(void);
void board_uart_write(const uint8_t *buf, uint8_t n);

/* board_stack.c: a slice of the scan of the painted stack; returns the
 * high-water mark in bytes when a scan completes, else 0. */
uint16_t board_stack_scan(void);

#ifdef __cplusplus
}
#endif

#endif
