#include <math.h>
#include <stddef.h>

#include "dyrac_actuator_node.h"

void dyrac_actuator_config_default(struct dyrac_actuator_config *cfg)
{
    dyrac_actuator_params_default(&cfg->model);
    cfg->watchdog_timeout = 0.010;
    cfg->safe_stiffness = 10.0;
    cfg->safe_damping = 0.5;
    cfg->initial_position = 0.0;
    cfg->max_delta = 2u;
    cfg->firmware_version = 1u;
    cfg->sync_timeout = 0.010;
    cfg->idle_heartbeat = 0.010;
}

static void send(struct dyrac_actuator_node *n, const struct dyrac_frame_desc *msg, uint8_t *counter,
                 const double *values)
{
    uint8_t buf[64];
    /* a SYNC-bound frame carries the cycle of the SYNC it answers (others ignore it) */
    int len = msg->encode(buf, sizeof buf, *counter, (uint16_t)((uint64_t)n->cycle & 0xffffu), values);
    *counter = (uint8_t)(*counter + 1u);
    if (len < 0 || n->tx(n->tx_ctx, msg, buf, (uint8_t)len) != 0) {
        n->tx_errors++;
    }
}

static const struct dyrac_frame_desc *find(uint32_t frame_id)
{
    return dyrac_frame_find(frame_id);
}

int dyrac_actuator_node_init(struct dyrac_actuator_node *n, const struct dyrac_actuator_config *cfg,
                             dyrac_tx_fn tx, void *tx_ctx)
{
    static const uint32_t ids[DYRAC_ACT_N_RX] = {
        DYRAC_SYNC_FRAME_ID, DYRAC_NODE_CTRL_FRAME_ID, DYRAC_ENV_CFG_FRAME_ID,
        DYRAC_JOINT_CMD_FRAME_ID, DYRAC_STIFF_CMD_FRAME_ID};
    int i, j;
    double status_cycle;

    n->cfg = *cfg;
    n->tx = tx;
    n->tx_ctx = tx_ctx;
    n->period = dyrac_sync_period();
    /* every figure within the safety envelope (the watchdog up to its override bound) */
    if (!(cfg->watchdog_timeout >= 2.0 * n->period)
        || !(cfg->watchdog_timeout <= DYRAC_ENVELOPE_OVERRIDE_WATCHDOG_TIMEOUT)
        || !(cfg->safe_stiffness >= 0.0 && cfg->safe_stiffness <= DYRAC_ENVELOPE_ACTUATOR_SOFT_STIFFNESS)
        || !(cfg->safe_damping >= 0.0 && cfg->safe_damping <= DYRAC_ENVELOPE_ACTUATOR_SOFT_DAMPING)
        || cfg->max_delta > DYRAC_ENVELOPE_TIMING_MAX_DELTA_COUNTER || tx == NULL
        || !(cfg->sync_timeout > 0.0 && cfg->sync_timeout <= DYRAC_ENVELOPE_OVERRIDE_WATCHDOG_TIMEOUT)
        || !(cfg->idle_heartbeat > 0.0 && cfg->idle_heartbeat <= 1.0)) {
        return -1;
    }
    n->watchdog_cycles = dyrac_watchdog_cycles(cfg->watchdog_timeout, n->period);
    status_cycle = (double)DYRAC_ACTUATOR_STATUS_CYCLE_TIME_MS / 1000.0;
    n->status_every = (int32_t)rint((status_cycle > 0.0 ? status_cycle : 0.01) / n->period);
    if (n->status_every < 1) {
        n->status_every = 1;
    }
    if (dyrac_actuator_model_init(&n->model, &cfg->model, n->period, cfg->safe_stiffness,
                                  cfg->safe_damping) != 0) {
        return -1;
    }
    dyrac_actuator_model_reset(&n->model, cfg->initial_position, cfg->safe_stiffness, cfg->safe_damping);
    for (i = 0; i < (int)DYRAC_ACT_N_RX; i++) {
        struct dyrac_rx_slot *s = &n->rx[i];
        s->msg = find(ids[i]);
        if (s->msg == NULL || s->msg->n_signals > 8u
            || dyrac_e2e_rx_init(&s->e2e, s->msg->length, s->msg->data_id, cfg->max_delta, 3u) != 0) {
            return -1;
        }
        for (j = 0; j < 8; j++) {
            s->values[j] = 0.0;
        }
        s->updates = 0u;
    }
    n->state = DYRAC_STATE_DISABLED;
    n->faults = 0u;
    n->cycle = -1;
    n->last_setpoint_cycle = -1;
    n->joint_cycle = -1;
    n->stiff_cycle = -1;
    n->rejected_requests = 0u;
    n->unknown_ids = 0u;
    n->tx_errors = 0u;
    n->counter_joint = n->counter_stiff = n->counter_status = n->counter_identity = 0u;
    n->hold = cfg->initial_position;
    n->tracking = false;
    n->seen_joint = n->seen_stiff = 0u;
    n->syncs = n->clock_syncs = 0u;
    n->clock_started = false;
    n->last_sync = 0.0;
    n->next_beat = -1.0;
    return 0;
}

