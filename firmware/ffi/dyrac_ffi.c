/*
 * A flat interface to the firmware core for tests and benchmarks on the host
 * (loaded with ctypes, see tests/firmware.py). Not part of the firmware: it
 * allocates, and frames the node sends are collected in a buffer here.
 */
#include <stdlib.h>
#include <string.h>

#include "dyrac_actuator_node.h"

/* -- codec ------------------------------------------------------------------------ */

int dyrac_ffi_frame_count(void) { return DYRAC_FRAME_COUNT; }

int dyrac_ffi_frame_info(int i, uint32_t *frame_id, uint8_t *length, uint16_t *data_id, uint8_t *n_signals)
{
    const struct dyrac_frame_desc *d;
    if (i < 0 || i >= DYRAC_FRAME_COUNT) {
        return -1;
    }
    d = &dyrac_frame_table[i];
    *frame_id = d->frame_id;
    *length = d->length;
    *data_id = d->data_id;
    *n_signals = d->n_signals;
    return 0;
}

int dyrac_ffi_encode_cycle(uint32_t frame_id, uint8_t counter, uint16_t cycle, const double *phys,
                           uint8_t *out, size_t size)
{
    const struct dyrac_frame_desc *d = dyrac_frame_find(frame_id);
    return d == NULL ? -1 : d->encode(out, size, counter, cycle, phys);
}

int dyrac_ffi_encode(uint32_t frame_id, uint8_t counter, const double *phys, uint8_t *out, size_t size)
{
    return dyrac_ffi_encode_cycle(frame_id, counter, 0u, phys, out, size);
}

int dyrac_ffi_decode(uint32_t frame_id, const uint8_t *data, size_t len, double *phys)
{
    const struct dyrac_frame_desc *d = dyrac_frame_find(frame_id);
    return d == NULL ? -1 : d->decode(data, len, phys);
}

uint16_t dyrac_ffi_crc16(const uint8_t *body, size_t len, uint16_t data_id)
{
    return dyrac_e2e_crc16(body, len, data_id);
}

void dyrac_ffi_identity(uint32_t *major, uint32_t *minor, uint32_t *hash)
{
    *major = DYRAC_PROTOCOL_MAJOR;
    *minor = DYRAC_PROTOCOL_MINOR;
    *hash = DYRAC_DBC_HASH;
}

/* -- E2E receiver ----------------------------------------------------------------- */

struct dyrac_e2e_rx *dyrac_ffi_e2e_new(uint8_t length, uint16_t data_id, uint8_t max_delta, uint8_t resync)
{
    struct dyrac_e2e_rx *rx = malloc(sizeof *rx);
    if (rx != NULL && dyrac_e2e_rx_init(rx, length, data_id, max_delta, resync) != 0) {
        free(rx);
        return NULL;
    }
    return rx;
}

int dyrac_ffi_e2e_check(struct dyrac_e2e_rx *rx, const uint8_t *data, size_t len)
{
    return (int)dyrac_e2e_rx_check(rx, data, len);
}

void dyrac_ffi_e2e_reset(struct dyrac_e2e_rx *rx) { dyrac_e2e_rx_reset(rx); }
void dyrac_ffi_free(void *p) { free(p); }

/* -- actuator model --------------------------------------------------------------- */

struct dyrac_actuator_model *dyrac_ffi_model_new(const double *p, int contact_substeps, double period,
                                                 double k0, double b0)
{
    struct dyrac_actuator_params params;
    struct dyrac_actuator_model *m = malloc(sizeof *m);
    params.inertia = p[0];
    params.joint_cutoff_hz = p[1];
    params.stiffness_cutoff_hz = p[2];
    params.wall_stiffness = p[3];
    params.wall_damping = p[4];
    params.contact_margin = p[5];
    params.stiffness_min = p[6];
    params.stiffness_max = p[7];
    params.damping_max = p[8];
    params.contact_substeps = contact_substeps;
    if (m != NULL && dyrac_actuator_model_init(m, &params, period, k0, b0) != 0) {
        free(m);
        return NULL;
    }
    return m;
}

void dyrac_ffi_model_reset(struct dyrac_actuator_model *m, double position, double k, double b)
{
    dyrac_actuator_model_reset(m, position, k, b);
}

void dyrac_ffi_model_set_wall(struct dyrac_actuator_model *m, int enabled, double position)
{
    m->wall_enabled = enabled != 0;
    m->wall_position = position;
}

/*
 * Step n cycles with set points q[i], k[i], b[i]; after each step write
 * x, v, motor position, motor velocity, k, b, spring torque, contact into
 * out[8 i .. 8 i + 7].
 */
