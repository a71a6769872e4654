/*
 * fdi_traj.c -- the analytic reference trajectories of fdi.trajectory (line, circle, figure8, spin) in C99:
 * reading the Supervisor's `trajectory` parameter (the JSON of a trajectory's as_dict()) with the checks of
 * fdi.trajectory.make_trajectory, sampling them with the operations of their _sample methods, and the
 * feasibility check of fdi.trajectory.check_feasible.  No heap: the JSON is read in place.
 */
#include <locale.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fdi_sys.h"

/* ------------------------------------------------------------------ a small JSON reader */

enum { J_NONE, J_NUM, J_STR, J_TRUE, J_FALSE, J_NULL, J_ARRAY, J_OBJECT };

#define J_KEY 40
#define J_STRLEN 40
#define J_MEMBERS 24
#define J_DEPTH 32

typedef struct {
    char key[J_KEY];
    int type;
    double num;
    char str[J_STRLEN];  /* a string value (truncated if longer: such a value is never valid here) */
    int long_str;
    int nelem;           /* arrays: number of elements */
    int flat;            /* arrays: every element a number or a Boolean */
    double elem[2];
} member;

typedef struct {
    const char *s;
    size_t i;
    int error;
    size_t where;
} reader;

static void ws(reader *r)
{
    while (r->s[r->i] == ' ' || r->s[r->i] == '\t' || r->s[r->i] == '\n' || r->s[r->i] == '\r') {
        r->i++;
    }
}

static int fail(reader *r)
{
    if (!r->error) {
        r->error = 1;
        r->where = r->i;
    }
    return 0;
}

static int hexval(char c)
{
    if (c >= '0' && c <= '9') {
        return c - '0';
    }
    if (c >= 'a' && c <= 'f') {
        return c - 'a' + 10;
    }
    if (c >= 'A' && c <= 'F') {
        return c - 'A' + 10;
    }
    return -1;
}

/* a JSON string at r->i (the opening quote), decoded into out (n chars, truncated; *trunc set) */
static int read_string(reader *r, char *out, size_t n, int *trunc)
{
    size_t k = 0;
    if (r->s[r->i] != '"') {
        return fail(r);
    }
    r->i++;
    *trunc = 0;
    for (;;) {
        unsigned char c = (unsigned char)r->s[r->i];
        char d = 0;
        if (c == '\0' || c < 0x20) {
            return fail(r);
        }
        r->i++;
        if (c == '"') {
            break;
        }
        if (c == '\\') {
            char e = r->s[r->i++];
            switch (e) {
            case '"': d = '"'; break;
            case '\\': d = '\\'; break;
            case '/': d = '/'; break;
            case 'b': d = '\b'; break;
            case 'f': d = '\f'; break;
            case 'n': d = '\n'; break;
            case 'r': d = '\r'; break;
            case 't': d = '\t'; break;
            case 'u': {
                int j, v = 0;
                for (j = 0; j < 4; ++j) {
                    int h = hexval(r->s[r->i]);
                    if (h < 0) {
                        return fail(r);
                    }
                    v = v * 16 + h;
                    r->i++;
                }
                d = v < 128 ? (char)v : '?';  /* names and keywords here are ASCII */
                break;
            }
            default:
                r->i--;
                return fail(r);
            }
        } else {
            d = (char)c;
        }
        if (k + 1 < n) {
            out[k++] = d;
        } else {
            *trunc = 1;
        }
    }
    out[k] = '\0';
    return 1;
}

/* strtod of the n characters at p written with a '.' (JSON, Python's float()), whatever the host's locale: the
 * C library reads the locale's decimal point, so the '.' is swapped for it.  1 if all n were read. */
