/* A Gauss-Seidel co-simulation master in C, without Python: it runs the native system (tests/test_native_system.py
   writes its configuration from the .ssp and the model descriptions) and prints the recorded outputs, one line per
   communication point (row 0 after initialisation).  Usage: host CONFIG.  Lines of CONFIG:

     fmu NAME LIBRARY.so GUID RESOURCE-URI        a component, in the step order (its index is its order)
     real|int|bool I VR VALUE                     a parameter of component I
     str I VR TEXT...                             a String parameter (the rest of the line)
     conn r|b I VR J VR2                          output VR of component I feeds input VR2 of component J
     rec r|b I VR                                 a recorded output
     run H N                                      N steps of H from t = 0

   With FDI_HOST_LOCALE set, the master switches to that locale (e.g. de_DE.UTF-8: a decimal comma) after reading
   the configuration, as a host application may.  Initialisation as fdi.fmi.master: every component enters initialisation mode, then, starting with the last
   component (the one closing the loop) and in order after it, each gets its inputs, exits initialisation mode. */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <locale.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define MAXC 8
#define MAXL 256

typedef struct {
    void *lib;
    fmi2Component c;
    fmi2InstantiateTYPE *instantiate;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter;
    fmi2ExitInitializationModeTYPE *exit_;
    fmi2SetRealTYPE *set_real;
    fmi2GetRealTYPE *get_real;
    fmi2SetIntegerTYPE *set_int;
    fmi2SetBooleanTYPE *set_bool;
    fmi2GetBooleanTYPE *get_bool;
    fmi2SetStringTYPE *set_string;
    fmi2DoStepTYPE *do_step;
    fmi2TerminateTYPE *terminate;
    fmi2FreeInstanceTYPE *free_instance;
    char name[64];
} unit;

typedef struct {
    char type;
    int from, to;
    fmi2ValueReference vr, vr2;
} link;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    va_list ap;
    (void)env;
    (void)category;
    va_start(ap, message);
    fprintf(stderr, "[%s %d] ", name, (int)status);
    vfprintf(stderr, message, ap);
    fputc('\n', stderr);
    va_end(ap);
}

static int load(unit *u, const char *path)
{
    void *p;
    u->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (u->lib == NULL) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 1;
    }
#define SYM(field, fname) p = dlsym(u->lib, fname); if (p == NULL) { fprintf(stderr, "missing %s\n", fname); \
    return 1; } memcpy(&u->field, &p, sizeof u->field);
    SYM(instantiate, "fmi2Instantiate")
    SYM(setup, "fmi2SetupExperiment")
    SYM(enter, "fmi2EnterInitializationMode")
    SYM(exit_, "fmi2ExitInitializationMode")
    SYM(set_real, "fmi2SetReal")
    SYM(get_real, "fmi2GetReal")
    SYM(set_int, "fmi2SetInteger")
    SYM(set_bool, "fmi2SetBoolean")
    SYM(get_bool, "fmi2GetBoolean")
    SYM(set_string, "fmi2SetString")
    SYM(do_step, "fmi2DoStep")
    SYM(terminate, "fmi2Terminate")
    SYM(free_instance, "fmi2FreeInstance")
#undef SYM
    return 0;
}

static int pass(unit *u, const link *l)
{
    if (l->type == 'r') {
        fmi2Real v;
        return u[l->from].get_real(u[l->from].c, &l->vr, 1, &v) > fmi2Warning ||
               u[l->to].set_real(u[l->to].c, &l->vr2, 1, &v) > fmi2Warning;
    } else {
        fmi2Boolean v;
        return u[l->from].get_bool(u[l->from].c, &l->vr, 1, &v) > fmi2Warning ||
               u[l->to].set_bool(u[l->to].c, &l->vr2, 1, &v) > fmi2Warning;
    }
}

static int inputs(unit *u, const link *links, int nl, int to)
{
    int i;
    for (i = 0; i < nl; ++i) {
        if (links[i].to == to && pass(u, &links[i])) {
            fprintf(stderr, "passing a value into %s failed\n", u[to].name);
            return 1;
        }
    }
    return 0;
}

static void record(unit *u, const link *rec, int nr)
{
    int i;
    for (i = 0; i < nr; ++i) {
        if (rec[i].type == 'r') {
            fmi2Real v = 0.0;
            u[rec[i].from].get_real(u[rec[i].from].c, &rec[i].vr, 1, &v);
            printf(i ? " %.17g" : "%.17g", v);
        } else {
            fmi2Boolean v = 0;
            u[rec[i].from].get_bool(u[rec[i].from].c, &rec[i].vr, 1, &v);
            printf(i ? " %d" : "%d", v ? 1 : 0);
        }
    }
    putchar('\n');
}

