/* What an eventfd write costs the writing thread, with and without a thread to wake on the
 * same core: the measurement behind rt-core's TickSync (README, "Torque in to angle out").
 *
 *   gcc -O2 -pthread -o eventfd_wake docs/probes/eventfd_wake.c
 *   sudo ./eventfd_wake 0   # nobody waits on the eventfd
 *   sudo ./eventfd_wake 1   # a SCHED_FIFO 70 thread on CPU 0 blocks in poll() on it
 *
 * The writer is SCHED_FIFO 80 on CPU 0 and writes once per 1 ms period (absolute
 * clock_nanosleep), 5000 times; printed: the write's wall time, p50/p99/p99.9/max. */
#define _GNU_SOURCE
#include <poll.h>
#include <pthread.h>
#include <sched.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/eventfd.h>
#include <time.h>
#include <unistd.h>

static int efd;

static uint64_t now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (uint64_t)t.tv_sec * 1000000000ull + (uint64_t)t.tv_nsec;
}

static void make_rt(int prio) {
    cpu_set_t s;
    CPU_ZERO(&s);
    CPU_SET(0, &s);
    pthread_setaffinity_np(pthread_self(), sizeof s, &s);
    struct sched_param p = {.sched_priority = prio};
    pthread_setschedparam(pthread_self(), SCHED_FIFO, &p);
}

static void *waiter(void *unused) {
    (void)unused;
    make_rt(70);
    for (;;) {
        struct pollfd p = {efd, POLLIN, 0};
        poll(&p, 1, 100);
        uint64_t v;
        if (read(efd, &v, sizeof v) < 0) { /* EAGAIN: woken by the timeout */ }
    }
    return NULL;
}

static int by_value(const void *a, const void *b) {
    uint64_t x = *(const uint64_t *)a, y = *(const uint64_t *)b;
    return x < y ? -1 : x > y;
}

int main(int argc, char **argv) {
    int with_waiter = argc > 1 && atoi(argv[1]) != 0;
    efd = eventfd(0, EFD_NONBLOCK);
    pthread_t t;
    if (with_waiter) pthread_create(&t, NULL, waiter, NULL);
    make_rt(80);
    enum { N = 5000 };
    static uint64_t d[N];
    struct timespec next;
    clock_gettime(CLOCK_MONOTONIC, &next);
    for (int i = 0; i < N; i++) {
        next.tv_nsec += 1000000;
        if (next.tv_nsec >= 1000000000) {
            next.tv_nsec -= 1000000000;
            next.tv_sec++;
        }
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL);
        uint64_t one = 1, a = now_ns();
        if (write(efd, &one, sizeof one) < 0) { /* cannot saturate here */ }
        d[i] = now_ns() - a;
    }
    qsort(d, N, sizeof d[0], by_value);
    printf("waiter %d: write p50 %.2f p99 %.2f p99.9 %.2f max %.2f us\n", with_waiter,
           d[N / 2] / 1e3, d[N * 99 / 100] / 1e3, d[N * 999 / 1000] / 1e3, d[N - 1] / 1e3);
    return 0;
}
