/* Moving-average filter of encoder readings (seed 000, III-D): window of
 * CORE_FILTER_WINDOW samples, O(1) per sample through a running sum. */
#ifndef FILTER_H
#define FILTER_H

#include <stdint.h>
#include "core_config.h"

typedef struct {
    uint16_t buf[CORE_FILTER_WINDOW]; /* last samples, counts */
    uint16_t sum;                     /* sum of buf, counts (at most 64 * 1023) */
    uint8_t  head;                    /* next slot to overwrite */
    uint8_t  count;                   /* samples seen, saturating at the window */
} avg_filter_t;

void filter_reset(avg_filter_t *f);
/* Add a sample; return the sum of the last min(count, window) samples scaled
 * to a whole window (the mean times CORE_FILTER_WINDOW, in counts): the tick
 * turns it into an angle with one integer product. */
uint16_t filter_update(avg_filter_t *f, uint16_t sample);

#endif
