/* USART0 to the host: interrupt-driven rings both ways, 8N1. Never blocks:
 * writes take only what fits. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>
#include "board.h"

#define RING 64u   /* bytes towards the host, a power of two */
/* bytes from the host: 256, so the 8-bit indices wrap by themselves; 22 ms of
 * line time at 115200 baud. The loop reads it between requests, not while it
 * handles one; a host that waits for each reply (protocol/README.md, section
 * 3) never fills it. Frame bytes that find it full are dropped and the place
 * marked, so the frame they belonged to is counted as lost (rx_overflow). */
#define RX_RING 256u

static volatile uint8_t rx_buf[RX_RING], tx_buf[RING];
static volatile uint8_t rx_head, rx_tail, tx_head, tx_tail;   /* head: next write; tail: next read */
/* Bytes dropped because the ring was full. A chunk is what the decoder sees
 * between two delimiters that were kept; one that lost any byte (or merged
 * frames by losing the delimiters between them) is discarded whole, and each
 * frame in it (a run of non-zero bytes as the host sent them) counted lost.
 * rx_gap bit i: the delimiter in slot i ends a chunk to discard. */
static volatile uint8_t rx_gap[RX_RING / 8];
static volatile uint16_t rx_lost;        /* frames lost, since boot */
static uint8_t rx_runs;                  /* frames begun in the chunk since the last kept delimiter */
static uint8_t rx_damaged;               /* the chunk lost bytes */
static uint8_t rx_cut;                   /* a delimiter after a frame was dropped: another frame would merge */
static uint8_t rx_after_zero = 1;        /* the last byte received was a delimiter */

void board_uart_init(uint32_t baud)
{
    /* double speed: 115200 baud is then 2.1 % off at 16 MHz instead of 3.5 % */
    UCSR0A = _BV(U2X0);
    UBRR0 = (uint16_t)((F_CPU / 4 / baud - 1) / 2);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

ISR(USART0_RX_vect)
{
    const uint8_t c = UDR0;
    const uint8_t next = (uint8_t)(rx_head + 1);
    const uint8_t full = next == rx_tail;
    if (c == 0) {
        rx_after_zero = 1;
        if (full) {
            if (rx_runs)
                rx_cut = 1;
            return;
        }
        if (rx_damaged && rx_runs) {
            rx_gap[rx_head >> 3] |= (uint8_t)(1u << (rx_head & 7));
            rx_lost = (uint16_t)(rx_lost + rx_runs);
        }
        rx_runs = rx_damaged = rx_cut = 0;
    } else {
        if (rx_after_zero && rx_runs < 0xFF)
            rx_runs++;
        rx_after_zero = 0;
        if (rx_cut || full)
            rx_damaged = 1;
        if (full)
            return;
    }
    rx_buf[rx_head] = c;
    rx_head = next;
}

ISR(USART0_UDRE_vect)
{
    if (tx_tail == tx_head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[tx_tail];
    tx_tail = (uint8_t)((tx_tail + 1) & (RING - 1));
}

static uint8_t take_gap(uint8_t slot)
{
    const uint8_t bit = (uint8_t)(1u << (slot & 7));
    uint8_t was;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {   /* the interrupt may set a bit of the same byte */
        was = rx_gap[slot >> 3] & bit;
        rx_gap[slot >> 3] &= (uint8_t)~bit;
    }
    return was != 0;
}

uint8_t board_uart_read(uint8_t *buf, uint8_t max, uint8_t *discard)
{
    uint8_t n = 0;
    *discard = rx_tail != rx_head && take_gap(rx_tail);
    while (n < max && rx_tail != rx_head) {
        if (n && (rx_gap[rx_tail >> 3] & (uint8_t)(1u << (rx_tail & 7))))
            break;   /* a delimiter that ends a chunk to discard: the next read starts with it */
        buf[n++] = rx_buf[rx_tail];
        rx_tail = (uint8_t)(rx_tail + 1);
    }
    return n;
}

uint16_t board_uart_lost(void)
{
    uint16_t n;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        n = rx_lost;
    }
    return n;
}

uint8_t board_uart_pending(void)
{
    return rx_tail != rx_head;
}

uint8_t board_uart_room(void)
{
    return (uint8_t)((tx_tail - tx_head - 1) & (RING - 1));
}

void board_uart_write(const uint8_t *buf, uint8_t n)
{
    for (uint8_t i = 0; i < n; i++) {
        tx_buf[tx_head] = buf[i];
        tx_head = (uint8_t)((tx_head + 1) & (RING - 1));
    }
    UCSR0B |= _BV(UDRIE0);
}
