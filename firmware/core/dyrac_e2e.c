#include "dyrac_e2e.h"

#define CRC_INIT 0xFFFFu

static uint16_t crc_update(uint16_t crc, const uint8_t *p, size_t len)
{
    size_t i;
    int bit;
    for (i = 0u; i < len; i++) {
        crc = (uint16_t)(crc ^ ((uint16_t)p[i] << 8));
        for (bit = 0; bit < 8; bit++) {
            if ((crc & 0x8000u) != 0u) {
                crc = (uint16_t)((crc << 1) ^ 0x1021u);
            } else {
                crc = (uint16_t)(crc << 1);
            }
        }
    }
    return crc;
}

uint16_t dyrac_e2e_crc16(const uint8_t *body, size_t len, uint16_t data_id)
{
    uint8_t did[2];
    did[0] = (uint8_t)(data_id & 0xFFu);
    did[1] = (uint8_t)(data_id >> 8);
    return crc_update(crc_update((uint16_t)CRC_INIT, body, len), did, 2u);
}

int dyrac_e2e_rx_init(struct dyrac_e2e_rx *rx, uint8_t length, uint16_t data_id,
                      uint8_t max_delta, uint8_t resync_frames)
{
    int i;
    if (max_delta < 1u || max_delta > 127u || resync_frames < 1u) {
        return -1;
    }
    rx->length = length;
    rx->data_id = data_id;
    rx->max_delta = max_delta;
    rx->resync_frames = resync_frames;
    rx->last_counter = -1;
    rx->candidate = -1;
    rx->candidate_run = 0u;
    rx->expect = -1;
    rx->window = 0u;
    rx->tripped = 0u;
    rx->late_cycles = (uint16_t)DYRAC_E2E_LATE_CYCLES;
    for (i = 0; i < (int)DYRAC_E2E_N_STATUS; i++) {
        rx->counts[i] = 0u;
    }
    return 0;
}

static enum dyrac_e2e_status follow_candidate(struct dyrac_e2e_rx *rx, uint8_t counter)
{
    if (rx->candidate_run != 0u && (uint8_t)((int)counter - (int)rx->candidate) == 1u) {
        rx->candidate_run++;
    } else {
        rx->candidate_run = 1u;
    }
    rx->candidate = counter;
    if (rx->candidate_run >= rx->resync_frames) {
        rx->last_counter = counter;
        rx->candidate_run = 0u;
        return DYRAC_E2E_OK_SOME_LOST;
    }
    return DYRAC_E2E_WRONG_SEQUENCE;
}

static void note(struct dyrac_e2e_rx *rx, int anomaly)
{
    unsigned w = ((unsigned)rx->window << 1 | (anomaly ? 1u : 0u)) & ((1u << DYRAC_E2E_WINDOW) - 1u);
    unsigned n = 0u, b;
    rx->window = (uint8_t)w;
    for (b = w; b != 0u; b &= b - 1u) {
        n++;
    }
    if (n >= DYRAC_E2E_MAX_ANOMALIES) {
        rx->tripped = 1u;
    }
}

void dyrac_e2e_rx_clear_window(struct dyrac_e2e_rx *rx)
{
    rx->window = 0u;
    rx->tripped = 0u;
}

enum dyrac_e2e_status dyrac_e2e_rx_check(struct dyrac_e2e_rx *rx, const uint8_t *data, size_t len)
{
    enum dyrac_e2e_status status;
    if (len != rx->length || len < 3u
        || dyrac_e2e_crc16(&data[2], len - 2u, rx->data_id)
               != (uint16_t)(data[0] | ((uint16_t)data[1] << 8))) {
        status = DYRAC_E2E_ERROR;
    } else if (rx->expect >= 0
               && (len < 5u || (int32_t)(data[3] | ((uint16_t)data[4] << 8)) != rx->expect)) {
        status = DYRAC_E2E_STALE; /* another cycle's frame: the sequence is not touched */
        rx->counts[status]++;
        if (len < 5u) {
            note(rx, 1);
        } else {
            uint16_t carried = (uint16_t)(data[3] | ((uint16_t)data[4] << 8));
            uint16_t age = (uint16_t)((uint16_t)rx->expect - carried);
            int late = age <= rx->late_cycles;
            /* only late: the sequence follows its counter (as dbc/e2e.py); older: untouched */
            if (late && rx->last_counter >= 0) {
                int delta = (int)(uint8_t)((int)data[2] - (int)rx->last_counter);
                if (delta >= 1 && delta <= (int)rx->max_delta) {
                    rx->last_counter = data[2];
                    rx->candidate_run = 0u;
                }
            }
            note(rx, !late);
        }
        return status;
    } else if (rx->last_counter < 0) {
        status = DYRAC_E2E_OK;
        rx->last_counter = data[2];
    } else {
        uint8_t counter = data[2];
        int delta = (int)(uint8_t)((int)counter - (int)rx->last_counter);
        if (delta == 1) {
            status = DYRAC_E2E_OK;
            rx->last_counter = counter;
            rx->candidate_run = 0u;
        } else if (delta == 0) {
            status = DYRAC_E2E_REPEATED;
        } else if (delta <= (int)rx->max_delta) {
            status = DYRAC_E2E_OK_SOME_LOST;
            rx->last_counter = counter;
            rx->candidate_run = 0u;
        } else {
            status = follow_candidate(rx, counter);
        }
    }
    rx->counts[status]++;
    note(rx, status == DYRAC_E2E_ERROR || status == DYRAC_E2E_WRONG_SEQUENCE);
    return status;
}

void dyrac_e2e_rx_reset(struct dyrac_e2e_rx *rx)
{
    rx->last_counter = -1;
    rx->candidate_run = 0u;
    dyrac_e2e_rx_clear_window(rx);
}
