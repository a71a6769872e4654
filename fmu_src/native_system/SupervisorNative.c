/*
 * SupervisorNative.c -- the Supervisor FMU in C: the robot's controller, commanding the torques and stopping
 * the robot after isolation (the semantics of fmu_src/Supervisor/Supervisor.py).
 *
 * Without a trajectory (`trajectory` empty): the operating-point torques tau_ref, or zero once stop is true and
 * t >= t_flag + stop_delay (within 1e-9 communication steps), t_flag being the first time fault_detected was
 * true.  With a trajectory (the JSON of a line, circle, figure8 or spin: fdi_traj.c; waypoints and recorded
 * paths are refused at initialisation): the tracking controller of fdi.trajectory.TrackingController
 * (fdi_track) from the measured X..Vphi and the reference at t - startTime; from the stop on, "hold" drives to
 * rest at the pose measured at the stop, "zero-torque" commands zero.  Before the first step the outputs are
 * tau_ref, or the reference's feedforward torques at the start (scaled to tau_max).  A trajectory whose
 * feedforward torques exceed 80 % of tau_max over the experiment is refused; without a stop time that is
 * checked over one lap (or 1 s) and only logged as a warning.  With the sample-time parameter h, a step of n h
 * takes the samples t, t + h, ..., t + (n - 1) h with the inputs held and outputs the command of the last.
 *
 * After the flag (fdi.accommodation, docs/theory.md §4.5; fdi_accom.c): the stop instant is the switch.  There the
 * Supervisor reads fault1..3 (the flagged wheels), sized1..3 and rho1..3 (a flagged wheel not sized counts as NaN)
 * and decides with on_fault as decide_action: "stop" (the default) stops as above, "compensate" divides each
 * flagged wheel's tracking command by 1 - rho from then on (the vector scaled into tau_max), "limp" releases the
 * flagged wheel and tracks X, Y with the two others; a controlled stop instead, with the reason, when a flagged
 * wheel is not sized or lost at least 90 % (compensate), two wheels are flagged (limp), or a wheel is flagged after
 * the switch.  Outputs action (-1 before the switch) and reason.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "fdi_fmu.h"
#include "fdi_sys.h"

enum { CTL_TRACK, CTL_HOLD, CTL_ZERO };

typedef struct {
    fdi_traj traj;
    int tracking;        /* a trajectory: the tracking controller runs */
    int stop_hold;       /* the stop mode: 1 hold, 0 zero-torque */
    int ctl_mode;        /* CTL_TRACK until the stop */
    fdi_coef coef;
    double kp[3], kd[3], tau_max;
    double hold_pos[3];
    int have_flag;
    double t_flag;
    int on_fault;        /* fdi.accommodation.ON_FAULT's index */
    int flagged[3];      /* the wheels flagged at the switch */
    double sizes[3];     /* their sizes (NaN: not sized) */
    int dead;            /* limp: the released wheel */
} state;

size_t fdi_comp_state_size(void) { return sizeof(state); }

void fdi_comp_reset(fdi_instance *inst)
{
    state *st = (state *)inst->state;
    memset(st, 0, sizeof *st);
}

void fdi_comp_changed(fdi_instance *inst, int type, int index)
{
    (void)inst;
    (void)type;
    (void)index;
}

static int trimmed_is(const char *s, const char *word, int *empty)
{
    size_t a = 0, b = strlen(s);
    while (a < b && (s[a] == ' ' || s[a] == '\t' || s[a] == '\n' || s[a] == '\r')) {
        a++;
    }
    while (b > a && (s[b - 1] == ' ' || s[b - 1] == '\t' || s[b - 1] == '\n' || s[b - 1] == '\r')) {
        b--;
    }
    *empty = a == b;
    return b - a == strlen(word) && strncmp(s + a, word, b - a) == 0;
}

#define FAIL(...) do { fdi_log(inst, FDI_ERROR, "exit_initialization_mode failed: " __VA_ARGS__); \
                       return FDI_ERROR; } while (0)