static int c_strtod(const char *p, size_t n, double *v)
{
    char buf[512], *end;
    const char *point = localeconv()->decimal_point;
    size_t k;
    if (n >= sizeof buf) {
        return 0;
    }
    memcpy(buf, p, n);
    buf[n] = '\0';
    if (point != NULL && point[0] != '\0' && !(point[0] == '.' && point[1] == '\0')) {
        char local[sizeof buf + 8];
        size_t m = 0, pl = strlen(point);
        for (k = 0; k < n && m + pl < sizeof local; ++k) {
            if (buf[k] == '.') {
                memcpy(local + m, point, pl);
                m += pl;
            } else {
                local[m++] = buf[k];
            }
        }
        local[m] = '\0';
        *v = strtod(local, &end);
        return *end == '\0';
    }
    *v = strtod(buf, &end);  /* correctly rounded, as Python's float() */
    return *end == '\0';
}

static int read_number(reader *r, double *v)
{
    const char *p = r->s + r->i;
    size_t j = 0;
    /* JSON's grammar: -?(0|[1-9][0-9]*)(.[0-9]+)?([eE][+-]?[0-9]+)?, and Python's NaN, Infinity, -Infinity */
    if (strncmp(p, "NaN", 3) == 0) {
        r->i += 3;
        *v = strtod("nan", NULL);
        return 1;
    }
    if (p[j] == '-') {
        j++;
    }
    if (strncmp(p + j, "Infinity", 8) == 0) {
        r->i += j + 8;
        *v = j ? -HUGE_VAL : HUGE_VAL;
        return 1;
    }
    if (p[j] == '0') {
        j++;
    } else if (p[j] >= '1' && p[j] <= '9') {
        while (p[j] >= '0' && p[j] <= '9') {
            j++;
        }
    } else {
        return fail(r);
    }
    if (p[j] == '.') {
        j++;
        if (!(p[j] >= '0' && p[j] <= '9')) {
            r->i += j;
            return fail(r);
        }
        while (p[j] >= '0' && p[j] <= '9') {
            j++;
        }
    }
    if (p[j] == 'e' || p[j] == 'E') {
        j++;
        if (p[j] == '+' || p[j] == '-') {
            j++;
        }
        if (!(p[j] >= '0' && p[j] <= '9')) {
            r->i += j;
            return fail(r);
        }
        while (p[j] >= '0' && p[j] <= '9') {
            j++;
        }
    }
    if (!c_strtod(p, j, v)) {
        return fail(r);
    }
    r->i += j;
    return 1;
}

static int read_value(reader *r, member *m, int depth);

static int skip_or_read_array(reader *r, member *m, int depth)
{
    member e;
    r->i++;  /* '[' */
    m->type = J_ARRAY;
    m->nelem = 0;
    m->flat = 1;
    ws(r);
    if (r->s[r->i] == ']') {
        r->i++;
        return 1;
    }
    for (;;) {
        memset(&e, 0, sizeof e);
        if (!read_value(r, &e, depth + 1)) {
            return 0;
        }
        if (e.type == J_NUM || e.type == J_TRUE || e.type == J_FALSE) {
            if (m->nelem < 2) {
                m->elem[m->nelem] = e.type == J_NUM ? e.num : (e.type == J_TRUE ? 1.0 : 0.0);
            }
        } else {
            m->flat = 0;
        }
        m->nelem++;
        ws(r);
        if (r->s[r->i] == ',') {
            r->i++;
            continue;
        }
        if (r->s[r->i] == ']') {
            r->i++;
            return 1;
        }
        return fail(r);
    }
}

static int skip_object(reader *r, int depth)
{
    member e;
    int trunc;
    char key[J_KEY];
    r->i++;  /* '{' */
    ws(r);
    if (r->s[r->i] == '}') {
        r->i++;
        return 1;
    }
    for (;;) {
        ws(r);
        if (!read_string(r, key, sizeof key, &trunc)) {
            return 0;
        }
        ws(r);
        if (r->s[r->i] != ':') {
            return fail(r);
        }
        r->i++;
        memset(&e, 0, sizeof e);
        if (!read_value(r, &e, depth + 1)) {
            return 0;
        }
        ws(r);
        if (r->s[r->i] == ',') {
            r->i++;
            continue;
        }
        if (r->s[r->i] == '}') {
            r->i++;
            return 1;
        }
        return fail(r);
    }
}

