// Cache-line round trip between two threads pinned to CPUs A and B (default 0 and 1), ns.
// Two vCPUs on cores that share an L3 give about 100-130 ns, on cores that share none about
// 400-500 ns; a 2-thread grainbreak step depends on which (docs/performance.md, section 1-2).
//   cc -O2 -pthread scripts/pingpong.c -o /tmp/pingpong && /tmp/pingpong [A B]
#define _GNU_SOURCE
#include <pthread.h>
#include <sched.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

enum { ROUNDS = 200000 };
static _Alignas(64) atomic_int ball;

static void pin(int cpu) {
    cpu_set_t s;
    CPU_ZERO(&s);
    CPU_SET(cpu, &s);
    if (pthread_setaffinity_np(pthread_self(), sizeof s, &s) != 0) {
        fprintf(stderr, "cannot pin to CPU %d\n", cpu);
        exit(1);
    }
}

static void *pong(void *cpu) {
    pin(*(int *)cpu);
    for (int k = 0; k < ROUNDS; k++) {
        while (atomic_load_explicit(&ball, memory_order_acquire) != 2 * k + 1) {}
        atomic_store_explicit(&ball, 2 * k + 2, memory_order_release);
    }
    return NULL;
}

int main(int argc, char **argv) {
    int a = argc > 2 ? atoi(argv[1]) : 0, b = argc > 2 ? atoi(argv[2]) : 1;
    pthread_t t;
    pthread_create(&t, NULL, pong, &b);
    pin(a);
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (int k = 0; k < ROUNDS; k++) {
        atomic_store_explicit(&ball, 2 * k + 1, memory_order_release);
        while (atomic_load_explicit(&ball, memory_order_acquire) != 2 * k + 2) {}
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    pthread_join(t, NULL);
    double ns = (t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec);
    printf("round trip CPU %d <-> %d: %.0f ns\n", a, b, ns / ROUNDS);
    return 0;
}
