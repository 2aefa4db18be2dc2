/*
 * The Dyrac actuator ECU as a bench node: the lifecycle of dyrac_node.h
 * around the actuator model, the same behaviour as sim_ecu/actuator.py.
 *
 * Receives SYNC, NODE_CTRL, ENV_CFG, JOINT_CMD, STIFF_CMD; sends JOINT_STATE
 * and STIFF_STATE on every SYNC (sampled before the step), ACTUATOR_STATUS
 * and ACTUATOR_IDENTITY.
 *
 * The tick: on each valid SYNC the node checks its watchdog, samples and
 * sends its state, then steps the model by one period with the newest valid
 * set points, so a command sent after SYNC(k) acts from SYNC(k+1).
 *
 * ENABLED: the joint motor tracks PosSet, the stiffness motor KSet/BSet, once
 * both set points arrived after enabling (it holds until then). Every other
 * state is the safe state: the joint holds where it was when the state was
 * entered, the elastic element goes to safe_stiffness/safe_damping (soft).
 * The watchdog is fed with the older of the two set points' arrival. An
 * ENABLED node that receives a set point outside its DBC range goes to FAULT
 * with SETPOINT_LIMIT and never applies it.
 *
 * The integrator calls dyrac_actuator_node_boot() once, then
 * dyrac_actuator_node_on_frame() for every frame received (any id: others
 * are counted and ignored), and dyrac_actuator_node_tick() with its own
 * monotonic clock after each batch of frames and at least every millisecond:
 * SYNC supervision (ENABLED without SYNC for sync_timeout -> FAULT, SYNC_LOST)
 * and the idle heartbeat (the status every idle_heartbeat while no SYNC comes,
 * the first when the SYNC timeout expires, on a fixed grid from there: a late
 * beat does not move the next ones, slots a stalled clock missed are skipped),
 * and, when the SYNC timeout expires, forgetting the counter sequences of every
 * message received (NODE-E2E-9: the next master's first frames are taken), as
 * sim_ecu.node.SimNode.tick.
 */
#ifndef DYRAC_ACTUATOR_NODE_H
#define DYRAC_ACTUATOR_NODE_H

#include <stdint.h>

#include "dyrac_e2e.h"
#include "dyrac_model.h"
#include "dyrac_node.h"

struct dyrac_actuator_config {
    struct dyrac_actuator_params model;
    double watchdog_timeout;   /* s without a valid set point -> FAULT */
    double safe_stiffness;     /* N m/rad */
    double safe_damping;       /* N m s/rad */
    double initial_position;   /* rad */
    uint8_t max_delta;         /* E2E: largest accepted counter jump */
    uint16_t firmware_version; /* reported in the identity frame */
    double sync_timeout;       /* s of the own clock without SYNC -> SYNC lost (10 ms) */
    double idle_heartbeat;     /* s between status frames while no SYNC comes (10 ms) */
};

/* The defaults of harness/defaults.toml and sim_ecu.actuator.ActuatorNodeConfig. */
void dyrac_actuator_config_default(struct dyrac_actuator_config *cfg);

/* One received message: E2E state and the newest valid values. */
struct dyrac_rx_slot {
    const struct dyrac_frame_desc *msg;
    struct dyrac_e2e_rx e2e;
    double values[8];
    uint32_t updates;
};

enum { DYRAC_ACT_RX_SYNC, DYRAC_ACT_RX_CTRL, DYRAC_ACT_RX_ENV, DYRAC_ACT_RX_JOINT, DYRAC_ACT_RX_STIFF,
       DYRAC_ACT_N_RX };

struct dyrac_actuator_node {
    struct dyrac_actuator_config cfg;
    struct dyrac_actuator_model model;
    dyrac_tx_fn tx;
    void *tx_ctx;
    double period;
    int32_t watchdog_cycles;
    int32_t status_every;
    enum dyrac_node_state state;
    uint16_t faults;
    int64_t cycle;             /* last SYNC cycle, -1 before the first */
    int64_t last_setpoint_cycle;
    int64_t joint_cycle, stiff_cycle;
    uint32_t rejected_requests;
    uint32_t unknown_ids;
    uint32_t tx_errors;
    struct dyrac_rx_slot rx[DYRAC_ACT_N_RX];
    uint8_t counter_joint, counter_stiff, counter_status, counter_identity;
    double hold;
    bool tracking;
    uint32_t seen_joint, seen_stiff;
    /* the own clock (dyrac_actuator_node_tick) */
    uint32_t syncs, clock_syncs; /* valid SYNCs received; as seen by the last tick */
    bool clock_started;
    double last_sync;            /* own clock at the last SYNC (or the first tick) */
    double next_beat;            /* the idle heartbeat's next slot, < 0: no grid yet */
};

/* Returns 0, or -1 for a configuration the node cannot run with. */
int dyrac_actuator_node_init(struct dyrac_actuator_node *n, const struct dyrac_actuator_config *cfg,
                             dyrac_tx_fn tx, void *tx_ctx);
/* At power-up: announce the identity. */
void dyrac_actuator_node_boot(struct dyrac_actuator_node *n);
void dyrac_actuator_node_on_frame(struct dyrac_actuator_node *n, uint32_t frame_id,
                                  const uint8_t *data, uint8_t len);
/* The own clock reads now (s, monotonic): SYNC supervision and the idle heartbeat. */
void dyrac_actuator_node_tick(struct dyrac_actuator_node *n, double now);
/* SYNC stopped (called by the tick): ENABLED -> FAULT with SYNC_LOST. */
void dyrac_actuator_node_sync_lost(struct dyrac_actuator_node *n);
void dyrac_actuator_node_send_status(struct dyrac_actuator_node *n);
void dyrac_actuator_node_send_identity(struct dyrac_actuator_node *n);
/* Frames received but not applied (E2E ERROR, REPEATED, WRONG_SEQUENCE, STALE). */
uint32_t dyrac_actuator_node_refused(const struct dyrac_actuator_node *n);

#endif
