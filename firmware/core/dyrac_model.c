#include <math.h>

#include "dyrac_model.h"

#define DYRAC_PI 3.141592653589793

int dyrac_butterworth2_init(struct dyrac_butterworth2 *f, double cutoff_hz, double h, double initial)
{
    double w, s, wd, ex, co, si;
    if (!(cutoff_hz > 0.0) || !(h > 0.0)) {
        return -1;
    }
    /*
     * y'' + sqrt(2) w y' + w^2 y = w^2 u. Poles -s +- j wd with s = wd = w / sqrt(2).
     * exp(A h) = e^(-s h) [cos(wd h) I + sin(wd h) / wd (A + s I)], and with the
     * input held, the step's fixed point is (u, 0): g = (I - exp(A h)) (1, 0)^T.
     */
    w = 2.0 * DYRAC_PI * cutoff_hz;
    s = w / sqrt(2.0);
    wd = s;
    ex = exp(-s * h);
    co = cos(wd * h);
    si = sin(wd * h) / wd;
    f->a = ex * (co + s * si);
    f->b = ex * si;
    f->c = -ex * (w * w) * si;
    f->d = ex * (co - s * si);
    f->g0 = 1.0 - f->a;
    f->g1 = -f->c;
    f->h = h;
    f->y = initial;
    f->yd = 0.0;
    return 0;
}

void dyrac_butterworth2_reset(struct dyrac_butterworth2 *f, double value)
{
    f->y = value;
    f->yd = 0.0;
}

double dyrac_butterworth2_step(struct dyrac_butterworth2 *f, double u)
{
    double y = f->y, yd = f->yd;
    f->y = f->a * y + f->b * yd + f->g0 * u;
    f->yd = f->c * y + f->d * yd + f->g1 * u;
    return f->y;
}

void dyrac_trapezoid_step(double *x, double *v, double m, double k, double b,
                          double f0, double f1, double h)
{
    double x0 = *x, v0 = *v;
    double v1 = (m * v0 - h * k * x0 - 0.5 * h * (b + 0.5 * h * k) * v0 + 0.5 * h * (f0 + f1))
                / (m + 0.5 * h * b + 0.25 * h * h * k);
    *x = x0 + 0.5 * h * (v0 + v1);
    *v = v1;
}

void dyrac_actuator_params_default(struct dyrac_actuator_params *p)
{
    p->inertia = 0.0125;
    p->joint_cutoff_hz = 20.0;
    p->stiffness_cutoff_hz = 10.0;
    p->stiffness_min = 10.0;
    p->stiffness_max = 100.0;
    p->damping_max = 0.8;
    p->wall_stiffness = 10000.0;
    p->wall_damping = 20.0;
    p->contact_substeps = 10;
    p->contact_margin = 0.02;
}

/* -- the stiffness mechanism ------------------------------------------------------ */

double dyrac_travel_motor_step(struct dyrac_butterworth2 *f, double u)
{
    double y = f->y, yd = f->yd;
    double y1 = f->a * y + f->b * yd + f->g0 * u;
    double yd1 = f->c * y + f->d * yd + f->g1 * u;
    if (y1 > 1.0) {
        y1 = 1.0;
        yd1 = yd1 < 0.0 ? yd1 : 0.0;
    } else if (y1 < 0.0) {
        y1 = 0.0;
        yd1 = yd1 > 0.0 ? yd1 : 0.0;
    }
    f->y = y1;
    f->yd = yd1;
    return y1;
}

/* positions -> (k, b) */
static void mechanism_impedance(const struct dyrac_stiffness *st, double s, double d, double *k, double *b)
{
    double r = sqrt(st->k_min) + (sqrt(st->k_max) - sqrt(st->k_min)) * s;
    *k = r * r;
    *b = st->b_max * d;
}