static int read_value(reader *r, member *m, int depth)
{
    const char *p;
    if (depth > J_DEPTH) {
        return fail(r);
    }
    ws(r);
    p = r->s + r->i;
    if (*p == '"') {
        m->type = J_STR;
        return read_string(r, m->str, sizeof m->str, &m->long_str);
    }
    if (*p == '[') {
        return skip_or_read_array(r, m, depth);
    }
    if (*p == '{') {
        m->type = J_OBJECT;
        return skip_object(r, depth);
    }
    if (strncmp(p, "true", 4) == 0) {
        m->type = J_TRUE;
        r->i += 4;
        return 1;
    }
    if (strncmp(p, "false", 5) == 0) {
        m->type = J_FALSE;
        r->i += 5;
        return 1;
    }
    if (strncmp(p, "null", 4) == 0) {
        m->type = J_NULL;
        r->i += 4;
        return 1;
    }
    m->type = J_NUM;
    return read_number(r, &m->num);
}

/* the top-level object into members[] (a repeated key keeps its last value, as json.loads) */
static int read_object(reader *r, member *mem, int *count, int *not_object, int *too_many)
{
    *count = 0;
    *not_object = 0;
    *too_many = 0;
    ws(r);
    if (r->s[r->i] != '{') {
        member e;
        memset(&e, 0, sizeof e);
        if (!read_value(r, &e, 0)) {
            return 0;
        }
        ws(r);
        if (r->s[r->i] != '\0') {
            return fail(r);
        }
        *not_object = 1;
        return 1;
    }
    r->i++;
    ws(r);
    if (r->s[r->i] == '}') {
        r->i++;
    } else {
        for (;;) {
            member e;
            int trunc, j, slot;
            memset(&e, 0, sizeof e);
            ws(r);
            if (!read_string(r, e.key, sizeof e.key, &trunc)) {
                return 0;
            }
            if (trunc) {  /* no known key is that long: keep it recognisably unknown */
                e.key[J_KEY - 4] = e.key[J_KEY - 3] = e.key[J_KEY - 2] = '.';
            }
            ws(r);
            if (r->s[r->i] != ':') {
                return fail(r);
            }
            r->i++;
            if (!read_value(r, &e, 1)) {
                return 0;
            }
            slot = *count;
            for (j = 0; j < *count; ++j) {
                if (strcmp(mem[j].key, e.key) == 0) {
                    slot = j;
                }
            }
            if (slot == *count) {
                if (*count >= J_MEMBERS) {
                    *too_many = 1;
                } else {
                    (*count)++;
                }
            }
            if (slot < J_MEMBERS) {
                mem[slot] = e;
            }
            ws(r);
            if (r->s[r->i] == ',') {
                r->i++;
                continue;
            }
            if (r->s[r->i] == '}') {
                r->i++;
                break;
            }
            return fail(r);
        }
    }
    ws(r);
    if (r->s[r->i] != '\0') {
        return fail(r);
    }
    return 1;
}

/* ------------------------------------------------------------------ values as Python sees them */

/* repr() of a member's value, shortened */
static void value_repr(const member *m, char *buf, size_t n)
{
    char b[32];
    switch (m->type) {
    case J_NUM: snprintf(buf, n, "%s", fdi_num(m->num, b)); break;
    case J_STR: snprintf(buf, n, "'%s%s'", m->str, m->long_str ? "..." : ""); break;
    case J_TRUE: snprintf(buf, n, "True"); break;
    case J_FALSE: snprintf(buf, n, "False"); break;
    case J_NULL: snprintf(buf, n, "None"); break;
    case J_ARRAY:
        if (m->flat && m->nelem == 2) {
            char c[32];
            snprintf(buf, n, "[%s, %s]", fdi_num(m->elem[0], b), fdi_num(m->elem[1], c));
        } else {
            snprintf(buf, n, "[... %d items]", m->nelem);
        }
        break;
    default: snprintf(buf, n, "{...}"); break;
    }
}