void dyrac_actuator_node_send_status(struct dyrac_actuator_node *n)
{
    double v[DYRAC_ACTUATOR_STATUS_N_SIGNALS];
    v[DYRAC_ACTUATOR_STATUS_STATE_INDEX] = (double)n->state;
    v[DYRAC_ACTUATOR_STATUS_FAULTS_INDEX] = (double)n->faults;
    send(n, find(DYRAC_ACTUATOR_STATUS_FRAME_ID), &n->counter_status, v);
}

void dyrac_actuator_node_send_identity(struct dyrac_actuator_node *n)
{
    double v[DYRAC_ACTUATOR_IDENTITY_N_SIGNALS];
    v[DYRAC_ACTUATOR_IDENTITY_PROTOCOL_MAJOR_INDEX] = (double)DYRAC_PROTOCOL_MAJOR;
    v[DYRAC_ACTUATOR_IDENTITY_PROTOCOL_MINOR_INDEX] = (double)DYRAC_PROTOCOL_MINOR;
    v[DYRAC_ACTUATOR_IDENTITY_DBC_HASH_INDEX] = (double)DYRAC_DBC_HASH;
    v[DYRAC_ACTUATOR_IDENTITY_FIRMWARE_VERSION_INDEX] = (double)n->cfg.firmware_version;
    send(n, find(DYRAC_ACTUATOR_IDENTITY_FRAME_ID), &n->counter_identity, v);
}

void dyrac_actuator_node_boot(struct dyrac_actuator_node *n)
{
    dyrac_actuator_node_send_identity(n);
}

/* a value outside its signal's DBC range (half an LSB of slack), as sim_ecu.node.out_of_range */
static bool out_of_range(const struct dyrac_rx_slot *s)
{
    const struct dyrac_frame_desc *d = s->msg;
    int i;
    for (i = 0; i < (int)d->n_signals; i++) {
        double v = s->values[i];
        if (v < d->minimum[i] - d->scale[i] / 2 || v > d->maximum[i] + d->scale[i] / 2) {
            return true;
        }
    }
    return false;
}

/* the behaviour of a new state: the watchdog starts afresh, the joint holds */
static void on_state_change(struct dyrac_actuator_node *n)
{
    n->joint_cycle = n->stiff_cycle = n->cycle;
    n->hold = dyrac_actuator_motor_position(&n->model);
    n->tracking = false;
    n->seen_joint = n->rx[DYRAC_ACT_RX_JOINT].updates;
    n->seen_stiff = n->rx[DYRAC_ACT_RX_STIFF].updates;
}

static void enter(struct dyrac_actuator_node *n, enum dyrac_node_state state)
{
    int i;
    n->state = state;
    if (state == DYRAC_STATE_ENABLED) {
        n->last_setpoint_cycle = n->cycle;
        for (i = 0; i < (int)DYRAC_ACT_N_RX; i++) { /* a fresh anomaly window */
            dyrac_e2e_rx_clear_window(&n->rx[i].e2e);
        }
        /* set points late within the watchdog are only missing (as Endpoint.set_late_cycles) */
        for (i = DYRAC_ACT_RX_JOINT; i <= DYRAC_ACT_RX_STIFF; i++) {
            int32_t late = n->watchdog_cycles > 65535 ? 65535 : n->watchdog_cycles;
            n->rx[i].e2e.late_cycles = (uint16_t)(late > (int32_t)DYRAC_E2E_LATE_CYCLES ? late
                                                  : (int32_t)DYRAC_E2E_LATE_CYCLES);
        }
    }
    on_state_change(n);
    dyrac_actuator_node_send_status(n);
}

static void fault(struct dyrac_actuator_node *n, uint16_t bits)
{
    n->faults = (uint16_t)(n->faults | bits);
    if (n->state != DYRAC_STATE_FAULT) {
        enter(n, DYRAC_STATE_FAULT);
    }
}