/* (k, b) set points -> positions, clipped to the travel (NaN: the soft end) */
static void mechanism_setpoints(const struct dyrac_stiffness *st, double k_set, double b_set,
                                double *s, double *d)
{
    double k = !(k_set > st->k_min) ? st->k_min : (k_set > st->k_max ? st->k_max : k_set);
    double b = !(b_set > 0.0) ? 0.0 : (b_set > st->b_max ? st->b_max : b_set);
    double lo = sqrt(st->k_min);
    *s = (sqrt(k) - lo) / (sqrt(st->k_max) - lo);
    *d = b / st->b_max;
}

static int stiffness_init(struct dyrac_stiffness *st, const struct dyrac_actuator_params *p, double h,
                          double k0, double b0)
{
    double s0, d0;
    st->k_min = p->stiffness_min;
    st->k_max = p->stiffness_max;
    st->b_max = p->damping_max;
    mechanism_setpoints(st, k0, b0, &s0, &d0);
    if (dyrac_butterworth2_init(&st->s, p->stiffness_cutoff_hz, h, s0) != 0) {
        return -1;
    }
    return dyrac_butterworth2_init(&st->d, p->stiffness_cutoff_hz, h, d0);
}

static void stiffness_reset(struct dyrac_stiffness *st, double k, double b)
{
    double s, d;
    mechanism_setpoints(st, k, b, &s, &d);
    dyrac_butterworth2_reset(&st->s, s);
    dyrac_butterworth2_reset(&st->d, d);
}

/* the elastic element's k and b now */
static void stiffness_kb(const struct dyrac_stiffness *st, double *k, double *b)
{
    mechanism_impedance(st, st->s.y, st->d.y, k, b);
}

/* the set points as the motors' targets, once per cycle */
static void stiffness_targets(const struct dyrac_stiffness *st, double k_set, double b_set,
                              double *s_set, double *d_set)
{
    mechanism_setpoints(st, k_set, b_set, s_set, d_set);
}

/* the motors move for one step towards their targets */
static void stiffness_step(struct dyrac_stiffness *st, double s_set, double d_set)
{
    (void)dyrac_travel_motor_step(&st->s, s_set);
    (void)dyrac_travel_motor_step(&st->d, d_set);
}

/* -------------------------------------------------------------------------------- */

int dyrac_actuator_model_init(struct dyrac_actuator_model *m, const struct dyrac_actuator_params *p,
                              double period, double k0, double b0)
{
    double fine;
    if (p->contact_substeps < 1 || !(p->inertia > 0.0)
        || !(0.0 < p->stiffness_min && p->stiffness_min < p->stiffness_max) || !(p->damping_max > 0.0)) {
        return -1;
    }
    m->p = *p;
    m->period = period;
    fine = period / (double)p->contact_substeps;
    if (dyrac_butterworth2_init(&m->joint[0], p->joint_cutoff_hz, period, 0.0) != 0
        || dyrac_butterworth2_init(&m->joint[1], p->joint_cutoff_hz, fine, 0.0) != 0
        || stiffness_init(&m->stiff[0], p, period, k0, b0) != 0
        || stiffness_init(&m->stiff[1], p, fine, k0, b0) != 0) {
        return -1;
    }
    m->x = 0.0;
    m->v = 0.0;
    m->wall_enabled = false;
    m->wall_position = 0.0;
    m->contact = false;
    return 0;
}

void dyrac_actuator_model_reset(struct dyrac_actuator_model *m, double position, double k, double b)
{
    int i;
    for (i = 0; i < 2; i++) {
        dyrac_butterworth2_reset(&m->joint[i], position);
        stiffness_reset(&m->stiff[i], k, b);
    }
    m->x = position;
    m->v = 0.0;
}

static void copy_filter(struct dyrac_butterworth2 *dst, const struct dyrac_butterworth2 *src)
{
    dst->y = src->y;
    dst->yd = src->yd;
}

