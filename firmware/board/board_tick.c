/* The control tick's time base: Timer3 in CTC mode interrupts once per
 * control period and the interrupt only counts; the loop runs the tick. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>
#include "board.h"
#include "board_pins.h"

#if BOARD_TICK_TIMER != BT_3
#error "board_tick.c is written for Timer3 (TIMER3_COMPA_vect)"
#endif

static volatile uint8_t pending;

ISR(TIMER3_COMPA_vect)
{
    uint8_t p = pending;
    if (p != 0xFF)
        pending = p + 1;
}

void board_tick_set_period(uint32_t period_us)
{
    /* prescaler 8 (0.5 us) up to 32.768 ms, else 64 (4 us) up to 262 ms */
    uint8_t cs;
    uint32_t top;
    if (period_us < 1)
        period_us = 1;
    if (period_us <= 32768UL) {
        cs = _BV(CS31);
        top = period_us * (BOARD_F_CPU / 8000000UL) - 1;
    } else {
        cs = _BV(CS31) | _BV(CS30);
        if (period_us > 262144UL)
            period_us = 262144UL;
        top = period_us / (64000000UL / BOARD_F_CPU) - 1;
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        TCCR3B = _BV(WGM32) | cs;
        OCR3A = (uint16_t)top;
        if (TCNT3 > OCR3A)
            TCNT3 = 0;
    }
}

void board_tick_start(uint32_t period_us)
{
    TCCR3A = 0;
    TCCR3B = 0;
    TCNT3 = 0;
    board_tick_set_period(period_us);
    TIFR3 = _BV(OCF3A);
    TIMSK3 = _BV(OCIE3A);
}

uint8_t board_tick_due(void)
{
    return pending != 0;
}

uint8_t board_tick_take(void)
{
    uint8_t n;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        n = pending;
        pending = 0;
    }
    return n;
}

uint8_t board_tick_late(void)
{
    return TCNT3 > OCR3A / 4;   /* CTC: the count restarts at each period */
}
