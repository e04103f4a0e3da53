/* simavr harness of the tick benchmarks: runs an ELF, timestamps its GPIOR0
 * marks in CPU cycles (1/2 around a tick, 3/4 around the work between ticks)
 * and prints per-tick figures as JSON: the tick alone, the work between
 * ticks, and the two together per tick (CYCLES_DUMP=1 in the environment
 * also lists every tick's cycles on stderr). 0xFF on GPIOR0 ends the run; GPIOR1
 * flags a refused segment (0xEE) or a fault (0xEF); GPIOR2 is a count the
 * program reports. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <simavr/avr_ioport.h>

#define GPIOR0_ADDR 0x3E
#define GPIOR1_ADDR 0x4A
#define GPIOR2_ADDR 0x4B
#define MAX_TICKS 8192

static avr_cycle_count_t start, bg_start;
static unsigned long ticks[MAX_TICKS], bg[MAX_TICKS];
static int n, nbg, done, refused, faulted, count;

static void on_mark(avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)addr; (void)param;
    if (v == 1) start = avr->cycle;
    else if (v == 2 && n < MAX_TICKS) ticks[n++] = (unsigned long)(avr->cycle - start);
    else if (v == 3) bg_start = avr->cycle;
    else if (v == 4 && nbg < MAX_TICKS) bg[nbg++] = (unsigned long)(avr->cycle - bg_start);
    else if (v == 0xFF) done = 1;
}

static void on_flag(avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)avr; (void)param;
    if (addr == GPIOR2_ADDR) count = v;
    else if (v == 0xEE) refused = 1;
    else if (v == 0xEF) faulted = 1;
}

static int cmp(const void *a, const void *b)
{
    unsigned long x = *(const unsigned long *)a, y = *(const unsigned long *)b;
    return x < y ? -1 : x > y;
}

static void stats(const char *name, unsigned long *v, int k, int comma)
{
    unsigned long s[MAX_TICKS];
    double sum = 0;
    memcpy(s, v, sizeof(unsigned long) * k);
    qsort(s, k, sizeof s[0], cmp);
    for (int i = 0; i < k; i++) sum += v[i];
    printf("\"%s\": {\"median\": %lu, \"worst\": %lu, \"mean\": %.1f}%s", name, s[k / 2], s[k - 1],
           sum / k, comma ? ", " : "");
}

int main(int argc, char **argv)
{
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (argc < 2 || elf_read_firmware(argv[1], &fw)) {
        fprintf(stderr, "usage: cycles BENCH.elf\n");
        return 2;
    }
    avr_t *avr = avr_make_mcu_by_name("atmega2560");
    avr_init(avr);
    avr->frequency = 16000000;
    avr_load_firmware(avr, &fw);
    avr_register_io_write(avr, GPIOR0_ADDR, on_mark, NULL);
    avr_register_io_write(avr, GPIOR1_ADDR, on_flag, NULL);
    avr_register_io_write(avr, GPIOR2_ADDR, on_flag, NULL);
    for (long i = 0; !done && i < 2000000000L; i++) {
        int st = avr_run(avr);
        if (st == cpu_Done || st == cpu_Crashed) break;
    }
    if (!done || n == 0) {
        fprintf(stderr, "cycles: the benchmark did not finish (%d ticks)\n", n);
        return 1;
    }
    /* amortised: each tick plus the mean of the work between ticks */
    static unsigned long both[MAX_TICKS];
    double bg_mean = 0;
    for (int i = 0; i < nbg; i++) bg_mean += bg[i];
    bg_mean = nbg ? bg_mean / nbg : 0;
    for (int i = 0; i < n; i++) both[i] = ticks[i] + (unsigned long)(bg_mean + 0.5);
    printf("{\"ticks\": %d, \"refused\": %d, \"faulted\": %d, \"count\": %d, ", n, refused, faulted, count);
    stats("tick", ticks, n, 1);
    if (nbg) {
        stats("between", bg, nbg, 1);
        stats("amortised", both, n, 0);
    } else {
        stats("amortised", ticks, n, 0);
    }
    printf("}\n");
    if (getenv("CYCLES_DUMP"))   /* which tick is slow: index and cycles, one a line */
        for (int i = 0; i < n; i++)
            fprintf(stderr, "%d %lu\n", i, ticks[i]);
    return 0;
}