void dyrac_actuator_node_sync_lost(struct dyrac_actuator_node *n)
{
    if (n->state == DYRAC_STATE_ENABLED) {
        fault(n, DYRAC_FAULT_SYNC_LOST);
    }
}

void dyrac_actuator_node_tick(struct dyrac_actuator_node *n, double now)
{
    double hb = n->cfg.idle_heartbeat;
    if (!n->clock_started) { /* powered on: the clock starts */
        n->clock_started = true;
        n->last_sync = now;
    }
    if (n->syncs != n->clock_syncs) { /* a SYNC came since the last tick */
        n->clock_syncs = n->syncs;
        n->last_sync = now;
        n->next_beat = -1.0;
        return;
    }
    if (now - n->last_sync < n->cfg.sync_timeout - 1e-9) {
        return;
    }
    dyrac_actuator_node_sync_lost(n);
    if (n->next_beat < 0.0) {
        int i;
        n->next_beat = n->last_sync + n->cfg.sync_timeout; /* the grid starts when the timeout expires */
        /* the master is gone: forget its counter sequences, as a boot does, so the next master's
           first SYNC and first request are taken (NODE-E2E-9); a running master never lets this
           happen, so one injected frame still cannot move a receiver onto itself (NODE-E2E-5) */
        for (i = 0; i < (int)DYRAC_ACT_N_RX; i++) {
            dyrac_e2e_rx_reset(&n->rx[i].e2e);
        }
    }
    if (now >= n->next_beat - 1e-9) {
        /* the next slot of that grid: a late beat does not move the next ones, and the slots a
           stall missed are skipped, not sent in a burst (NODE-ST-4); doubles only, no integer
           conversion */
        dyrac_actuator_node_send_status(n);
        n->next_beat += hb * (floor((now - n->next_beat) / hb + 1e-9) + 1.0);
    }
}

static void on_ctrl(struct dyrac_actuator_node *n, const double *v)
{
    double target = v[DYRAC_NODE_CTRL_TARGET_INDEX];
    double command = v[DYRAC_NODE_CTRL_COMMAND_INDEX];
    int next;
    if (target != (double)DYRAC_TARGET_ALL && target != (double)DYRAC_TARGET_ACTUATOR) {
        return;
    }
    if (command == (double)DYRAC_CMD_IDENTIFY) {
        dyrac_actuator_node_send_identity(n);
        return;
    }
    if (!(command >= 0.0 && command <= (double)DYRAC_CMD_IDENTIFY)) {
        n->rejected_requests++;
        return;
    }
    next = dyrac_node_transition(n->state, (enum dyrac_node_command)(int)command);
    if (next < 0) {
        if (command != (double)DYRAC_CMD_NONE) {
            n->rejected_requests++;
        }
        return;
    }
    if (command == (double)DYRAC_CMD_FAULT_RESET) {
        n->faults = 0u;
    }
    enter(n, (enum dyrac_node_state)next);
}

static void on_setpoint(struct dyrac_actuator_node *n, int which)
{
    if (which == DYRAC_ACT_RX_JOINT) {
        n->joint_cycle = n->cycle;
    } else {
        n->stiff_cycle = n->cycle;
    }
    if (n->state == DYRAC_STATE_ENABLED) {
        n->last_setpoint_cycle = n->joint_cycle < n->stiff_cycle ? n->joint_cycle : n->stiff_cycle;
    }
}

static void on_env(struct dyrac_actuator_node *n, const struct dyrac_rx_slot *s)
{
    const double *v = s->values;
    if (out_of_range(s)) { /* ACT-ENV-1: ignored, the previous environment stays, no fault */
        return;
    }
    n->model.wall_position = v[DYRAC_ENV_CFG_WALL_POS_INDEX];
    n->model.wall_enabled = v[DYRAC_ENV_CFG_WALL_ENABLE_INDEX] != 0.0;
}

static void advance(struct dyrac_actuator_node *n)
{
    const struct dyrac_rx_slot *j = &n->rx[DYRAC_ACT_RX_JOINT];
    const struct dyrac_rx_slot *s = &n->rx[DYRAC_ACT_RX_STIFF];
    if (n->state == DYRAC_STATE_ENABLED) {
        if (!n->tracking) {
            /* track only once both set points arrived after enabling */
            n->tracking = j->updates > n->seen_joint && s->updates > n->seen_stiff;
        }
        if (n->tracking) {
            dyrac_actuator_model_step(&n->model, j->values[DYRAC_JOINT_CMD_POS_SET_INDEX],
                                      s->values[DYRAC_STIFF_CMD_K_SET_INDEX],
                                      s->values[DYRAC_STIFF_CMD_B_SET_INDEX]);
            return;
        }
    }
    dyrac_actuator_model_step(&n->model, n->hold, n->cfg.safe_stiffness, n->cfg.safe_damping);
}

