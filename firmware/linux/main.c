/*
 * dyrac-actuator: the reference actuator node as a Linux process on SocketCAN.
 *
 * Only this file knows about the operating system: a raw CAN FD socket
 * (CAN_RAW_FD_FRAMES) with kernel filters for the ids the node receives,
 * a monotonic clock (passed to the core's tick: SYNC supervision and the idle heartbeat), and
 * SIGINT/SIGTERM for a clean exit. The node itself (firmware/core) is what a
 * port to a microcontroller keeps; this file is what it replaces.
 *
 * As the Python node process (dyrac sim-ecu, sim_ecu/runner.py, SimNode.tick):
 *   - an ENABLED node without SYNC for --sync-timeout s goes to FAULT (SYNC_LOST);
 *   - while no SYNC comes, the status frame goes out every --idle-heartbeat s, the first
 *     when the SYNC timeout expires, on a fixed grid from there.
 * Prints one line on stderr when ready and one when it ends. Exit 0 on a
 * signal or the end of --duration, 1 on a bus error, 2 on bad input.
 */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <math.h>
#include <net/if.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include <linux/can.h>
#include <linux/can/raw.h>

#include "dyrac_actuator_node.h"

static volatile sig_atomic_t stop_requested = 0;

static void on_signal(int signum)
{
    (void)signum;
    stop_requested = 1;
}

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

struct link {
    int fd;
    unsigned long tx_frames;
    unsigned long tx_failed;
    char last_error[128];
};

static int tx_socketcan(void *ctx, const struct dyrac_frame_desc *msg, const uint8_t *data, uint8_t len)
{
    struct link *l = ctx;
    ssize_t n;
    if (msg->is_fd) {
        struct canfd_frame f;
        memset(&f, 0, sizeof f);
        f.can_id = msg->frame_id;
        f.len = len;
        f.flags = msg->brs ? CANFD_BRS : 0;
        memcpy(f.data, data, len);
        n = write(l->fd, &f, CANFD_MTU);
        if (n == (ssize_t)CANFD_MTU) {
            l->tx_frames++;
            return 0;
        }
    } else {
        struct can_frame f;
        memset(&f, 0, sizeof f);
        f.can_id = msg->frame_id;
        f.can_dlc = len;
        memcpy(f.data, data, len);
        n = write(l->fd, &f, CAN_MTU);
        if (n == (ssize_t)CAN_MTU) {
            l->tx_frames++;
            return 0;
        }
    }
    l->tx_failed++;
    snprintf(l->last_error, sizeof l->last_error, "%s", strerror(errno));
    return -1;
}

static void usage(FILE *out)
{
    fprintf(out,
            "usage: dyrac-actuator --channel IFACE [options]\n"
            "\n"
            "The reference Dyrac actuator node (C firmware core) on a SocketCAN interface.\n"
            "\n"
            "options:\n"
            "  -c, --channel IFACE       SocketCAN interface, e.g. vcan0, can0 (required)\n"
            "  --sync-timeout SECONDS    ENABLED node without SYNC this long -> FAULT (default 0.01)\n"
            "  --idle-heartbeat SECONDS  status period while no SYNC comes (default 0.01)\n"
            "  --watchdog-timeout SECONDS  no valid set point this long -> FAULT (default 0.01)\n"
            "  --max-delta-counter N     E2E: largest accepted counter jump, 2..2 (default 2)\n"
            "  --relaxed-timing          on a vcan only: --sync-timeout and --watchdog-timeout may\n"
            "                            exceed the safety envelope's 0.01 s, up to 5 s (tests)\n"
            "  --duration SECONDS        stop after this long (default: until SIGINT/SIGTERM)\n"
            "  --identity                print the protocol identity (major minor 0xHASH) and exit\n"
            "  -h, --help                show this help and exit\n");
}

static int bad_input(const char *what)
{
    fprintf(stderr, "dyrac-actuator: error: %s\n", what);
    return 2;
}

static int parse_seconds(const char *text, double *out)
{
    char *end = NULL;
    double v;
    if (text == NULL) {
        return -1;
    }
    errno = 0;
    v = strtod(text, &end);
    if (errno != 0 || end == text || *end != '\0' || !isfinite(v) || !(v > 0.0)) {
        return -1;
    }
    *out = v;
    return 0;
}

