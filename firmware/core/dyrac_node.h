/*
 * What every node of the bench shares: lifecycle, SYNC-driven time, the
 * set-point watchdog, the status heartbeat and the protocol identity. The
 * same contract as sim_ecu/node.py, which dyrac conformance checks:
 *
 *   DISABLED --CONFIGURE--> READY --ENABLE--> ENABLED
 *   READY, ENABLED --DISABLE--> DISABLED
 *   any --fault--> FAULT --FAULT_RESET--> DISABLED (fault bits cleared)
 *
 * A request that does not apply in the current state (or an unknown
 * command) is ignored and counted; NONE is ignored silently; IDENTIFY sends
 * the identity frame and changes nothing (the identity also goes out once at
 * boot). The status frame goes out on
 * every SYNC whose cycle is a multiple of the status cycle time, and at once
 * on every state change. Watchdog: in ENABLED, no valid set point for
 * watchdog_cycles SYNC periods -> FAULT with SETPOINT_TIMEOUT.
 *
 * Portable C99, no operating-system calls: frames leave through the
 * dyrac_tx_fn the integrator gives (CAN driver, socket, test harness).
 */
#ifndef DYRAC_NODE_H
#define DYRAC_NODE_H

#include <stdbool.h>
#include <stdint.h>

#include "dyrac_frames.h"

enum dyrac_node_state {
    DYRAC_STATE_BOOT = 0,
    DYRAC_STATE_DISABLED = 1,
    DYRAC_STATE_READY = 2,
    DYRAC_STATE_ENABLED = 3,
    DYRAC_STATE_FAULT = 4
};

enum dyrac_node_command {
    DYRAC_CMD_NONE = 0,
    DYRAC_CMD_CONFIGURE = 1,
    DYRAC_CMD_ENABLE = 2,
    DYRAC_CMD_DISABLE = 3,
    DYRAC_CMD_FAULT_RESET = 4,
    DYRAC_CMD_IDENTIFY = 5
};

enum dyrac_node_target { DYRAC_TARGET_ALL = 0, DYRAC_TARGET_ACTUATOR = 2, DYRAC_TARGET_HANDLE = 3 };

/* Fault bits (the Faults signal of every status frame, see the DBC comment). */
#define DYRAC_FAULT_SETPOINT_TIMEOUT (1u << 0)
#define DYRAC_FAULT_E2E_ERROR (1u << 1)
#define DYRAC_FAULT_SYNC_LOST (1u << 2)
#define DYRAC_FAULT_SETPOINT_LIMIT (1u << 3)
#define DYRAC_FAULT_INTERNAL (1u << 4)
#define DYRAC_FAULT_FEEDBACK_STALE (1u << 5)
#define DYRAC_FAULT_NODE_LOST (1u << 6)

/* Send one frame; returns 0 on success. Failures are counted, never fatal. */
typedef int (*dyrac_tx_fn)(void *ctx, const struct dyrac_frame_desc *msg, const uint8_t *data, uint8_t len);

/* New state after command in state, or -1 when the request does not apply. */
int dyrac_node_transition(enum dyrac_node_state state, enum dyrac_node_command command);

/* The SYNC period in s (GenMsgCycleTime of SYNC in the DBC). */
double dyrac_sync_period(void);

/* Watchdog periods for a timeout in s (as sim_ecu: ceil(timeout / period - 1e-9), >= 1). */
int32_t dyrac_watchdog_cycles(double timeout, double period);

#endif
