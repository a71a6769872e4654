/* Timing harness for the generated diagnoser's bare step function.
   Reads a CSV of [y; u] rows (as tests/native/replay.c), loads it in memory,
   then steps through it REPEAT times (init between passes) and prints the best
   pass's nanoseconds per step and a checksum (so the work cannot be optimised away); then the same with the
   fault sizes (fdi_diag_size_record after every step): nanoseconds per step, the slowest single step (one
   with an estimate) and the number of estimates.
   Output: ROWS NS_PER_STEP CHECKSUM NS_PER_STEP_WITH_SIZES NS_SLOWEST_STEP ESTIMATES
   Usage: bench_step FILE.csv REPEAT */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "fdi_diag.h"

#define NZ (FDI_DIAG_NY + FDI_DIAG_NU)
#define MAXROWS 200000

static double z[MAXROWS][NZ];
static fdi_diag_sizer sizer;  /* large: static */

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

int main(int argc, char **argv)
{
    FILE *in;
    long n = 0, k;
    int rep, repeat, j;
    double best = 1e300, check = 0.0;
    fdi_diag_state s;
    double rnorm[FDI_DIAG_NG];
    int flag[FDI_DIAG_NG];
    if (argc != 3 || (in = fopen(argv[1], "r")) == NULL) {
        fprintf(stderr, "usage: bench_step FILE.csv REPEAT\n");
        return 1;
    }
    repeat = atoi(argv[2]);
    while (n < MAXROWS) {
        for (j = 0; j < NZ; ++j) {
            if (fscanf(in, j ? " ,%lf" : " %lf", &z[n][j]) != 1) {
                break;
            }
        }
        if (j != NZ) {
            break;
        }
        ++n;
    }
    fclose(in);
    for (rep = 0; rep < repeat; ++rep) {
        double t0, t;
        fdi_diag_init(&s, NULL);
        t0 = now();
        for (k = 0; k < n; ++k) {
            if (fdi_diag_step(&s, z[k], z[k] + FDI_DIAG_NY, rnorm, flag)) {
                return 2;
            }
        }
        t = now() - t0;
        check += rnorm[0] + flag[0];
        if (t < best) {
            best = t;
        }
    }
    {
        double best_sized = 1e300, slowest = 0.0;
        int estimates = 0;
        for (rep = 0; rep <= repeat; ++rep) {  /* the last pass times every step on its own */
            double t0, t;
            fdi_diag_init(&s, NULL);
            fdi_diag_size_init(&sizer);
            t0 = now();
            for (k = 0; k < n; ++k) {
                double t1 = rep == repeat ? now() : 0.0;
                int ch;
                if (fdi_diag_step(&s, z[k], z[k] + FDI_DIAG_NY, rnorm, flag)) {
                    return 2;
                }
                ch = fdi_diag_size_record(&sizer, &s, k ? z[k - 1] + FDI_DIAG_NY : NULL);
                if (rep == repeat) {
                    double dt = now() - t1;
                    slowest = dt > slowest ? dt : slowest;
                    for (j = 0; j < FDI_DIAG_NS; ++j) {
                        estimates += (ch >> j) & 1;
                    }
                }
            }
            t = now() - t0;
            check += sizer.est[0].estimate + sizer.est[1].estimate + sizer.est[2].estimate;
            if (rep < repeat && t < best_sized) {
                best_sized = t;
            }
        }
        printf("%ld %.6g %.17g %.6g %.6g %d\n", n, 1e9 * best / n, check, 1e9 * best_sized / n, 1e9 * slowest,
               estimates);
    }
    return 0;
}