static int str_number(const char *s, double *v)
{
    size_t n;
    while (*s == ' ' || *s == '\t' || *s == '\n' || *s == '\r') {
        s++;
    }
    n = strlen(s);
    while (n > 0 && (s[n - 1] == ' ' || s[n - 1] == '\t' || s[n - 1] == '\n' || s[n - 1] == '\r')) {
        n--;
    }
    return n > 0 && c_strtod(s, n, v);
}

/* fdi._checks.finite_scalar: float(value) in the interval */
static int scalar(const member *m, const char *name, double lo, int has_lo, int lo_open, double *out, char *msg,
                  size_t n)
{
    char b[32], rep[80];
    double x;
    if (m->type == J_NUM) {
        x = m->num;
    } else if (m->type == J_TRUE || m->type == J_FALSE) {
        x = m->type == J_TRUE ? 1.0 : 0.0;
    } else if (m->type == J_STR && !m->long_str && str_number(m->str, &x)) {
        /* float("0.2") */
    } else {
        value_repr(m, rep, sizeof rep);
        snprintf(msg, n, "%s must be a number; got %s", name, rep);
        return 1;
    }
    if (!fdi_finite(x)) {
        snprintf(msg, n, "%s must be a finite number; got %s", name, fdi_num(x, b));
        return 1;
    }
    if (has_lo && (lo_open ? x <= lo : x < lo)) {
        char c[32];
        snprintf(msg, n, "%s must be %s %s; got %s", name, lo_open ? "greater than" : "at least", fdi_num(lo, c),
                 fdi_num(x, b));
        return 1;
    }
    *out = x;
    return 0;
}

static int lower_is(const char *s, const char *word)
{
    size_t a = 0, b = strlen(s);
    size_t k;
    while (a < b && (s[a] == ' ' || s[a] == '\t' || s[a] == '\n' || s[a] == '\r')) {
        a++;
    }
    while (b > a && (s[b - 1] == ' ' || s[b - 1] == '\t' || s[b - 1] == '\n' || s[b - 1] == '\r')) {
        b--;
    }
    if (b - a != strlen(word)) {
        return 0;
    }
    for (k = 0; a + k < b; ++k) {
        char c = s[a + k];
        if (c >= 'A' && c <= 'Z') {
            c = (char)(c - 'A' + 'a');
        }
        if (c != word[k]) {
            return 0;
        }
    }
    return 1;
}

/* fdi.trajectory._heading: a number or "tangent" */
static int heading(const member *m, const char *kind, int allow_tangent, fdi_traj *tr, char *msg, size_t n)
{
    char name[40], rep[80];
    if (allow_tangent && m->type == J_STR && !m->long_str && lower_is(m->str, "tangent")) {
        tr->tangent = 1;
        return 0;
    }
    snprintf(name, sizeof name, "%s heading", kind);
    if (scalar(m, name, 0.0, 0, 0, &tr->heading, msg, n)) {
        if (allow_tangent) {
            value_repr(m, rep, sizeof rep);
            snprintf(msg, n, "%s heading must be a number [rad] or 'tangent'; got %s", kind, rep);
        }
        return 1;
    }
    tr->tangent = 0;
    return 0;
}

static int origin(const member *m, const char *kind, fdi_traj *tr, char *msg, size_t n)
{
    char rep[80];
    if (m->type == J_ARRAY && m->flat && m->nelem == 2 && fdi_finite(m->elem[0]) && fdi_finite(m->elem[1])) {
        tr->origin[0] = m->elem[0];
        tr->origin[1] = m->elem[1];
        return 0;
    }
    value_repr(m, rep, sizeof rep);
    snprintf(msg, n, "%s origin must be two finite numbers (X, Y) [m]; got %s", kind, rep);
    return 1;
}

