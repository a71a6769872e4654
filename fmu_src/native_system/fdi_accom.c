/*
 * fdi_accom.c -- after the flag (fdi.accommodation, docs/theory.md §4.5) in C: what the Supervisor decides at the
 * switch (decide_action) and the commands it gives afterwards (compensate_command, limp_command), operation by
 * operation as the Python kernels, so that compiled without contraction (-ffp-contract=off) they give the same
 * doubles.
 */
#include <math.h>

#include "fdi_sys.h"

static double absval(double v)
{
    return v < 0.0 ? -v : v;
}

static double larger(double a, double b)
{
    return b > a ? b : a;  /* Python's max(a, b): the first unless the second is larger */
}

int fdi_decide_action(int on_fault, const int flagged[3], const double rho[3], double limit, int *reason, int *wheel)
{
    int i, n = 0;
    for (i = 0; i < 3; ++i) {
        n += flagged[i] != 0;
    }
    *reason = 0;
    *wheel = -1;
    if (on_fault == FDI_COMPENSATE) {
        for (i = 0; i < 3; ++i) {
            if (flagged[i]) {
                if (!(rho[i] == rho[i])) {
                    *reason = 4;
                    *wheel = i;
                    return FDI_STOP;
                }
                if (rho[i] >= limit) {
                    *reason = 1;
                    *wheel = i;
                    return FDI_STOP;
                }
            }
        }
        return FDI_COMPENSATE;
    }
    if (on_fault == FDI_LIMP) {
        if (n > 1) {
            *reason = 2;
            return FDI_STOP;
        }
        return FDI_LIMP;
    }
    return FDI_STOP;
}

void fdi_compensate_command(const int flagged[3], const double rho[3], double tau_max, double u[3])
{
    double peak;
    int i;
    for (i = 0; i < 3; ++i) {
        if (flagged[i]) {
            u[i] = u[i] / (1.0 - larger(rho[i], 0.0));
        }
    }
    peak = larger(larger(absval(u[0]), absval(u[1])), absval(u[2]));
    if (peak > tau_max) {
        double g = tau_max / peak;
        for (i = 0; i < 3; ++i) {
            u[i] *= g;
        }
    }
}

void fdi_limp_command(const fdi_coef *k, const double y[6], double px, double py, double vx, double vy, double ax,
                      double ay, const double kp[3], const double kd[3], double tau_max, int dead, double out[3])
{
    static const double d1[3] = {1.0, 1.0, -2.0}, d2[3] = {1.0, -1.0, 0.0};
    const double sqrt3 = sqrt(3.0);
    double a1 = k->a1, a2 = k->a2, a4 = k->a4, vp = y[5];
    double rx = ax + kd[0] * (vx - y[3]) + kp[0] * (px - y[0]) - (a2 * vx - a4 * vy * vp);
    double ry = ay + kd[1] * (vy - y[4]) + kp[1] * (py - y[1]) - (a4 * vx * vp + a2 * vy);
    double c = cos(y[2]), s = sin(y[2]), jx[3], jy[3], det, peak;
    int j, ia = dead == 0 ? 1 : 0, ib = dead == 2 ? 1 : 2;
    for (j = 0; j < 3; ++j) {
        jx[j] = -a1 * c * d1[j] - sqrt3 * a1 * s * d2[j];
        jy[j] = -a1 * s * d1[j] + sqrt3 * a1 * c * d2[j];
    }
    det = jx[ia] * jy[ib] - jx[ib] * jy[ia];
    out[dead < 0 ? dead + 3 : dead] = 0.0;  /* Python's out[-1] without a dead wheel */
    out[ia] = (rx * jy[ib] - ry * jx[ib]) / det;
    out[ib] = (jx[ia] * ry - jy[ia] * rx) / det;
    peak = larger(absval(out[ia]), absval(out[ib]));
    if (peak > tau_max) {
        double g = tau_max / peak;
        out[ia] *= g;
        out[ib] *= g;
    }
}
