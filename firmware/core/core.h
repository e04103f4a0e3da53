/* The firmware core as the board (and the native simulator) sees it:
 * one tick function that takes time and raw sensor readings and returns
 * actuator commands, plus a byte pipe for the serial protocol.
 * No hardware access anywhere below this header. */
#ifndef CORE_H
#define CORE_H

#include <stdint.h>
#include <stddef.h>
#include "core_config.h"

/* Raw sensor readings for one tick, as the board samples them. */
typedef struct {
    uint16_t enc_raw[CORE_JOINTS];   /* encoder ADC reading, counts (10-bit: 0..1023) */
    int32_t  cell_raw[CORE_LOADCELLS]; /* HX711 load-cell reading, counts (24-bit signed) */
    uint8_t  cells_fresh;            /* bit i set: cell_raw[i] is a new sample this tick */
    uint8_t  estop;                  /* 1 while the e-stop input is asserted */
} core_inputs_t;

/* Actuator commands for one tick. */
typedef struct {
    uint8_t  enable;                 /* 1: actuator drivers powered; 0: all off */
    uint16_t servo_us[CORE_JOINTS];  /* servo joints: pulse width, us; 0 = no pulse */
    int16_t  duty[CORE_JOINTS];      /* linear joints: signed PWM duty, -1000..1000 (per mille) */
    uint8_t  led;                    /* status LED pattern: 0 off, 1 on, 2 slow blink, 3 fast blink */
} core_outputs_t;

/* Reset everything to boot state. reset_cause: board-specific flags reported in INFO
 * (bit 0 power-on, 1 external, 2 brown-out, 3 watchdog). */
void core_init(uint32_t now_us, uint8_t reset_cause);

/* Advance the core by one control period. Call at the configured rate. */
void core_tick(uint32_t now_us, const core_inputs_t *in, core_outputs_t *out);

/* Serial bytes received from the host, in order. */
void core_rx(const uint8_t *data, size_t len, uint32_t now_us);
/* The chunk core_rx is receiving lost bytes on the way (the board's receive
 * buffer was full): it is dropped at its delimiter, the next byte core_rx
 * gets, and counted by the board (core_note_rx_lost), not by the decoder. */
void core_rx_discard(void);
/* Frames lost so far because the board's receive buffer was full
 * (STATS.rx_overflow; 0 when the board never loses any). */
void core_note_rx_lost(uint16_t frames);

/* Take up to max bytes queued for the host; returns how many were copied.
 * Telemetry held while the board worked on a request is queued here, a
 * frame a call, once everything before it is taken. */
size_t core_tx(uint8_t *buf, size_t max);

/* Control period in microseconds (changes only through parameters). */
uint32_t core_tick_period_us(void);

/* Count a control tick that started late (the board measures it). */
void core_note_overrun(void);

/* Stack high-water mark in bytes, supplied by the board (0 when unknown). */
void core_note_stack_peak(uint16_t bytes);

#endif