static int boolean(const member *m, const char *name, int *out, char *msg, size_t n)
{
    char rep[80];
    if (m->type == J_TRUE || m->type == J_FALSE) {
        *out = m->type == J_TRUE;
        return 0;
    }
    if (m->type == J_STR && !m->long_str) {
        if (lower_is(m->str, "true") || lower_is(m->str, "yes") || lower_is(m->str, "1")) {
            *out = 1;
            return 0;
        }
        if (lower_is(m->str, "false") || lower_is(m->str, "no") || lower_is(m->str, "0")) {
            *out = 0;
            return 0;
        }
    }
    value_repr(m, rep, sizeof rep);
    snprintf(msg, n, "%s must be true or false; got %s", name, rep);
    return 1;
}

/* ------------------------------------------------------------------ parsing a trajectory */

static const char *const kinds[] = {"line", "circle", "figure8", "spin", "waypoints", "recorded"};
static const char *const fields_line[] = {"speed", "direction", "heading", "spin", "origin", NULL};
static const char *const fields_circle[] = {"radius", "speed", "heading", "spin", "direction", "clockwise", "origin",
                                            NULL};
static const char *const fields_figure8[] = {"size", "speed", "heading", "spin", "axis", "origin", NULL};
static const char *const fields_spin[] = {"rate", "heading", "origin", NULL};
static const char *const *const fields[] = {fields_line, fields_circle, fields_figure8, fields_spin};
static const int required[] = {1, 2, 2, 1};  /* the first fields of each list have no default */

static const member *find(const member *mem, int count, const char *key)
{
    int j;
    for (j = 0; j < count; ++j) {
        if (strcmp(mem[j].key, key) == 0) {
            return &mem[j];
        }
    }
    return NULL;
}

static void shorten(const char *s, char *out, size_t n)
{
    size_t len = strlen(s);
    if (len <= 60) {
        snprintf(out, n, "'%s'", s);
    } else {
        snprintf(out, n, "'%.57s...'", s);
    }
}

#define EXAMPLE "e.g. {\"name\": \"circle\", \"radius\": 0.2, \"speed\": 0.05}"