int fdi_comp_init(fdi_instance *inst)
{
    state *st = (state *)inst->state;
    double *R = inst->real;
    char msg[768], b[32];
    const char *mode = fdi_string(inst, FDI_S_stop_mode);
    int empty, hold, zero, i;
    double tau_max, wn, zeta, horizon, u0[3], peak, g;
    int known;
    if (fdi_finite_inputs(inst, FDI_R_tau1_ref, 3, 0.0, "parameter") != FDI_OK) {
        return FDI_ERROR;
    }
    if (!fdi_finite(R[FDI_R_stop_delay]) || R[FDI_R_stop_delay] < 0.0) {
        FAIL("stop_delay must be %s; got %s", fdi_finite(R[FDI_R_stop_delay]) ? "at least 0.0" : "a finite number",
             fdi_num(R[FDI_R_stop_delay], b));
    }
    if (fdi_traj_parse(fdi_string(inst, FDI_S_trajectory), &st->traj, msg, sizeof msg)) {
        FAIL("%s", msg);
    }
    st->tracking = st->traj.kind != 0;
    hold = trimmed_is(mode, "hold", &empty);
    zero = trimmed_is(mode, "zero-torque", &empty);
    if (empty) {
        hold = st->tracking;
        zero = !hold;
    }
    if (!hold && !zero) {
        FAIL("stop_mode = '%s'; expected one of hold, zero-torque (or empty for the default)", mode);
    }
    if (hold && !st->tracking) {
        FAIL("stop_mode = 'hold' needs the tracking controller, i.e. a trajectory; without one the stop is "
             "'zero-torque'");
    }
    st->stop_hold = hold;
    {
        const char *on_fault = fdi_string(inst, FDI_S_on_fault);
        static const char *const words[3] = {"stop", "compensate", "limp"};  /* fdi.accommodation.ON_FAULT */
        for (st->on_fault = 0; st->on_fault < 3 && !trimmed_is(on_fault, words[st->on_fault], &empty);
             ++st->on_fault) {
        }
        if (st->on_fault == 3) {
            FAIL("on_fault = '%s'; expected one of stop, compensate, limp", on_fault);
        }
        if (st->on_fault != FDI_STOP && !st->tracking) {
            FAIL("on_fault = '%s' carries the robot on along its path after the flag: it needs a trajectory",
                 words[st->on_fault]);
        }
    }
    inst->integer[FDI_I_action] = -1;
    inst->integer[FDI_I_reason] = 0;
    st->dead = -1;
    for (i = 0; i < 3; ++i) {
        st->flagged[i] = 0;
        st->sizes[i] = NAN;
    }
    st->ctl_mode = CTL_TRACK;
    st->have_flag = 0;
    inst->boolean[FDI_B_stopped] = 0;
    if (!st->tracking) {
        for (i = 0; i < 3; ++i) {
            R[FDI_R_tau1 + i] = R[FDI_R_tau1_ref + i];
        }
        return FDI_OK;
    }
    tau_max = R[FDI_R_tau_max];
    wn = R[FDI_R_wn];
    zeta = R[FDI_R_zeta];
    if (fdi_coefficients(&R[FDI_R_Rw], &st->coef, msg, sizeof msg)) {
        FAIL("%s", msg);
    }
    if (!fdi_finite(wn) || wn <= 0.0) {
        FAIL("tracking wn must be %s; got %s", fdi_finite(wn) ? "greater than 0.0" : "a finite number", fdi_num(wn, b));
    }
    if (!fdi_finite(zeta) || zeta <= 0.0) {
        FAIL("tracking zeta must be %s; got %s", fdi_finite(zeta) ? "greater than 0.0" : "a finite number",
             fdi_num(zeta, b));
    }
    if (!fdi_finite(tau_max) || tau_max <= 0.0) {
        FAIL("tracking tau_max must be %s; got %s", fdi_finite(tau_max) ? "greater than 0.0" : "a finite number",
             fdi_num(tau_max, b));
    }
    st->tau_max = tau_max;
    fdi_tracking_gains(&st->coef, wn, zeta, st->kp, st->kd);
    /* the horizon of the torque check: the experiment when the master gives a stop time, else one lap or 1 s */
    known = inst->has_stop_time && inst->stop_time > inst->start_time;
    horizon = known ? inst->stop_time - inst->start_time : fdi_traj_period(&st->traj);
    if (!known && !(fdi_finite(horizon) && horizon > 0.0)) {
        horizon = 1.0;
    }
    if (fdi_traj_feasible(&st->traj, &st->coef, horizon, tau_max, msg, sizeof msg)) {
        if (known) {
            FAIL("%s", msg);
        }
        fdi_log(inst, FDI_WARNING, "%s; the master gave no stop time, so this was checked over %.3g s (one lap, or "
                "the whole path): where the torques exceed tau_max the controller scales them down and the robot "
                "falls behind its reference", msg, horizon);
    }
    {  /* the feedforward torques at t = 0 (fdi.trajectory.required_torques), scaled to tau_max */
        double pos[3], vel[3], acc[3];
        fdi_traj_sample(&st->traj, 0.0, pos, vel, acc);
        fdi_inverse_torques(&st->coef, pos[2], vel[0], vel[1], vel[2], acc[0], acc[1], acc[2], u0);
    }
    peak = fabs(u0[0]);
    for (i = 1; i < 3; ++i) {
        peak = fabs(u0[i]) > peak ? fabs(u0[i]) : peak;
    }
    g = tau_max / (peak > 1e-300 ? peak : 1e-300);
    g = g < 1.0 ? g : 1.0;
    for (i = 0; i < 3; ++i) {
        R[FDI_R_tau1 + i] = u0[i] * g;
    }
    return FDI_OK;
}

