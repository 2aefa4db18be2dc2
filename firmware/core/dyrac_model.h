/*
 * The Dyrac actuator model, ported operation for operation from
 * sim_ecu/model.py (same discretisation, same order of arithmetic).
 *
 *   joint motor:     set -> actual, 2nd-order Butterworth, exact ZOH discretisation
 *   stiffness motor: set -> actual position within its travel [0, 1] (end stops),
 *                    the same 10 Hz Butterworth; a damper of the same kind; the
 *                    stiffness mechanism maps the positions to k and b (dyrac_stiffness_*)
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
    double stiffness_min;       /* N m/rad, the mechanism at its soft end stop */
    double stiffness_max;       /* N m/rad, at its stiff end stop */
    double damping_max;         /* N m s/rad, the damper at its end stop (0 at the other) */
    double wall_stiffness;      /* N m/rad */
    double wall_damping;        /* N m s/rad */
    int contact_substeps;
    double contact_margin;      /* rad */
};

/* The paper's parameters (the defaults of sim_ecu.model.ActuatorParams). */
void dyrac_actuator_params_default(struct dyrac_actuator_params *p);

/*
 * The stiffness mechanism (as sim_ecu/model.py): the stiffness motor and the
 * damper are position-controlled motors with end stops, their positions s and
 * d fractions of their travel (0 soft, 1 stiff); k = (sqrt(k_min) +
 * (sqrt(k_max) - sqrt(k_min)) s)^2 (a lever), b = b_max d. The bus speaks k
 * and b: set points are mapped to positions (the inverse map, clipped to the
 * travel) and the actual positions back to k and b. Kept apart so that a
 * change of the mechanism is a change of these few functions only
 * (dyrac_model.c: stiffness_*).
 */
struct dyrac_stiffness {
    struct dyrac_butterworth2 s, d; /* stiffness motor and damper positions */
    double k_min, k_max, b_max;
};

/* A Butterworth step kept within [0, 1]: at a stop the position stays and the speed into it is lost. */
double dyrac_travel_motor_step(struct dyrac_butterworth2 *f, double u);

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
double dyrac_actuator_stiffness_position(const struct dyrac_actuator_model *m);
double dyrac_actuator_damper_position(const struct dyrac_actuator_model *m);

#endif
