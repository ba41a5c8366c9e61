/* A bare C sleep loop for bench/bench_priority.py: pinned to one CPU, SCHED_FIFO at the given priority, memory
 * locked, sleeping to absolute CLOCK_MONOTONIC deadlines; prints [[due_s, late_s], ...] of every wake-up later than
 * the threshold.  Usage: stall_probe CPU PERIOD_S SECONDS THRESHOLD_S PRIORITY */
#define _GNU_SOURCE
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include <sys/mman.h>
static double ts(struct timespec *t) { return t->tv_sec + t->tv_nsec * 1e-9; }
int main(int argc, char **argv) {
    int cpu = atoi(argv[1]); double period = atof(argv[2]), seconds = atof(argv[3]), thr = atof(argv[4]);
    cpu_set_t set; CPU_ZERO(&set); CPU_SET(cpu, &set); sched_setaffinity(0, sizeof set, &set);
    struct sched_param sp = { .sched_priority = argc > 5 ? atoi(argv[5]) : 97 }; sched_setscheduler(0, SCHED_FIFO, &sp);
    mlockall(MCL_CURRENT | MCL_FUTURE);
    long n = (long)(seconds / period); static double due_s[200000], late_s[200000]; int m = 0;
    struct timespec t0, now, tgt; clock_gettime(CLOCK_MONOTONIC, &t0);
    double start = ts(&t0) + 0.01;
    for (long k = 0; k < n; k++) {
        double target = start + k * period;
        tgt.tv_sec = (time_t)target; tgt.tv_nsec = (long)((target - tgt.tv_sec) * 1e9);
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &tgt, NULL);
        clock_gettime(CLOCK_MONOTONIC, &now);
        double late = ts(&now) - target;
        if (late > thr && m < 200000) { due_s[m] = target; late_s[m] = late; m++; }
    }
    printf("[");
    for (int i = 0; i < m; i++) printf("%s[%.9f, %.9f]", i ? ", " : "", due_s[i], late_s[i]);
    printf("]\n");
    return 0;
}