int main(int argc, char **argv)
{
    static unit u[MAXC];
    static link links[MAXL], rec[MAXL];
    static char line[1 << 16];
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    int nu = 0, nl = 0, nr = 0, i, k, n = 0;
    double h = 0.0;
    FILE *f;
    if (argc != 2 || (f = fopen(argv[1], "r")) == NULL) {
        fprintf(stderr, "usage: host CONFIG\n");
        return 1;
    }
    while (fgets(line, sizeof line, f) != NULL) {
        char kind[8], a[512], b[512], c[512], t;
        int ci, cj;
        unsigned vr, vr2;
        line[strcspn(line, "\n")] = '\0';
        if (sscanf(line, "%7s", kind) != 1) {
            continue;
        }
        if (strcmp(kind, "fmu") == 0 && nu < MAXC && sscanf(line, "fmu %63s %511s %511s %511s", u[nu].name, a, b, c) == 4) {
            if (load(&u[nu], a)) {
                return 1;
            }
            u[nu].c = u[nu].instantiate(u[nu].name, fmi2CoSimulation, b, c, &cb, fmi2False, fmi2False);
            if (u[nu].c == NULL) {
                fprintf(stderr, "fmi2Instantiate of %s failed\n", u[nu].name);
                return 1;
            }
            nu++;
        } else if (strcmp(kind, "real") == 0 && sscanf(line, "real %d %u %511s", &ci, &vr, a) == 3) {
            fmi2ValueReference r = vr;
            fmi2Real v = strtod(a, NULL);
            if (u[ci].set_real(u[ci].c, &r, 1, &v) != fmi2OK) {
                return 1;
            }
        } else if (strcmp(kind, "int") == 0 && sscanf(line, "int %d %u %511s", &ci, &vr, a) == 3) {
            fmi2ValueReference r = vr;
            fmi2Integer v = atoi(a);
            if (u[ci].set_int(u[ci].c, &r, 1, &v) != fmi2OK) {
                return 1;
            }
        } else if (strcmp(kind, "bool") == 0 && sscanf(line, "bool %d %u %511s", &ci, &vr, a) == 3) {
            fmi2ValueReference r = vr;
            fmi2Boolean v = atoi(a) ? fmi2True : fmi2False;
            if (u[ci].set_bool(u[ci].c, &r, 1, &v) != fmi2OK) {
                return 1;
            }
        } else if (strcmp(kind, "str") == 0 && sscanf(line, "str %d %u %n", &ci, &vr, &cj) >= 2) {
            fmi2ValueReference r = vr;
            fmi2String v = line + cj;
            if (u[ci].set_string(u[ci].c, &r, 1, &v) != fmi2OK) {
                return 1;
            }
        } else if (strcmp(kind, "conn") == 0 && nl < MAXL &&
                   sscanf(line, "conn %c %d %u %d %u", &t, &ci, &vr, &cj, &vr2) == 5) {
            links[nl].type = t;
            links[nl].from = ci;
            links[nl].vr = vr;
            links[nl].to = cj;
            links[nl].vr2 = vr2;
            nl++;
        } else if (strcmp(kind, "rec") == 0 && nr < MAXL && sscanf(line, "rec %c %d %u", &t, &ci, &vr) == 3) {
            rec[nr].type = t;
            rec[nr].from = ci;
            rec[nr].vr = vr;
            nr++;
        } else if (strcmp(kind, "run") == 0 && sscanf(line, "run %511s %d", a, &n) == 2) {
            h = strtod(a, NULL);
        } else {
            fprintf(stderr, "bad configuration line: %s\n", line);
            return 1;
        }
    }
    fclose(f);
    if (getenv("FDI_HOST_LOCALE") != NULL) {  /* a host in another locale (decimal comma): before initialisation */
        if (setlocale(LC_ALL, getenv("FDI_HOST_LOCALE")) == NULL) {
            fprintf(stderr, "locale %s is not available\n", getenv("FDI_HOST_LOCALE"));
            return 2;
        }
    }
    for (i = 0; i < nu; ++i) {
        if (u[i].setup(u[i].c, fmi2False, 0.0, 0.0, fmi2True, n * h) != fmi2OK ||
            u[i].enter(u[i].c) != fmi2OK) {
            fprintf(stderr, "initialisation of %s failed\n", u[i].name);
            return 1;
        }
    }
    for (k = 0; k < nu; ++k) {
        i = (k + nu - 1) % nu;  /* the last one first */
        if (inputs(u, links, nl, i) || u[i].exit_(u[i].c) > fmi2Warning) {
            fprintf(stderr, "fmi2ExitInitializationMode of %s failed\n", u[i].name);
            return 1;
        }
    }
    record(u, rec, nr);
    for (k = 0; k < n; ++k) {
        double t = k * h;
        for (i = 0; i < nu; ++i) {
            if (inputs(u, links, nl, i) || u[i].do_step(u[i].c, t, h, fmi2True) != fmi2OK) {
                fprintf(stderr, "step %d of %s failed\n", k, u[i].name);
                return 1;
            }
        }
        record(u, rec, nr);
    }
    for (i = 0; i < nu; ++i) {
        u[i].terminate(u[i].c);
        u[i].free_instance(u[i].c);
    }
    return 0;
}
