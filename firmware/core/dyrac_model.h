/*
 * The Dyrac actuator model, ported operation for operation from
 * sim_ecu/model.py (same discretisation, same order of arithmetic).
 *
 *   joint motor:     set -> actual, 2nd-order Butterworth, exact ZOH discretisation
 *   stiffness motor: set -> actual k and b, the same filter (dyrac_stiffness_*)
 *   end effector:    m x'' = k (q - x) + b (q' - x') + tau_wall, trapezoidal rule,
 *                    contact_substeps sub-steps near the wall, contact onset split
 *                    at the crossing.
 *
 * One difference from the Python model: the filter coefficients. Python
 * computes the matrix exponential numerically (scipy.linalg.expm); here it is
 * the closed form of the underdamped 2x2 system (no matrix library on a
 * microcontroller). The coefficients agree to a few units in the last place
 * (about 1e-16 relative); tests/test_firmware.py shows the states then agree
 * to better than 1e-9 over whole runs.
 *
 * Portable C99, no operating-system calls, no dynamic memory. Build with
 * floating-point contraction off (-ffp-contract=off): a fused multiply-add
 * rounds differently from Python's separate multiply and add.
 */
#ifndef DYRAC_MODEL_H
#define DYRAC_MODEL_H

#include <stdbool.h>

struct dyrac_butterworth2 {
    double y, yd;           /* output and its derivative */
    double a, b, c, d, g0, g1;
    double h;               /* step, s */
};

/* Returns 0, or -1 for a non-positive cut-off or step. */
int dyrac_butterworth2_init(struct dyrac_butterworth2 *f, double cutoff_hz, double h, double initial);
void dyrac_butterworth2_reset(struct dyrac_butterworth2 *f, double value);
double dyrac_butterworth2_step(struct dyrac_butterworth2 *f, double u);

/* One trapezoidal step of m x'' = -k x - b x' + f(t), f given at both ends. */
void dyrac_trapezoid_step(double *x, double *v, double m, double k, double b,
                          double f0, double f1, double h);

struct dyrac_actuator_params {
    double inertia;             /* kg m^2 */
    double joint_cutoff_hz;
    double stiffness_cutoff_hz;
    double wall_stiffness;      /* N m/rad */
    double wall_damping;        /* N m s/rad */
    int contact_substeps;
    double contact_margin;      /* rad */
};

/* The paper's parameters (the defaults of sim_ecu.model.ActuatorParams). */
void dyrac_actuator_params_default(struct dyrac_actuator_params *p);

/*
 * The stiffness mechanism: what the stiffness motor does with the k and b
 * set points, and the k and b it gives. Kept apart so that a change of the
 * mechanism is a change of these few lines only.
 */
struct dyrac_stiffness {
    struct dyrac_butterworth2 k, b;
};

struct dyrac_actuator_model {
    struct dyrac_actuator_params p;
    double period;
    /* [0]: one step per cycle, [1]: contact_substeps per cycle; always the same state */
    struct dyrac_butterworth2 joint[2];
    struct dyrac_stiffness stiff[2];
    double x, v;                /* end effector, rad, rad/s */
    bool wall_enabled;
    double wall_position;       /* rad */
    bool contact;
};

int dyrac_actuator_model_init(struct dyrac_actuator_model *m, const struct dyrac_actuator_params *p,
                              double period, double k0, double b0);
void dyrac_actuator_model_reset(struct dyrac_actuator_model *m, double position, double k, double b);
void dyrac_actuator_model_step(struct dyrac_actuator_model *m, double position_set, double k_set, double b_set);

double dyrac_actuator_motor_position(const struct dyrac_actuator_model *m);
double dyrac_actuator_motor_velocity(const struct dyrac_actuator_model *m);
double dyrac_actuator_stiffness(const struct dyrac_actuator_model *m);
double dyrac_actuator_damping(const struct dyrac_actuator_model *m);
double dyrac_actuator_spring_torque(const struct dyrac_actuator_model *m);

#endif
