/*
 * AUTOSAR E2E Profile 5 as the bench uses it (the same contract as dbc/e2e.py).
 *
 * Frame layout: bytes 0-1 CRC (little-endian), byte 2 rolling counter,
 * bytes 3.. signals. CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no
 * reflection, no final XOR) over bytes 2..n-1, then the 16-bit data id,
 * low byte first. The data id never travels on the bus. A SYNC-bound frame
 * (set points, states) carries in bytes 3-4 the low 16 bits of the SYNC
 * cycle it belongs to; a receiver with an expected cycle (expect >= 0)
 * refuses any other (STALE) before it looks at the counter, so a frame
 * delayed by whole counter periods is never taken as fresh.
 *
 * Portable C99, no operating-system calls, no dynamic memory.
 */
#ifndef DYRAC_E2E_H
#define DYRAC_E2E_H

#include <stddef.h>
#include <stdint.h>

/* Receive statuses, numbered as dyrac.dbc.e2e.E2EStatus. */
enum dyrac_e2e_status {
    DYRAC_E2E_OK = 0,             /* valid, counter +1 */
    DYRAC_E2E_OK_SOME_LOST = 1,   /* valid, counter jumped within max_delta */
    DYRAC_E2E_REPEATED = 2,       /* valid CRC, same counter: not applied */
    DYRAC_E2E_WRONG_SEQUENCE = 3, /* valid CRC, jump beyond max_delta: not applied */
    DYRAC_E2E_ERROR = 4,          /* wrong length or CRC: not applied */
    DYRAC_E2E_NO_NEW_DATA = 5,    /* nothing in the supervision window (callers) */
    DYRAC_E2E_STALE = 6,          /* valid CRC, another SYNC cycle than expected: not applied */
    DYRAC_E2E_N_STATUS = 7
};

/* The anomaly window (dbc/e2e.py): the outcomes of the last DYRAC_E2E_WINDOW frames;
 * DYRAC_E2E_MAX_ANOMALIES anomalies among them trip the receiver (latched until cleared).
 * Anomalies: ERROR, WRONG_SEQUENCE, and STALE more than DYRAC_E2E_LATE_CYCLES cycles old
 * (or from a cycle not begun); a REPEATED frame is none. */
#define DYRAC_E2E_WINDOW 8u
#define DYRAC_E2E_MAX_ANOMALIES 3u
#define DYRAC_E2E_LATE_CYCLES 10u

/* Profile 5 CRC over body (frame bytes 2..end) then data_id (low byte first). */
uint16_t dyrac_e2e_crc16(const uint8_t *body, size_t len, uint16_t data_id);

/* Receive-side state of one message. */
struct dyrac_e2e_rx {
    uint8_t length;
    uint16_t data_id;
    uint8_t max_delta;     /* 1..127 */
    uint8_t resync_frames; /* >= 1 */
    int16_t last_counter;  /* -1: no valid frame yet */
    int16_t candidate;
    uint8_t candidate_run;
    int32_t expect;        /* SYNC cycle (low 16 bits) a fresh frame carries; -1: not checked */
    uint8_t window;        /* bit i: the frame i frames ago was an anomaly */
    uint8_t tripped;       /* DYRAC_E2E_MAX_ANOMALIES within the window */
    uint16_t late_cycles;  /* a frame this late is only missing (default DYRAC_E2E_LATE_CYCLES) */
    uint32_t counts[DYRAC_E2E_N_STATUS];
};

/* Returns 0, or -1 when max_delta or resync_frames is out of range. */
int dyrac_e2e_rx_init(struct dyrac_e2e_rx *rx, uint8_t length, uint16_t data_id,
                      uint8_t max_delta, uint8_t resync_frames);

/*
 * Check one received frame. Only OK and OK_SOME_LOST may be applied.
 * A counter jump beyond max_delta is refused (WRONG_SEQUENCE); a new
 * sequence is adopted only after resync_frames consecutive valid frames
 * that follow one another (a restarted sender), never on one frame.
 */
enum dyrac_e2e_status dyrac_e2e_rx_check(struct dyrac_e2e_rx *rx, const uint8_t *data, size_t len);

/* A fresh anomaly window. */
void dyrac_e2e_rx_clear_window(struct dyrac_e2e_rx *rx);

/* Forget the sequence: the next valid frame is OK. */
void dyrac_e2e_rx_reset(struct dyrac_e2e_rx *rx);

#endif
