/*
 * fdi_model.c -- the robot model of docs/theory.md §1 and the tracking controller of fdi.trajectory, in C99.
 * Each expression keeps the operand order of the Python it mirrors (fdi/model.py, fdi/trajectory.py):
 * C and Python both evaluate a * b * c as (a * b) * c, so with contraction off the doubles are the same.
 */
#include <locale.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fdi_sys.h"

int fdi_finite(double v)
{
    double d = v - v;
    return d == d;
}

const char *fdi_num(double v, char *buf)
{
    int p;
    if (!fdi_finite(v)) {
        strcpy(buf, v != v ? "nan" : (v > 0 ? "inf" : "-inf"));
        return buf;
    }
    for (p = 1; p <= 17; ++p) {
        sprintf(buf, "%.*g", p, v);
        if (strtod(buf, NULL) == v) {
            break;
        }
    }
    {  /* a '.' whatever the host's locale */
        const char *point = localeconv()->decimal_point;
        char *q;
        if (point != NULL && point[0] != '\0' && point[0] != '.' && point[1] == '\0' &&
            (q = strchr(buf, point[0])) != NULL) {
            *q = '.';
        }
    }
    if (strpbrk(buf, ".e") == NULL) {  /* as Python's repr: 2.0, not 2 */
        strcat(buf, ".0");
    }
    return buf;
}

static const char *const param_name[FDI_NPARAMS] = {"Rw", "M", "R", "Io", "IQ", "beta", "K"};

int fdi_coefficients(const double p[FDI_NPARAMS], fdi_coef *k, char *msg, size_t n)
{
    char b[32];
    int i;
    double D, J;
    for (i = 0; i < FDI_NPARAMS; ++i) {  /* fdi.model.RobotParams.__post_init__, field by field */
        int nonneg = i == FDI_IO || i == FDI_BETA;
        if (!fdi_finite(p[i])) {
            snprintf(msg, n, "robot parameter %s must be a finite number; got %s", param_name[i], fdi_num(p[i], b));
            return 1;
        }
        if (nonneg ? p[i] < 0 : p[i] <= 0) {
            snprintf(msg, n, "robot parameter %s must be %s; got %s", param_name[i],
                     nonneg ? "non-negative" : "positive", fdi_num(p[i], b));
            return 1;
        }
    }
    D = 3.0 * p[FDI_IO] + 2.0 * p[FDI_M] * pow(p[FDI_RW], 2.0);
    J = p[FDI_IQ] * pow(p[FDI_RW], 2.0) + 3.0 * p[FDI_IO] * pow(p[FDI_R], 2.0);
    k->a1 = p[FDI_K] * p[FDI_RW] / D;
    k->a2 = -3.0 * p[FDI_BETA] / D;
    k->a4 = 3.0 * p[FDI_IO] / D;
    k->b1 = p[FDI_R] * p[FDI_K] * p[FDI_RW] / J;
    k->b2 = 3.0 * p[FDI_BETA] * pow(p[FDI_R], 2.0) / J;
    return 0;
}

void fdi_f(const fdi_coef *k, const double x[6], const double u[3], double xdot[6])
{
    const double sqrt3 = sqrt(3.0);
    double phi = x[2], vx = x[3], vy = x[4], vp = x[5];
    double U1 = u[0] + u[1] - 2.0 * u[2];
    double U2 = u[0] - u[1];
    double U3 = u[0] + u[1] + u[2];
    double c = cos(phi), s = sin(phi);
    xdot[0] = vx;
    xdot[1] = vy;
    xdot[2] = vp;
    xdot[3] = k->a2 * vx - k->a4 * vy * vp - k->a1 * c * U1 - sqrt3 * k->a1 * s * U2;
    xdot[4] = k->a4 * vx * vp + k->a2 * vy - k->a1 * s * U1 + sqrt3 * k->a1 * c * U2;
    xdot[5] = -k->b2 * vp + k->b1 * U3;
}

