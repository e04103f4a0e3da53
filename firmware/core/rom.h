/* Constant tables kept in flash only. On the AVR a plain const table is
 * copied into RAM at boot; one declared CORE_ROM (avr-gcc's __flash address
 * space) stays in flash, and the compiler reads it from there, so the code
 * reads it like any other table: `x = table[i];`. A pointer into one is
 * declared `const CORE_ROM type *`. __flash pointers are 16 bits: the tables
 * must lie in the lower 64 KB of flash (tools/fw_size.py checks it).
 * Elsewhere (the native builds, or strict ISO C without GNU extensions,
 * where __flash is no keyword) CORE_ROM is empty: plain const data. */
#ifndef ROM_H
#define ROM_H

#if defined(__AVR__) && defined(__FLASH) && !defined(__STRICT_ANSI__)
#define CORE_ROM __flash
#else
#define CORE_ROM
#endif

#endif
