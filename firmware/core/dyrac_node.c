#include <math.h>

#include "dyrac_node.h"

int dyrac_node_transition(enum dyrac_node_state state, enum dyrac_node_command command)
{
    switch (command) {
    case DYRAC_CMD_CONFIGURE:
        return state == DYRAC_STATE_DISABLED ? (int)DYRAC_STATE_READY : -1;
    case DYRAC_CMD_ENABLE:
        return state == DYRAC_STATE_READY ? (int)DYRAC_STATE_ENABLED : -1;
    case DYRAC_CMD_DISABLE:
        return (state == DYRAC_STATE_READY || state == DYRAC_STATE_ENABLED) ? (int)DYRAC_STATE_DISABLED : -1;
    case DYRAC_CMD_FAULT_RESET:
        return state == DYRAC_STATE_FAULT ? (int)DYRAC_STATE_DISABLED : -1;
    case DYRAC_CMD_NONE:
    case DYRAC_CMD_IDENTIFY:
    default:
        return -1;
    }
}

double dyrac_sync_period(void)
{
    return (double)DYRAC_SYNC_CYCLE_TIME_MS / 1000.0;
}

int32_t dyrac_watchdog_cycles(double timeout, double period)
{
    double n = ceil(timeout / period - 1e-9);
    /* bounded before the conversion: a double beyond int32_t's range converts with undefined
       behaviour (NaN compares false and gives 1) */
    if (!(n >= 1.0)) {
        return 1;
    }
    return n >= 2147483647.0 ? INT32_MAX : (int32_t)n;
}
