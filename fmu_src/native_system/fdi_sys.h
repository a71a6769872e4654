/*
 * fdi_sys.h -- the robot's physics, tracking controller, reference trajectories and noise stream in
 * plain C99, shared by the native components of fdi's Python-free system (RobotPlantNative,
 * FaultInjectionNative, SensorNoiseNative, SupervisorNative; see docs/native_system.md).
 *
 * Every function mirrors the Python code it replaces operation by operation, in the same order, so
 * that compiled without floating-point contraction (-ffp-contract=off) it gives the same doubles:
 *
 *   fdi_coefficients      fdi.model.RobotParams (checks) and RobotParams.coefficients()
 *   fdi_rk4               fdi.model.Robot.rk4_step (f: Robot.f)
 *   fdi_inverse_torques   fdi.trajectory.inverse_torques / _inverse_np
 *   fdi_track             fdi.trajectory._track (track_command, hold_command)
 *   fdi_traj_*            fdi.trajectory.Line, Circle, FigureEight, Spin (make_trajectory's checks)
 *   fdi_decide_action,    fdi.accommodation.decide_action, compensate_command, limp_command (after the
 *   fdi_*_command         flag: on_fault)
 *   fdi_normal_*          numpy.random.default_rng(seed).normal: SeedSequence, PCG64 (XSL-RR) and
 *                         numpy's 256-layer ziggurat, bit for bit
 *
 * No heap, no global mutable state, libc and libm only.
 */
#ifndef FDI_SYS_H
#define FDI_SYS_H

#include <stddef.h>
#include <stdint.h>

#define FDI_PI 3.141592653589793
#define FDI_TWO_PI (2.0 * FDI_PI)
/* fdi.evaluation.STEP_SLACK: time comparisons are made with this much slack, in steps */
#define FDI_STEP_SLACK 1e-9

/* ------------------------------------------------------------------ numbers and messages */

/* 1 if v is neither NaN nor +-Inf (no libm: v - v is NaN exactly then) */
int fdi_finite(double v);
/* the shortest %.Ng (N <= 17) that reads back as v, as Python's repr prints floats; buf of >= 32 chars */
const char *fdi_num(double v, char *buf);

/* ------------------------------------------------------------------ the model (docs/theory.md §1) */

enum { FDI_RW, FDI_M, FDI_R, FDI_IO, FDI_IQ, FDI_BETA, FDI_K, FDI_NPARAMS };

typedef struct {
    double a1, a2, a4, b1, b2;
} fdi_coef;

/* fdi.model.RobotParams(...).coefficients(): 0, or 1 with the reason in msg (what RobotParams refuses) */
int fdi_coefficients(const double p[FDI_NPARAMS], fdi_coef *k, char *msg, size_t n);
void fdi_f(const fdi_coef *k, const double x[6], const double u[3], double xdot[6]);
/* one classical RK4 step of length h, u held; out may alias x */
void fdi_rk4(const fdi_coef *k, const double x[6], const double u[3], double h, double out[6]);

/* ------------------------------------------------------------------ the tracking controller */

void fdi_inverse_torques(const fdi_coef *k, double phi, double vx, double vy, double vp, double ax, double ay,
                         double ap, double out[3]);
/* fdi.trajectory.tracking_gains: kp, kd per axis (X, Y, phi) from the requested wn, zeta and the friction */
void fdi_tracking_gains(const fdi_coef *k, double wn, double zeta, double kp[3], double kd[3]);
/* a_d = acc + kd (vel - v) + kp (pos - pose), u = Bv(phi)^-1 (a_d - f0(vel)) with the drift at the reference
   velocity, scaled to tau_max; returns the scale */
double fdi_track(const fdi_coef *k, const double y[6], const double pos[3], const double vel[3], const double acc[3],
                 const double kp[3], const double kd[3], double tau_max, double out[3]);