int main(int argc, char **argv)
{
    static const uint32_t rx_ids[] = {DYRAC_SYNC_FRAME_ID, DYRAC_NODE_CTRL_FRAME_ID, DYRAC_ENV_CFG_FRAME_ID,
                                      DYRAC_JOINT_CMD_FRAME_ID, DYRAC_STIFF_CMD_FRAME_ID};
    struct can_filter filters[sizeof rx_ids / sizeof rx_ids[0]];
    const char *channel = NULL;
    double sync_timeout = 0.010, idle_heartbeat = 0.010, duration = -1.0, watchdog = -1.0;
    long max_delta = 2;
    int relaxed = 0;
    double timing_max;
    struct dyrac_actuator_config cfg;
    struct dyrac_actuator_node node;
    struct link link;
    struct sockaddr_can addr;
    struct sigaction sa;
    unsigned int ifindex;
    int enable = 1, i, rc = 0;
    double t0;
    char msg[320];

    for (i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *val = (i + 1 < argc) ? argv[i + 1] : NULL;
        if (strcmp(a, "-h") == 0 || strcmp(a, "--help") == 0) {
            usage(stdout);
            return 0;
        } else if (strcmp(a, "--identity") == 0) {
            printf("%u %u 0x%08lx\n", (unsigned)DYRAC_PROTOCOL_MAJOR, (unsigned)DYRAC_PROTOCOL_MINOR,
                   (unsigned long)DYRAC_DBC_HASH);
            return 0;
        } else if (strcmp(a, "-c") == 0 || strcmp(a, "--channel") == 0) {
            if (val == NULL || *val == '\0') {
                return bad_input("--channel needs an interface name");
            }
            channel = val;
            i++;
        } else if (strcmp(a, "--sync-timeout") == 0 || strcmp(a, "--idle-heartbeat") == 0
                   || strcmp(a, "--duration") == 0 || strcmp(a, "--watchdog-timeout") == 0) {
            double v;
            if (parse_seconds(val, &v) != 0) {
                snprintf(msg, sizeof msg, "%s needs a positive number of seconds, got %s", a,
                         val ? val : "nothing");
                return bad_input(msg);
            }
            if (strcmp(a, "--sync-timeout") == 0) {
                sync_timeout = v;
            } else if (strcmp(a, "--idle-heartbeat") == 0) {
                idle_heartbeat = v;
            } else if (strcmp(a, "--duration") == 0) {
                duration = v;
            } else {
                watchdog = v;
            }
            i++;
        } else if (strcmp(a, "--relaxed-timing") == 0) {
            relaxed = 1;
        } else if (strcmp(a, "--max-delta-counter") == 0) {
            char *end = NULL;
            errno = 0;
            max_delta = val ? strtol(val, &end, 10) : 0;
            if (val == NULL || end == val || *end != '\0' || errno != 0 || max_delta < 2
                || max_delta > (long)DYRAC_ENVELOPE_TIMING_MAX_DELTA_COUNTER) {
                snprintf(msg, sizeof msg, "--max-delta-counter must be in 2..%d (NODE-E2E-4 and the safety envelope's "
                         "timing.max_delta_counter), got %s", (int)DYRAC_ENVELOPE_TIMING_MAX_DELTA_COUNTER,
                         val ? val : "nothing");
                return bad_input(msg);
            }
            i++;
        } else {
            snprintf(msg, sizeof msg, "unknown argument %s (see --help)", a);
            return bad_input(msg);
        }
    }
    if (channel == NULL) {
        return bad_input("--channel is required (see --help)");
    }
    if (strlen(channel) >= IF_NAMESIZE) {
        return bad_input("--channel: interface name too long");
    }
    if (watchdog > 0.0 && watchdog < 2.0 * dyrac_sync_period()) {
        return bad_input("--watchdog-timeout must be at least two SYNC periods");
    }
    if (relaxed && strncmp(channel, "vcan", 4) != 0) {
        snprintf(msg, sizeof msg, "--relaxed-timing applies only on a vcan (no hardware), not %s", channel);
        return bad_input(msg);
    }
    /* the safety envelope bounds every time option: no option value reaches an integer conversion
       unbounded (the watchdog in SYNC periods, the heartbeat grid) */
    timing_max = relaxed ? DYRAC_ENVELOPE_OVERRIDE_WATCHDOG_TIMEOUT : DYRAC_ENVELOPE_TIMING_WATCHDOG_TIMEOUT;
    if (watchdog > timing_max || sync_timeout > timing_max) {
        snprintf(msg, sizeof msg, "%s %g is beyond the safety envelope's %s = %g s (dyrac.envelope.toml)%s",
                 watchdog > timing_max ? "--watchdog-timeout" : "--sync-timeout",
                 watchdog > timing_max ? watchdog : sync_timeout,
                 relaxed ? "override.watchdog_timeout" : "timing.watchdog_timeout", timing_max,
                 relaxed ? "" : "; --relaxed-timing on a vcan allows up to 5 s");
        return bad_input(msg);
    }
    if (idle_heartbeat > 1.0) {
        return bad_input("--idle-heartbeat must be at most 1 s");
    }
    if (duration > 1e7) {
        return bad_input("--duration must be at most 1e7 s");
    }

    dyrac_actuator_config_default(&cfg);
    cfg.max_delta = (uint8_t)max_delta;
    cfg.sync_timeout = sync_timeout;
    cfg.idle_heartbeat = idle_heartbeat;
    if (watchdog > 0.0) {
        cfg.watchdog_timeout = watchdog;
    }

    ifindex = if_nametoindex(channel);
    if (ifindex == 0) {
        snprintf(msg, sizeof msg, "--channel %s: no such network interface", channel);
        return bad_input(msg);
    }
    link.fd = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    link.tx_frames = link.tx_failed = 0;
    link.last_error[0] = '\0';
    if (link.fd < 0) {
        fprintf(stderr, "dyrac-actuator: error: no CAN sockets here: %s\n", strerror(errno));
        return 1;
    }
    if (setsockopt(link.fd, SOL_CAN_RAW, CAN_RAW_FD_FRAMES, &enable, sizeof enable) != 0) {
        fprintf(stderr, "dyrac-actuator: error: %s does not take CAN FD frames: %s\n", channel, strerror(errno));
        close(link.fd);
        return 1;
    }
    for (i = 0; i < (int)(sizeof rx_ids / sizeof rx_ids[0]); i++) {
        filters[i].can_id = rx_ids[i];
        filters[i].can_mask = CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_SFF_MASK;
    }
    if (setsockopt(link.fd, SOL_CAN_RAW, CAN_RAW_FILTER, filters, sizeof filters) != 0) {
        fprintf(stderr, "dyrac-actuator: error: kernel filters: %s\n", strerror(errno));
        close(link.fd);
        return 1;
    }
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = (int)ifindex;
    if (bind(link.fd, (struct sockaddr *)&addr, sizeof addr) != 0) {
        fprintf(stderr, "dyrac-actuator: error: cannot bind to %s: %s\n", channel, strerror(errno));
        close(link.fd);
        return 1;
    }

    if (dyrac_actuator_node_init(&node, &cfg, tx_socketcan, &link) != 0) {
        close(link.fd);
        return bad_input("--watchdog-timeout must be at least two SYNC periods");
    }

    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);

    fprintf(stderr, "dyrac-actuator: actuator on socketcan %s, protocol %u.%u #%08lx\n", channel,
            (unsigned)DYRAC_PROTOCOL_MAJOR, (unsigned)DYRAC_PROTOCOL_MINOR, (unsigned long)DYRAC_DBC_HASH);
    fflush(stderr);
    dyrac_actuator_node_boot(&node);

    t0 = now_s();
    dyrac_actuator_node_tick(&node, t0); /* the own clock starts */
    while (!stop_requested) {
        struct pollfd pfd;
        double now;
        int ready;
        pfd.fd = link.fd;
        pfd.events = POLLIN;
        pfd.revents = 0;
        ready = poll(&pfd, 1, 1);
        if (ready < 0) {
            if (errno == EINTR) {
                continue;
            }
            fprintf(stderr, "dyrac-actuator: error: poll: %s\n", strerror(errno));
            rc = 1;
            break;
        }
        if (ready > 0) {
            /* drain what is queued, in arrival order */
            for (;;) {
                struct canfd_frame f;
                ssize_t n = recv(link.fd, &f, sizeof f, MSG_DONTWAIT);
                if (n < 0) {
                    if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR) {
                        fprintf(stderr, "dyrac-actuator: error: read: %s\n", strerror(errno));
                        rc = 1;
                        stop_requested = 1;
                    }
                    break;
                }
                if (n != (ssize_t)CANFD_MTU && n != (ssize_t)CAN_MTU) {
                    continue;
                }
                if ((f.can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG)) != 0u) {
                    node.unknown_ids++;
                    continue;
                }
                dyrac_actuator_node_on_frame(&node, f.can_id & CAN_SFF_MASK, f.data, f.len);
            }
        }
        now = now_s();
        dyrac_actuator_node_tick(&node, now); /* SYNC supervision, the idle heartbeat */
        if (duration > 0.0 && now - t0 >= duration) {
            break;
        }
    }
    if (link.tx_failed != 0u) {
        fprintf(stderr, "dyrac-actuator: %lu frames not sent (last: %s)\n", link.tx_failed, link.last_error);
    }
    fprintf(stderr, "dyrac-actuator: actuator ended %s at cycle %lld, %lu frames refused\n",
            node.state == DYRAC_STATE_BOOT       ? "BOOT"
            : node.state == DYRAC_STATE_DISABLED ? "DISABLED"
            : node.state == DYRAC_STATE_READY    ? "READY"
            : node.state == DYRAC_STATE_ENABLED  ? "ENABLED"
                                                 : "FAULT",
            (long long)node.cycle, (unsigned long)dyrac_actuator_node_refused(&node));
    close(link.fd);
    return rc;
}