static void sync_filters(struct dyrac_actuator_model *m, int src)
{
    int dst = 1 - src;
    copy_filter(&m->joint[dst], &m->joint[src]);
    copy_filter(&m->stiff[dst].s, &m->stiff[src].s);
    copy_filter(&m->stiff[dst].d, &m->stiff[src].d);
}

static bool near_wall(const struct dyrac_actuator_model *m)
{
    return m->wall_enabled && m->x + fabs(m->v) * m->period > (m->wall_position - m->p.contact_margin);
}

void dyrac_actuator_model_step(struct dyrac_actuator_model *m, double position_set, double k_set, double b_set)
{
    int idx, n, i;
    struct dyrac_butterworth2 *joint;
    struct dyrac_stiffness *st;
    double h, mass, kw, bw, xw, x, v, k, b, f0, f1, s_set, d_set;
    bool contact = false;

    if (near_wall(m)) {
        idx = 1;
        n = m->p.contact_substeps;
    } else {
        idx = 0;
        n = 1;
    }
    joint = &m->joint[idx];
    st = &m->stiff[idx];
    stiffness_targets(st, k_set, b_set, &s_set, &d_set);
    h = joint->h;
    mass = m->p.inertia;
    kw = m->p.wall_stiffness;
    bw = m->p.wall_damping;
    xw = m->wall_position;
    x = m->x;
    v = m->v;
    for (i = 0; i < n; i++) {
        stiffness_kb(st, &k, &b);
        f0 = k * joint->y + b * joint->yd;
        (void)dyrac_butterworth2_step(joint, position_set);
        f1 = k * joint->y + b * joint->yd;
        stiffness_step(st, s_set, d_set);
        if (m->wall_enabled && x > xw && kw * (x - xw) + bw * v > 0.0) {
            contact = true;
            dyrac_trapezoid_step(&x, &v, mass, k + kw, b + bw, f0 + kw * xw, f1 + kw * xw, h);
            continue;
        }
        {
            double x1 = x, v1 = v;
            dyrac_trapezoid_step(&x1, &v1, mass, k, b, f0, f1, h);
            if (m->wall_enabled && x1 > xw && xw >= x) {
                /* contact begins inside this sub-step: free flight to the crossing, then contact */
                double theta = (xw - x) / (x1 - x);
                double fc = f0 + theta * (f1 - f0);
                contact = true;
                dyrac_trapezoid_step(&x, &v, mass, k, b, f0, fc, theta * h);
                dyrac_trapezoid_step(&x, &v, mass, k + kw, b + bw, fc + kw * xw, f1 + kw * xw,
                                     (1.0 - theta) * h);
            } else {
                x = x1;
                v = v1;
            }
        }
    }
    m->x = x;
    m->v = v;
    m->contact = contact;
    sync_filters(m, idx);
}

double dyrac_actuator_motor_position(const struct dyrac_actuator_model *m) { return m->joint[0].y; }
double dyrac_actuator_motor_velocity(const struct dyrac_actuator_model *m) { return m->joint[0].yd; }

double dyrac_actuator_stiffness(const struct dyrac_actuator_model *m)
{
    double k, b;
    stiffness_kb(&m->stiff[0], &k, &b);
    return k;
}

double dyrac_actuator_damping(const struct dyrac_actuator_model *m)
{
    double k, b;
    stiffness_kb(&m->stiff[0], &k, &b);
    return b;
}

double dyrac_actuator_stiffness_position(const struct dyrac_actuator_model *m) { return m->stiff[0].s.y; }
double dyrac_actuator_damper_position(const struct dyrac_actuator_model *m) { return m->stiff[0].d.y; }

double dyrac_actuator_spring_torque(const struct dyrac_actuator_model *m)
{
    double k, b;
    const struct dyrac_butterworth2 *j = &m->joint[0];
    stiffness_kb(&m->stiff[0], &k, &b);
    return k * (j->y - m->x) + b * (j->yd - m->v);
}