static void on_sync(struct dyrac_actuator_node *n, const double *v)
{
    const struct dyrac_actuator_model *m = &n->model;
    double js[DYRAC_JOINT_STATE_N_SIGNALS];
    double ss[DYRAC_STIFF_STATE_N_SIGNALS];
    int64_t cycle = (int64_t)v[DYRAC_SYNC_CYCLE_INDEX];

    n->cycle = cycle;
    n->syncs++;
    /* set points fresh from now on carry this cycle */
    n->rx[DYRAC_ACT_RX_JOINT].e2e.expect = (int32_t)((uint64_t)cycle & 0xffffu);
    n->rx[DYRAC_ACT_RX_STIFF].e2e.expect = (int32_t)((uint64_t)cycle & 0xffffu);
    if (n->state == DYRAC_STATE_ENABLED) { /* repeated E2E anomalies: the safe state */
        int i;
        for (i = 0; i < (int)DYRAC_ACT_N_RX; i++) {
            if (n->rx[i].e2e.tripped) {
                fault(n, DYRAC_FAULT_E2E_ERROR);
                break;
            }
        }
    }
    /* Cycle - c modulo 2^32 (NODE-WD-1): a SYNC whose cycle went backwards fires it, never hides it */
    if (n->state == DYRAC_STATE_ENABLED
        && (uint32_t)(cycle - n->last_setpoint_cycle) >= (uint32_t)n->watchdog_cycles) {
        fault(n, DYRAC_FAULT_SETPOINT_TIMEOUT);
    }
    js[DYRAC_JOINT_STATE_MOTOR_POS_INDEX] = dyrac_actuator_motor_position(m);
    js[DYRAC_JOINT_STATE_TOOL_POS_INDEX] = m->x;
    js[DYRAC_JOINT_STATE_TOOL_VEL_INDEX] = m->v;
    js[DYRAC_JOINT_STATE_SPRING_TORQUE_INDEX] = dyrac_actuator_spring_torque(m);
    ss[DYRAC_STIFF_STATE_K_INDEX] = dyrac_actuator_stiffness(m);
    ss[DYRAC_STIFF_STATE_B_INDEX] = dyrac_actuator_damping(m);
    send(n, find(DYRAC_JOINT_STATE_FRAME_ID), &n->counter_joint, js);
    send(n, find(DYRAC_STIFF_STATE_FRAME_ID), &n->counter_stiff, ss);
    if (cycle % n->status_every == 0) {
        dyrac_actuator_node_send_status(n);
    }
    advance(n);
}

void dyrac_actuator_node_on_frame(struct dyrac_actuator_node *n, uint32_t frame_id,
                                  const uint8_t *data, uint8_t len)
{
    int i;
    for (i = 0; i < (int)DYRAC_ACT_N_RX; i++) {
        struct dyrac_rx_slot *s = &n->rx[i];
        if (s->msg->frame_id != frame_id) {
            continue;
        }
        if (dyrac_e2e_rx_check(&s->e2e, data, len) > DYRAC_E2E_OK_SOME_LOST) {
            return; /* refused: counted in the receiver */
        }
        (void)s->msg->decode(data, len, s->values);
        s->updates++;
        switch (i) {
        case DYRAC_ACT_RX_SYNC: on_sync(n, s->values); break;
        case DYRAC_ACT_RX_CTRL: on_ctrl(n, s->values); break;
        case DYRAC_ACT_RX_ENV: on_env(n, s); break;
        default:
            if (n->state == DYRAC_STATE_ENABLED && out_of_range(s)) {
                fault(n, DYRAC_FAULT_SETPOINT_LIMIT); /* never applied: the safe state holds */
                return;
            }
            on_setpoint(n, i);
            break;
        }
        return;
    }
    n->unknown_ids++;
}

uint32_t dyrac_actuator_node_refused(const struct dyrac_actuator_node *n)
{
    uint32_t sum = 0u;
    int i;
    for (i = 0; i < (int)DYRAC_ACT_N_RX; i++) {
        sum += n->rx[i].e2e.counts[DYRAC_E2E_ERROR] + n->rx[i].e2e.counts[DYRAC_E2E_REPEATED]
               + n->rx[i].e2e.counts[DYRAC_E2E_WRONG_SEQUENCE] + n->rx[i].e2e.counts[DYRAC_E2E_STALE];
    }
    return sum;
}