void dyrac_ffi_model_run(struct dyrac_actuator_model *m, int n, const double *q, const double *k,
                         const double *b, double *out)
{
    int i;
    for (i = 0; i < n; i++) {
        double *o = &out[8 * i];
        dyrac_actuator_model_step(m, q[i], k[i], b[i]);
        o[0] = m->x;
        o[1] = m->v;
        o[2] = dyrac_actuator_motor_position(m);
        o[3] = dyrac_actuator_motor_velocity(m);
        o[4] = dyrac_actuator_stiffness(m);
        o[5] = dyrac_actuator_damping(m);
        o[6] = dyrac_actuator_spring_torque(m);
        o[7] = m->contact ? 1.0 : 0.0;
    }
}

/* -- actuator node: frames in, frames out ----------------------------------------- */

#define FFI_OUT_MAX 64

struct ffi_node {
    struct dyrac_actuator_node node;
    int n_out;
    uint32_t out_id[FFI_OUT_MAX];
    uint8_t out_len[FFI_OUT_MAX];
    uint8_t out_data[FFI_OUT_MAX][64];
};

static int ffi_tx(void *ctx, const struct dyrac_frame_desc *msg, const uint8_t *data, uint8_t len)
{
    struct ffi_node *f = ctx;
    if (f->n_out >= FFI_OUT_MAX) {
        return -1;
    }
    f->out_id[f->n_out] = msg->frame_id;
    f->out_len[f->n_out] = len;
    memcpy(f->out_data[f->n_out], data, len);
    f->n_out++;
    return 0;
}

struct ffi_node *dyrac_ffi_node_new(double watchdog_timeout, uint8_t max_delta, double sync_timeout)
{
    struct dyrac_actuator_config cfg;
    struct ffi_node *f = malloc(sizeof *f);
    if (f == NULL) {
        return NULL;
    }
    dyrac_actuator_config_default(&cfg);
    cfg.watchdog_timeout = watchdog_timeout;
    cfg.max_delta = max_delta;
    cfg.sync_timeout = sync_timeout;
    f->n_out = 0;
    if (dyrac_actuator_node_init(&f->node, &cfg, ffi_tx, f) != 0) {
        free(f);
        return NULL;
    }
    return f;
}

void dyrac_ffi_node_boot(struct ffi_node *f) { dyrac_actuator_node_boot(&f->node); }

void dyrac_ffi_node_frame(struct ffi_node *f, uint32_t frame_id, const uint8_t *data, uint8_t len)
{
    dyrac_actuator_node_on_frame(&f->node, frame_id, data, len);
}

void dyrac_ffi_node_sync_lost(struct ffi_node *f) { dyrac_actuator_node_sync_lost(&f->node); }
void dyrac_ffi_node_tick(struct ffi_node *f, double now) { dyrac_actuator_node_tick(&f->node, now); }
void dyrac_ffi_node_send_status(struct ffi_node *f) { dyrac_actuator_node_send_status(&f->node); }
int dyrac_ffi_node_state(const struct ffi_node *f) { return (int)f->node.state; }
int dyrac_ffi_node_faults(const struct ffi_node *f) { return (int)f->node.faults; }
long long dyrac_ffi_node_cycle(const struct ffi_node *f) { return (long long)f->node.cycle; }
unsigned dyrac_ffi_node_rejected(const struct ffi_node *f) { return f->node.rejected_requests; }

/* Take the frames sent since the last call: ids, lengths, data (64 bytes each); returns the count. */
int dyrac_ffi_node_take(struct ffi_node *f, uint32_t *ids, uint8_t *lens, uint8_t *data, int max)
{
    int i, n = f->n_out < max ? f->n_out : max;
    for (i = 0; i < n; i++) {
        ids[i] = f->out_id[i];
        lens[i] = f->out_len[i];
        memcpy(&data[64 * i], f->out_data[i], 64);
    }
    f->n_out = 0;
    return n;
}

/*
 * Feed n frames (ids[i], lens[i], data[64 i ..]) to the node in order, dropping what it
 * sends (for benchmarks: one call, no per-frame crossing of the ctypes boundary).
 */
void dyrac_ffi_node_feed(struct ffi_node *f, int n, const uint32_t *ids, const uint8_t *lens,
                         const uint8_t *data)
{
    int i;
    for (i = 0; i < n; i++) {
        dyrac_actuator_node_on_frame(&f->node, ids[i], &data[64 * i], lens[i]);
        f->n_out = 0;
    }
}
