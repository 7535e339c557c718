/* Times hemsmc_update of a generated core: N committed updates on a 10 Hz sine, measured = reference.
 * Prints nanoseconds per update. Built by bench/bench_native.py. */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "hemsmc_core.h"

static hemsmc_workspace ws;

int main(int argc, char **argv)
{
    const long n = argc > 1 ? atol(argv[1]) : 2000;
    struct timespec a, b;
    long k;
    unsigned sink = 0;
    hemsmc_init(&ws);
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (k = 0; k < n; ++k) {
        const double t = 1e-3 * (double)(k % 500), w = 2 * 3.14159265358979 * 10;
        hemsmc_input in;
        hemsmc_output out;
        in.eps_ref = (hemsmc_real)(3e-4 + 1e-4 * sin(w * t));
        in.eps_ref_dot = (hemsmc_real)(1e-4 * w * cos(w * t));
        in.eps = in.eps_ref;
        hemsmc_update(&ws, &in, 1, &out);
        sink += out.code;
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    printf("%.1f %u\n", ((double)(b.tv_sec - a.tv_sec) * 1e9 + (double)(b.tv_nsec - a.tv_nsec)) / (double)n, sink);
    return 0;
}