/* pi - mod(pi - a, 2 pi) with Python's (and numpy's) floor modulo: a wrapped to (-pi, pi] */
double fdi_wrap(double a);

/* ------------------------------------------------------------------ reference trajectories */

enum { FDI_TRAJ_LINE = 1, FDI_TRAJ_CIRCLE, FDI_TRAJ_FIGURE8, FDI_TRAJ_SPIN };

typedef struct {
    int kind;
    int tangent;        /* heading "tangent" (line, circle, figure8) */
    int clockwise;      /* circle */
    double speed;       /* line, circle, figure8 (peak path speed) */
    double radius;      /* circle */
    double size;        /* figure8 */
    double rate;        /* spin */
    double heading;     /* fixed heading [rad] when not tangent */
    double spin;        /* added heading rate */
    double direction;   /* line, circle */
    double axis;        /* figure8 */
    double origin[2];
} fdi_traj;

/* parse the JSON of a trajectory's as_dict() (the Supervisor's `trajectory` parameter) with
 * fdi.trajectory.make_trajectory's checks.  Returns 0 (empty text: kind 0, constant torques), or 1 with one
 * line in msg.  waypoints and recorded are refused (they need tables; see docs/native_system.md). */
int fdi_traj_parse(const char *json, fdi_traj *tr, char *msg, size_t n);
/* pose, velocity and acceleration at t [s] (traj.sample([t])) */
void fdi_traj_sample(const fdi_traj *tr, double t, double pos[3], double vel[3], double acc[3]);
/* one lap [s] (circle, figure8; 0 when there is none) */
double fdi_traj_period(const fdi_traj *tr);
/* "circle (radius 0.2 m, speed 0.05 m/s)": fdi.trajectory's describe() */
void fdi_traj_describe(const fdi_traj *tr, char *buf, size_t n);
/* fdi.trajectory.check_feasible(traj, duration, tau_max, params) (margin 0.8, sampled every 0.01 s):
 * 0, or 1 with the message of its ScenarioError */
int fdi_traj_feasible(const fdi_traj *tr, const fdi_coef *k, double duration, double tau_max, char *msg, size_t n);

/* ------------------------------------------------------------------ after the flag (fdi_accom.c) */

/* fdi.accommodation's action codes (the index of ON_FAULT is the on_fault code) */
enum { FDI_STOP = 0, FDI_COMPENSATE = 1, FDI_LIMP = 2 };
/* fdi.accommodation.COMPENSABLE: a wheel sized at or above this lost fraction is not compensated */
#define FDI_COMPENSABLE 0.9

/* decide_action(on_fault, flagged, rho, limit): the action; the reason code (fdi.accommodation.REASONS) and the
   wheel it names (0-based, -1: none) */
int fdi_decide_action(int on_fault, const int flagged[3], const double rho[3], double limit, int *reason, int *wheel);
/* compensate_command: each flagged wheel's command divided by 1 - max(rho, 0), the vector scaled into tau_max */
void fdi_compensate_command(const int flagged[3], const double rho[3], double tau_max, double u[3]);
/* limp_command: wheel `dead` released, the two others track (X, Y) at the measured heading; written into out */
void fdi_limp_command(const fdi_coef *k, const double y[6], double px, double py, double vx, double vy, double ax,
                      double ay, const double kp[3], const double kd[3], double tau_max, int dead, double out[3]);

/* ------------------------------------------------------------------ the noise stream */

typedef struct {
    uint64_t state_hi, state_lo, inc_hi, inc_lo;
} fdi_pcg64;

/* numpy.random.PCG64(SeedSequence(seed)) for a seed 0 <= seed < 2^32 */
void fdi_pcg64_seed(fdi_pcg64 *g, uint32_t seed);
uint64_t fdi_pcg64_next(fdi_pcg64 *g);
/* numpy's random_standard_normal (ziggurat; tables of the numpy this was generated with) */
double fdi_standard_normal(fdi_pcg64 *g);

#endif