void fdi_rk4(const fdi_coef *k, const double x[6], const double u[3], double h, double out[6])
{
    double k1[6], k2[6], k3[6], k4[6], z[6];
    int i;
    fdi_f(k, x, u, k1);
    for (i = 0; i < 6; ++i) {
        z[i] = x[i] + 0.5 * h * k1[i];
    }
    fdi_f(k, z, u, k2);
    for (i = 0; i < 6; ++i) {
        z[i] = x[i] + 0.5 * h * k2[i];
    }
    fdi_f(k, z, u, k3);
    for (i = 0; i < 6; ++i) {
        z[i] = x[i] + h * k3[i];
    }
    fdi_f(k, z, u, k4);
    for (i = 0; i < 6; ++i) {
        out[i] = x[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
}

void fdi_inverse_torques(const fdi_coef *k, double phi, double vx, double vy, double vp, double ax, double ay,
                         double ap, double out[3])
{
    const double sqrt3 = sqrt(3.0);
    double rx = ax - (k->a2 * vx - k->a4 * vy * vp);
    double ry = ay - (k->a4 * vx * vp + k->a2 * vy);
    double rp = ap + k->b2 * vp;
    double c = cos(phi), s = sin(phi);
    double U1 = -(c * rx + s * ry) / k->a1;
    double U2 = (c * ry - s * rx) / (sqrt3 * k->a1);
    double U3 = rp / k->b1;
    double m = (2.0 * U3 + U1) / 6.0;
    out[0] = m + 0.5 * U2;
    out[1] = m - 0.5 * U2;
    out[2] = (U3 - U1) / 3.0;
}

double fdi_wrap(double a)
{
    double b = FDI_PI - a, mod = fmod(b, FDI_TWO_PI);
    if (mod != 0.0) {
        if (mod < 0.0) {  /* the divisor is positive: the result takes its sign */
            mod += FDI_TWO_PI;
        }
    } else {
        mod = 0.0;  /* copysign(0, 2 pi) */
    }
    return FDI_PI - mod;
}

static double absval(double v)
{
    return v < 0.0 ? -v : v;
}

void fdi_tracking_gains(const fdi_coef *k, double wn, double zeta, double kp[3], double kd[3])
{
    double c = 2.0 * zeta * wn;
    double p = zeta >= 1.0 ? wn * (zeta - sqrt(zeta * zeta - 1.0)) : zeta * wn;
    double fr[3];
    int j;
    fr[0] = -k->a2;
    fr[1] = -k->a2;
    fr[2] = k->b2;
    for (j = 0; j < 3; ++j) {
        double f = fr[j] > 0.0 ? fr[j] : 0.0;
        if (c >= f) {
            kp[j] = wn * wn;
            kd[j] = c - f;
        } else {
            kp[j] = p * (f - p);
            kd[j] = 0.0;
        }
    }
}

double fdi_track(const fdi_coef *k, const double y[6], const double pos[3], const double vel[3], const double acc[3],
                 const double kp[3], const double kd[3], double tau_max, double out[3])
{
    double adx = acc[0] + kd[0] * (vel[0] - y[3]) + kp[0] * (pos[0] - y[0]);
    double ady = acc[1] + kd[1] * (vel[1] - y[4]) + kp[1] * (pos[1] - y[1]);
    double adp = acc[2] + kd[2] * (vel[2] - y[5]) + kp[2] * fdi_wrap(pos[2] - y[2]);
    double peak, a;
    /* the drift at the reference velocity (feedforward), the torque map at the measured heading */
    fdi_inverse_torques(k, y[2], vel[0], vel[1], vel[2], adx, ady, adp, out);
    peak = absval(out[0]);
    a = absval(out[1]);
    peak = a > peak ? a : peak;
    a = absval(out[2]);
    peak = a > peak ? a : peak;
    if (peak > tau_max) {
        double g = tau_max / peak;
        out[0] *= g;
        out[1] *= g;
        out[2] *= g;
        return g;
    }
    return 1.0;
}
