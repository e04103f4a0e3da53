#include "filter.h"

void filter_reset(avg_filter_t *f)
{
    for (uint8_t i = 0; i < CORE_FILTER_WINDOW; i++)
        f->buf[i] = 0;
    f->sum = 0;
    f->head = 0;
    f->count = 0;
}

uint16_t filter_update(avg_filter_t *f, uint16_t sample)
{
    /* Running sum: subtract the sample leaving the window, add the new one. */
    f->sum += sample;
    f->sum -= f->buf[f->head];
    f->buf[f->head] = sample;
    f->head = (uint8_t)((f->head + 1) % CORE_FILTER_WINDOW);
    if (f->count < CORE_FILTER_WINDOW) {
        f->count++;
        /* filling up (the first ticks after reset): a division, rounded */
        return (uint16_t)(((uint32_t)f->sum * CORE_FILTER_WINDOW + f->count / 2) / f->count);
    }
    return f->sum;
}