/* the switch (the stop instant): which wheels are flagged, how large their faults are, what decide_action makes
   of them */
static void switch_action(fdi_instance *inst)
{
    state *st = (state *)inst->state;
    int i, wheel;
    for (i = 0; i < 3; ++i) {
        st->flagged[i] = inst->boolean[FDI_B_fault1 + i] != 0;
        st->sizes[i] = st->flagged[i] && inst->boolean[FDI_B_sized1 + i] ? inst->real[FDI_R_rho1 + i] : NAN;
        if (st->flagged[i]) {
            st->dead = i;
        }
    }
    inst->integer[FDI_I_action] = fdi_decide_action(st->on_fault, st->flagged, st->sizes, FDI_COMPENSABLE,
                                                    &inst->integer[FDI_I_reason], &wheel);
}

/* one sample at t (Supervisor._sample): the stop bookkeeping, the switch and the command */
static void sample(fdi_instance *inst, double t, double h, double delay)
{
    state *st = (state *)inst->state;
    double *R = inst->real;
    const double *y = &R[FDI_R_X];
    int *action = &inst->integer[FDI_I_action];
    double out[3];
    int i, due, stopped = inst->boolean[FDI_B_stopped] != 0;
    if (inst->boolean[FDI_B_fault_detected] && !st->have_flag) {
        st->have_flag = 1;
        st->t_flag = t;
    }
    due = inst->boolean[FDI_B_stop] && st->have_flag && t - st->t_flag >= delay - FDI_STEP_SLACK * h;
    if (due && *action < 0) {
        switch_action(inst);
    }
    for (i = 0; i < 3 && *action > FDI_STOP; ++i) {  /* carrying on: a wheel flagged since stops the robot */
        if (inst->boolean[FDI_B_fault1 + i] && !st->flagged[i]) {
            *action = FDI_STOP;
            inst->integer[FDI_I_reason] = 3;
        }
    }
    if (!stopped && due && *action == FDI_STOP) {
        stopped = 1;
        if (st->tracking) {  /* TrackingController.stop(y, mode) */
            st->ctl_mode = st->stop_hold ? CTL_HOLD : CTL_ZERO;
            for (i = 0; i < 3; ++i) {
                st->hold_pos[i] = y[i];
            }
        }
    }
    inst->boolean[FDI_B_stopped] = stopped ? 1 : 0;
    if (!st->tracking) {
        for (i = 0; i < 3; ++i) {
            R[FDI_R_tau1 + i] = stopped ? 0.0 : R[FDI_R_tau1_ref + i];
        }
        return;
    }
    if (st->ctl_mode == CTL_ZERO) {
        out[0] = out[1] = out[2] = 0.0;
    } else if (st->ctl_mode == CTL_HOLD) {
        static const double rest[3] = {0.0, 0.0, 0.0};
        fdi_track(&st->coef, y, st->hold_pos, rest, rest, st->kp, st->kd, st->tau_max, out);
    } else {
        double pos[3], vel[3], acc[3];
        fdi_traj_sample(&st->traj, t - inst->start_time, pos, vel, acc);
        fdi_track(&st->coef, y, pos, vel, acc, st->kp, st->kd, st->tau_max, out);
        if (*action == FDI_COMPENSATE) {
            fdi_compensate_command(st->flagged, st->sizes, st->tau_max, out);
        } else if (*action == FDI_LIMP) {
            fdi_limp_command(&st->coef, y, pos[0], pos[1], vel[0], vel[1], acc[0], acc[1], st->kp, st->kd,
                             st->tau_max, st->dead, out);
        }
    }
    for (i = 0; i < 3; ++i) {
        R[FDI_R_tau1 + i] = out[i];
    }
}

int fdi_comp_step(fdi_instance *inst, double t, double dt)
{
    state *st = (state *)inst->state;
    double *R = inst->real;
    double delay = R[FDI_R_stop_delay], h;
    char b[32];
    int j, n, rc = fdi_samples(inst, t, dt, &n, &h);
    if (rc != FDI_OK) {
        return rc;
    }
    if (fdi_finite_inputs(inst, FDI_R_tau1_ref, 3, t, "parameter") != FDI_OK) {
        return FDI_DISCARD;
    }
    if (!fdi_finite(delay) || delay < 0.0) {
        fdi_log(inst, FDI_DISCARD, "stop_delay must be %s; got %s", fdi_finite(delay) ? "at least 0.0" :
                "a finite number", fdi_num(delay, b));
        return FDI_DISCARD;
    }
    if (st->tracking && fdi_finite_inputs(inst, FDI_R_X, 6, t, "input") != FDI_OK) {
        return FDI_DISCARD;
    }
    for (j = 0; j < n; ++j) {  /* the samples t, t + h, ..., inputs held */
        sample(inst, fdi_sample_at(t, h, j), h, delay);
    }
    return FDI_OK;
}