int fdi_traj_parse(const char *json, fdi_traj *tr, char *msg, size_t n)
{
    member mem[J_MEMBERS];
    reader r;
    int count, not_object, too_many, kind = -1, j;
    const member *name;
    char key[J_STRLEN], shown[80];
    const char *s = json != NULL ? json : "";
    size_t a;
    memset(tr, 0, sizeof *tr);
    while (*s == ' ' || *s == '\t' || *s == '\n' || *s == '\r') {
        s++;
    }
    if (*s == '\0') {
        return 0;  /* constant torques */
    }
    shorten(s, shown, sizeof shown);
    r.s = s;
    r.i = 0;
    r.error = 0;
    r.where = 0;
    if (!read_object(&r, mem, &count, &not_object, &too_many)) {
        snprintf(msg, n, "trajectory = %s is not valid JSON (at character %u); expected the JSON object of a "
                 "trajectory's as_dict(), " EXAMPLE ", or \"\" for constant torques", shown, (unsigned)r.where);
        return 1;
    }
    name = not_object ? NULL : find(mem, count, "name");
    if (name == NULL || name->type != J_STR) {
        snprintf(msg, n, "trajectory = %s is not a JSON object with a \"name\"; expected the JSON object of a "
                 "trajectory's as_dict(), " EXAMPLE, shown);
        return 1;
    }
    /* make_trajectory: strip, lower case, no '-' or '_'; figureeight and eight are figure8 */
    for (a = 0, j = 0; name->str[a] != '\0' && j + 1 < (int)sizeof key; ++a) {
        char c = name->str[a];
        if (c == '-' || c == '_' || c == ' ' || c == '\t' || c == '\n' || c == '\r') {
            continue;
        }
        key[j++] = (char)(c >= 'A' && c <= 'Z' ? c - 'A' + 'a' : c);
    }
    key[j] = '\0';
    if (strcmp(key, "figureeight") == 0 || strcmp(key, "eight") == 0) {
        strcpy(key, "figure8");
    }
    for (j = 0; j < 6; ++j) {
        if (!name->long_str && strcmp(key, kinds[j]) == 0) {
            kind = j;
        }
    }
    if (kind < 0) {
        snprintf(msg, n, "unknown trajectory '%s%s'; expected one of line, circle, figure8, spin, waypoints, "
                 "recorded", name->str, name->long_str ? "..." : "");
        return 1;
    }
    if (kind >= 4) {
        snprintf(msg, n, "trajectory %s is not supported by the native Supervisor (SupervisorNative computes the "
                 "analytic kinds line, circle, figure8 and spin in C; a %s path needs its table): run it with the "
                 "pythonfmu Supervisor (the system of pythonfmu FMUs)", kinds[kind],
                 kind == 4 ? "waypoints" : "recorded");
        return 1;
    }
    if (too_many) {
        snprintf(msg, n, "trajectory %s has more than %d parameters; expected some of its own", kinds[kind],
                 J_MEMBERS - 1);
        return 1;
    }
    for (j = 0; j < count; ++j) {  /* unknown parameters, in the order given */
        const char *const *f = fields[kind];
        int known = strcmp(mem[j].key, "name") == 0;
        for (; *f != NULL && !known; ++f) {
            known = strcmp(*f, mem[j].key) == 0;
        }
        if (!known) {
            char list[120] = "";
            for (f = fields[kind]; *f != NULL; ++f) {
                strcat(list, f == fields[kind] ? "" : ", ");
                strcat(list, *f);
            }
            snprintf(msg, n, "trajectory %s has no parameter '%s'; expected some of %s", kinds[kind], mem[j].key, list);
            return 1;
        }
    }
    for (j = 0; j < required[kind]; ++j) {
        if (find(mem, count, fields[kind][j]) == NULL) {
            snprintf(msg, n, "trajectory %s needs the parameter %s", kinds[kind], fields[kind][j]);
            return 1;
        }
    }
    /* the dataclass's __post_init__, field by field */
    tr->kind = kind + 1;
    tr->tangent = kind == 1 || kind == 2;  /* circle and figure8 default to "tangent", line and spin to 0 */
    for (j = 0; fields[kind][j] != NULL; ++j) {
        const char *f = fields[kind][j];
        const member *m = find(mem, count, f);
        char label[40];
        int bad = 0;
        if (m == NULL) {
            continue;
        }
        snprintf(label, sizeof label, "%s %s", kinds[kind], f);
        if (strcmp(f, "speed") == 0) {
            bad = scalar(m, label, 0.0, 1, 0, &tr->speed, msg, n);
        } else if (strcmp(f, "radius") == 0) {
            bad = scalar(m, label, 0.0, 1, 1, &tr->radius, msg, n);
        } else if (strcmp(f, "size") == 0) {
            bad = scalar(m, label, 0.0, 1, 1, &tr->size, msg, n);
        } else if (strcmp(f, "rate") == 0) {
            bad = scalar(m, label, 0.0, 0, 0, &tr->rate, msg, n);
        } else if (strcmp(f, "direction") == 0) {
            bad = scalar(m, label, 0.0, 0, 0, &tr->direction, msg, n);
        } else if (strcmp(f, "spin") == 0) {
            bad = scalar(m, label, 0.0, 0, 0, &tr->spin, msg, n);
        } else if (strcmp(f, "axis") == 0) {
            bad = scalar(m, label, 0.0, 0, 0, &tr->axis, msg, n);
        } else if (strcmp(f, "heading") == 0) {
            bad = heading(m, kinds[kind], kind != 3, tr, msg, n);
        } else if (strcmp(f, "clockwise") == 0) {
            bad = boolean(m, label, &tr->clockwise, msg, n);
        } else if (strcmp(f, "origin") == 0) {
            bad = origin(m, kinds[kind], tr, msg, n);
        }
        if (bad) {
            return 1;
        }
    }
    return 0;
}

