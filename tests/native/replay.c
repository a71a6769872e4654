/* Replays a CSV of [y; u] rows (one sample a line, no header) through the
   generated diagnoser library and prints, per sample, the residual norms and
   the flags: "r1 ... rNG f1 ... fNG" with 17 significant digits.
   Exit status: 0, 1 on a bad input line, 2 on a non-finite input. */
#include <stdio.h>
#include <stdlib.h>

#include "fdi_diag.h"

int main(int argc, char **argv)
{
    FILE *in;
    fdi_diag_state s;
    double z[FDI_DIAG_NY + FDI_DIAG_NU];
    double rnorm[FDI_DIAG_NG];
    int flag[FDI_DIAG_NG];
    long line = 0;
    if (argc != 2 || (in = fopen(argv[1], "r")) == NULL) {
        fprintf(stderr, "usage: replay FILE.csv\n");
        return 1;
    }
    fdi_diag_init(&s, NULL);
    for (;;) {
        int j, rc;
        for (j = 0; j < FDI_DIAG_NY + FDI_DIAG_NU; ++j) {
            if (fscanf(in, j ? " ,%lf" : " %lf", &z[j]) != 1) {
                break;
            }
        }
        if (j == 0 && feof(in)) {
            break;
        }
        ++line;
        if (j != FDI_DIAG_NY + FDI_DIAG_NU) {
            fprintf(stderr, "line %ld: expected %d numbers\n", line, FDI_DIAG_NY + FDI_DIAG_NU);
            return 1;
        }
        rc = fdi_diag_step(&s, z, z + FDI_DIAG_NY, rnorm, flag);
        if (rc) {
            fprintf(stderr, "line %ld: input %s is not finite\n", line, fdi_diag_input_name[rc - 1]);
            return 2;
        }
        for (j = 0; j < FDI_DIAG_NG; ++j) {
            printf("%.17g ", rnorm[j]);
        }
        for (j = 0; j < FDI_DIAG_NG; ++j) {
            printf(j + 1 < FDI_DIAG_NG ? "%d " : "%d\n", flag[j]);
        }
    }
    fclose(in);
    return 0;
}
