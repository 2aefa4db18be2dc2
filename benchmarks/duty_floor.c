/* The like-for-like floor of the real-time loop: the loop's pacing and its duty of work, in C.
 *
 *   duty_floor PERIOD_US DUTY_US SPIN_US CYCLES PRIORITY CPU
 *
 * Every cycle k: deadline t0 + k * PERIOD; sleep (clock_nanosleep, absolute) until SPIN_US
 * before it, spin to it, take the wake-up's lateness (now - deadline), then spin DUTY_US of this
 * thread's CPU time (CLOCK_THREAD_CPUTIME_ID: time preempted does not count as work, as for the
 * loop). A cycle that starts after the next deadline is an overrun and is not slept for: the
 * same rules as loop/clock.py's RealTimeClock. PRIORITY > 0: SCHED_FIFO; CPU >= 0: pinned;
 * memory locked. Prints one line: "lateness_ns p50 p99 max overruns cycles".
 */
#define _GNU_SOURCE
#include <sched.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

static int64_t ns(clockid_t c) {
    struct timespec t;
    clock_gettime(c, &t);
    return (int64_t)t.tv_sec * 1000000000LL + t.tv_nsec;
}

static int cmp(const void *a, const void *b) {
    int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv) {
    if (argc != 7) {
        fprintf(stderr, "usage: duty_floor PERIOD_US DUTY_US SPIN_US CYCLES PRIORITY CPU\n");
        return 2;
    }
    int64_t period = (int64_t)(atof(argv[1]) * 1000), duty = (int64_t)(atof(argv[2]) * 1000);
    int64_t spin = (int64_t)(atof(argv[3]) * 1000);
    long cycles = atol(argv[4]);
    int prio = atoi(argv[5]), cpu = atoi(argv[6]);
    if (cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cpu, &set);
        if (sched_setaffinity(0, sizeof set, &set) != 0) perror("duty_floor: sched_setaffinity");
    }
    if (prio > 0) {
        struct sched_param p = {.sched_priority = prio};
        if (sched_setscheduler(0, SCHED_FIFO, &p) != 0) perror("duty_floor: SCHED_FIFO");
    }
    if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0) perror("duty_floor: mlockall");
    int64_t *late = calloc((size_t)cycles, sizeof *late);
    if (!late) return 1;
    long overruns = 0;
    int64_t t0 = ns(CLOCK_MONOTONIC) + period;
    for (long k = 0; k < cycles; k++) {
        int64_t deadline = t0 + k * period, now = ns(CLOCK_MONOTONIC);
        if (now > deadline + period) {
            overruns++;
        } else {
            int64_t wake = deadline - spin;
            if (wake > now) {
                struct timespec ts = {.tv_sec = wake / 1000000000LL, .tv_nsec = wake % 1000000000LL};
                while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) != 0) {
                }
            }
            while ((now = ns(CLOCK_MONOTONIC)) < deadline) {
            }
        }
        late[k] = now - deadline;
        int64_t c0 = ns(CLOCK_THREAD_CPUTIME_ID);
        while (ns(CLOCK_THREAD_CPUTIME_ID) - c0 < duty) {
        }
    }
    qsort(late, (size_t)cycles, sizeof *late, cmp);
    printf("%lld %lld %lld %ld %ld\n", (long long)late[(cycles - 1) / 2],
           (long long)late[(long)((cycles - 1) * 0.99)], (long long)late[cycles - 1], overruns, cycles);
    return 0;
}