/* ------------------------------------------------------------------ sampling */

void fdi_traj_sample(const fdi_traj *tr, double t, double pos[3], double vel[3], double acc[3])
{
    const double z = 0.0 * t;
    double phi = 0.0, dphi = 0.0, ddphi = 0.0;
    switch (tr->kind) {
    case FDI_TRAJ_LINE: {
        double c = cos(tr->direction), s = sin(tr->direction);
        if (tr->tangent) {
            phi = (tr->direction + z) + tr->spin * t;
            dphi = z + tr->spin;
            ddphi = z + 0.0 * t;
        } else {
            phi = tr->heading + tr->spin * t;
            dphi = tr->spin + 0.0 * t;
            ddphi = 0.0 * t;
        }
        pos[0] = tr->origin[0] + tr->speed * c * t;
        pos[1] = tr->origin[1] + tr->speed * s * t;
        vel[0] = tr->speed * c + z;
        vel[1] = tr->speed * s + z;
        acc[0] = z;
        acc[1] = z;
        break;
    }
    case FDI_TRAJ_CIRCLE: {
        double sg = tr->clockwise ? -1.0 : 1.0;
        double r = tr->radius, w = sg * tr->speed / tr->radius;
        double th0 = tr->direction - sg * 0.5 * FDI_PI;
        double cx = tr->origin[0] - r * cos(th0);
        double cy = tr->origin[1] - r * sin(th0);
        double th = th0 + w * t;
        double c = cos(th), s = sin(th);
        if (tr->tangent) {
            phi = (tr->direction + w * t) + tr->spin * t;
            dphi = (w + z) + tr->spin;
            ddphi = z + 0.0 * t;
        } else {
            phi = tr->heading + tr->spin * t;
            dphi = tr->spin + 0.0 * t;
            ddphi = 0.0 * t;
        }
        pos[0] = cx + r * c;
        pos[1] = cy + r * s;
        vel[0] = -r * w * s;
        vel[1] = r * w * c;
        acc[0] = -r * w * w * c;
        acc[1] = -r * w * w * s;
        break;
    }
    case FDI_TRAJ_FIGURE8: {
        double a = tr->size, w = tr->speed / (tr->size * sqrt(2.0));
        double th = w * t;
        double s1 = sin(th), c1 = cos(th);
        double s2 = sin(2.0 * th), c2 = cos(2.0 * th);
        double x = a * s1, y = 0.5 * a * s2;
        double x1 = a * c1, y1 = a * c2;
        double x2 = -a * s1, y2 = -2.0 * a * s2;
        double x3 = -a * c1, y3 = -4.0 * a * c2;
        double psi = -0.5 * FDI_PI + fdi_wrap(atan2(y1, x1) + 0.5 * FDI_PI);
        double num = x1 * y2 - y1 * x2;
        double den = x1 * x1 + y1 * y1;
        double dnum = x1 * y3 - y1 * x3;
        double dden = 2.0 * (x1 * x2 + y1 * y2);
        double psi1 = num / den;
        double psi2 = (dnum * den - num * dden) / (den * den);
        double ca = cos(tr->axis), sa = sin(tr->axis);
        double u, v;
        if (tr->tangent) {
            phi = (tr->axis + psi) + tr->spin * t;
            dphi = psi1 * w + tr->spin;
            ddphi = psi2 * w * w + 0.0 * t;
        } else {
            phi = tr->heading + tr->spin * t;
            dphi = tr->spin + 0.0 * t;
            ddphi = 0.0 * t;
        }
        pos[0] = tr->origin[0] + (ca * x - sa * y);
        pos[1] = tr->origin[1] + (sa * x + ca * y);
        u = x1 * w;
        v = y1 * w;
        vel[0] = ca * u - sa * v;
        vel[1] = sa * u + ca * v;
        u = x2 * w * w;
        v = y2 * w * w;
        acc[0] = ca * u - sa * v;
        acc[1] = sa * u + ca * v;
        break;
    }
    case FDI_TRAJ_SPIN:
        pos[0] = tr->origin[0] + z;
        pos[1] = tr->origin[1] + z;
        phi = tr->heading + tr->rate * t;
        dphi = tr->rate + z;
        ddphi = z;
        vel[0] = vel[1] = acc[0] = acc[1] = z;
        break;
    default:
        pos[0] = pos[1] = vel[0] = vel[1] = acc[0] = acc[1] = 0.0;
        break;
    }
    pos[2] = phi;
    vel[2] = dphi;
    acc[2] = ddphi;
}

double fdi_traj_period(const fdi_traj *tr)
{
    if (tr->kind == FDI_TRAJ_CIRCLE && tr->speed > 0) {
        return FDI_TWO_PI * tr->radius / tr->speed;
    }
    if (tr->kind == FDI_TRAJ_FIGURE8 && tr->speed > 0) {
        return FDI_TWO_PI / (tr->speed / (tr->size * sqrt(2.0)));
    }
    return 0.0;
}

void fdi_traj_describe(const fdi_traj *tr, char *buf, size_t n)
{
    switch (tr->kind) {
    case FDI_TRAJ_LINE: snprintf(buf, n, "line (speed %.3g m/s, direction %.3g rad)", tr->speed, tr->direction); break;
    case FDI_TRAJ_CIRCLE: snprintf(buf, n, "circle (radius %.3g m, speed %.3g m/s)", tr->radius, tr->speed); break;
    case FDI_TRAJ_FIGURE8: snprintf(buf, n, "figure8 (size %.3g m, speed %.3g m/s)", tr->size, tr->speed); break;
    case FDI_TRAJ_SPIN: snprintf(buf, n, "spin (rate %.3g rad/s)", tr->rate); break;
    default: snprintf(buf, n, "none"); break;
    }
}

int fdi_traj_feasible(const fdi_traj *tr, const fdi_coef *k, double duration, double tau_max, char *msg, size_t n)
{
    const double h = 0.01, margin = 0.8;
    double peak = -1.0, tk = 0.0, usable, t;
    int wheel = 0;
    long i, len;
    char d[96], b[32];
    if (!fdi_finite(duration) || duration <= 0.0) {
        snprintf(msg, n, "feasibility duration must be greater than 0.0; got %s", fdi_num(duration, b));
        return 1;
    }
    /* np.arange(0.0, duration + h / 2, h) below duration, then duration itself */
    len = (long)ceil((duration + 0.5 * h) / h);
    for (i = 0; i <= len; ++i) {
        double pos[3], vel[3], acc[3], u[3];
        int j;
        if (i < len) {
            t = (double)i * h;
            if (!(t < duration)) {
                continue;
            }
        } else {
            t = duration;
        }
        fdi_traj_sample(tr, t, pos, vel, acc);
        fdi_inverse_torques(k, pos[2], vel[0], vel[1], vel[2], acc[0], acc[1], acc[2], u);
        for (j = 0; j < 3; ++j) {
            double a = u[j] < 0.0 ? -u[j] : u[j];
            if (a > peak || peak < 0.0) {
                peak = a;
                wheel = j;
                tk = t;
            }
        }
    }
    usable = margin * tau_max;
    if (peak > usable) {
        fdi_traj_describe(tr, d, sizeof d);
        snprintf(msg, n, "trajectory %s needs %.3g N\xc2\xb7m on wheel %d at t = %.3g s; the torque limit is %g "
                 "N\xc2\xb7m (%g %% usable for tracking): lower the %s", d, peak, wheel + 1, tk, tau_max,
                 margin * 100, tr->kind == FDI_TRAJ_SPIN ? "rate" : "speed");
        return 1;
    }
    return 0;
}
