/* sitl._flight: the compiled form of sitl.simulation.Simulation.advance.
 *
 * One function, fly(), runs a batch of physics steps of one vehicle with a set point held:
 * the flight controller (sitl/control/: shapers, synergetic channels (2.45)-(2.47), PD
 * position loop (2.42)/(2.44), mixer (2.48) corrected) every steps_per_control steps and the
 * plant's RK4 of (2.22)-(2.24) (sitl/dynamics.py) every step, ground contact included. It is
 * the same arithmetic as those Python modules, operation for operation and in the same order
 * (no fused multiply-add: built with -ffp-contract=off), and it calls Python's own
 * math.hypot, so a trajectory is the same to the last bit whichever path flew it
 * (tests/test_native_kernel.py holds it to that). The Python modules are the reference and
 * carry the derivations; this file only repeats their arithmetic.
 *
 * The vehicle's whole state lives in a Python array('d') (layout ST_* below) that fly()
 * reads and writes in place; the constants in another (layout SP_*), built once per change of
 * gains. sitl/simulation.py packs and unpacks both.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

/* Constants (array 'd'): the batch's, the airframe's (QuadrotorParams order), then the
 * controller's (FlightController.kernel_constants). Shapers and channels in the controller's
 * order: z, roll (phi), pitch (theta), yaw (psi); the yaw shaper and the psi channel wrap to
 * [-pi, pi). */
enum {
    SP_DT, SP_STEPS_PER_CONTROL, SP_GROUND,
    SP_MASS, SP_IXX, SP_IYY, SP_IZZ, SP_THRUST_FACTOR, SP_DRAG_FACTOR, SP_ARM, SP_W_MAX,
    SP_W_MIN_ARMED, SP_GRAVITY,
    SP_CTRL_DT, SP_KP, SP_KD, SP_KI, SP_I_ACCEL_MAX, SP_SPEED_XY_MAX, SP_TAN_TILT_MAX,
    SP_TILT_COS_FLOOR,
    SP_LAMBDA, SP_K = SP_LAMBDA + 4, SP_ETA = SP_K + 4,
    SP_SHAPER = SP_ETA + 4, /* 4 x (speed_pos_max, speed_neg_max, accel_max, gain) */
    SP_LEN = SP_SHAPER + 16
};

/* State (array 'd', read and written): the plant's, the controller's (ST_SHAPER to
 * ST_INITIALISED: FlightController.state_vector), the batch's, the last update's output. */
enum {
    ST_X = 0,            /* the 12 plant states of sitl/dynamics.py */
    ST_TIME = 12,        /* plant time, s */
    ST_ROTORS = 13,      /* 4 rotor speeds the plant turns at */
    ST_RESTING = 17,     /* 1: the state is the rest state the ground last gave */
    ST_SHAPER = 18,      /* 4 x (position, speed, accel) */
    ST_GAMMA = 30,       /* 4 channel integrals */
    ST_PSI = 34,         /* 4 macro-variables */
    ST_INTEGRAL = 38,    /* 2: north, east position integrals */
    ST_SATURATED = 40,
    ST_INITIALISED = 41,
    ST_STEP_COUNT = 42,
    ST_HAVE_OUTPUT = 43,
    ST_OUT_ROTORS = 44,  /* the last update's mixer: 4 speeds, 4 inputs, saturated */
    ST_OUT_INPUTS = 48,
    ST_OUT_SATURATED = 52,
    ST_OUT_ATTITUDE = 53, /* 3 shaped attitude references */
    ST_OUT_POSITION = 56, /* 3 position references */
    ST_OUT_MACRO = 59,    /* 4 macro-variables */
    ST_LEN = 63
};

static PyObject *math_hypot; /* Python's math.hypot: bit-equal results to the Python path */

static double py_max(double a, double b) { return b > a ? b : a; } /* Python max(a, b) */
static double py_min(double a, double b) { return b < a ? b : a; } /* Python min(a, b) */

/* Python's float %: the result takes the divisor's sign. */
static double py_mod(double x, double y)
{
    double m = fmod(x, y);
    if (m != 0.0) {
        if ((y < 0.0) != (m < 0.0)) m += y;
    } else {
        m = copysign(0.0, y);
    }
    return m;
}

static double wrap_pi(double a) { return py_mod(a + M_PI, 2.0 * M_PI) - M_PI; }

/* math.hypot(*v); returns -1.0 with an exception set on failure. */
static double hypot_n(const double *v, int n)
{
    PyObject *args[3];
    for (int i = 0; i < n; i++) {
        args[i] = PyFloat_FromDouble(v[i]);
        if (args[i] == NULL) {
            while (i--) Py_DECREF(args[i]);
            return -1.0;
        }
    }
    PyObject *r = PyObject_Vectorcall(math_hypot, args, (size_t)n, NULL);
    for (int i = 0; i < n; i++) Py_DECREF(args[i]);
    if (r == NULL) return -1.0;
    double h = PyFloat_AsDouble(r);
    Py_DECREF(r);
    return h;
}

/* -- plant: sitl/dynamics.py ------------------------------------------------------------ */

static void rates(double phi, double theta, double psi, double p, double q, double r,
                  const double *k, double *out)
{
    double sphi = sin(phi), cphi = cos(phi), sth = sin(theta), cth = cos(theta);
    double spsi = sin(psi), cpsi = cos(psi);
    double cphi_sth = cphi * sth;
    double qs_rc = q * sphi + r * cphi;
    out[0] = k[1] - k[0] * (cphi_sth * cpsi + sphi * spsi);
    out[1] = k[2] - k[0] * (cphi_sth * spsi - sphi * cpsi);
    out[2] = k[3] - k[0] * (cphi * cth);
    out[3] = p + qs_rc * sth / cth;
    out[4] = q * cphi - r * sphi;
    out[5] = qs_rc / cth;
    out[6] = k[4] * q * r + k[5];
    out[7] = k[6] * p * r + k[7];
    out[8] = k[8] * p * q + k[9];
}

static void rk4(double *s, double dt, const double *k)
{
    double a[9], b[9], c[9], f[9];
    double h = 0.5 * dt;
    rates(s[6], s[7], s[8], s[9], s[10], s[11], k, a);
    rates(s[6] + h * a[3], s[7] + h * a[4], s[8] + h * a[5], s[9] + h * a[6],
          s[10] + h * a[7], s[11] + h * a[8], k, b);
    rates(s[6] + h * b[3], s[7] + h * b[4], s[8] + h * b[5], s[9] + h * b[6],
          s[10] + h * b[7], s[11] + h * b[8], k, c);
    rates(s[6] + dt * c[3], s[7] + dt * c[4], s[8] + dt * c[5], s[9] + dt * c[6],
          s[10] + dt * c[7], s[11] + dt * c[8], k, f);
    double w6 = dt / 6.0;
    double dd = dt * w6;
    for (int i = 0; i < 3; i++) s[i] = s[i] + dt * s[i + 3] + dd * (a[i] + b[i] + c[i]);
    for (int i = 0; i < 9; i++)
        s[i + 3] = s[i + 3] + w6 * (a[i] + 2.0 * (b[i] + c[i]) + f[i]);
}

static void inputs_from_rotor_speeds(const double *sp, const double *w, double *u)
{
    double b = sp[SP_THRUST_FACTOR], d = sp[SP_DRAG_FACTOR], bl = b * sp[SP_ARM];
    double s1 = w[0] * w[0], s2 = w[1] * w[1], s3 = w[2] * w[2], s4 = w[3] * w[3];
    u[0] = b * (s1 + s2 + s3 + s4);
    u[1] = bl * (s4 - s2);
    u[2] = bl * (s3 - s1);
    u[3] = d * (s2 + s4 - s1 - s3);
}

typedef struct {
    double command[4]; /* the command the inputs below were worked out for */
    int valid;
    double k[10];      /* the step constants of dynamics._step_constants, no wrench */
    double thrust;
    int stays_at_rest;
} PlantInputs;

static void set_inputs(const double *sp, double *st, const double *command, PlantInputs *in)
{
    double top = sp[SP_W_MAX], u[4];
    double m = sp[SP_MASS], ix = sp[SP_IXX], iy = sp[SP_IYY], iz = sp[SP_IZZ];
    for (int i = 0; i < 4; i++) {
        st[ST_ROTORS + i] = py_min(py_max(command[i], 0.0), top);
        in->command[i] = command[i];
    }
    inputs_from_rotor_speeds(sp, st + ST_ROTORS, u);
    double *k = in->k;
    k[0] = u[0] / m;
    k[1] = 0.0 / m;
    k[2] = 0.0 / m;
    k[3] = sp[SP_GRAVITY] + 0.0 / m;
    k[4] = (iy - iz) / ix;
    k[5] = (u[1] + 0.0) / ix;
    k[6] = (iz - ix) / iy;
    k[7] = (u[2] + 0.0) / iy;
    k[8] = (ix - iy) / iz;
    k[9] = (u[3] + 0.0) / iz;
    in->thrust = u[0];
    in->stays_at_rest = k[1] == 0.0 && k[2] == 0.0 && k[5] == 0.0 && k[7] == 0.0 &&
                        k[9] == 0.0 && k[0] <= k[3] && u[0] <= m * sp[SP_GRAVITY] + 0.0;
    in->valid = 1;
}

static void plant_step(const double *sp, double *st, const double *command, PlantInputs *in)
{
    double dt = sp[SP_DT];
    if (!in->valid || command[0] != in->command[0] || command[1] != in->command[1] ||
        command[2] != in->command[2] || command[3] != in->command[3])
        set_inputs(sp, st, command, in);
    if (st[ST_RESTING] != 0.0 && in->stays_at_rest) {
        st[ST_TIME] += dt;
        return;
    }
    double *s = st + ST_X;
    rk4(s, dt, in->k);
    st[ST_RESTING] = 0.0;
    if (sp[SP_GROUND] != 0.0 && s[2] >= 0.0) {
        double lift = in->thrust * cos(s[6]) * cos(s[7]);
        double weight = sp[SP_MASS] * sp[SP_GRAVITY] + 0.0;
        if (!(lift > weight && s[5] < 0.0)) {
            double yaw = s[8];
            for (int i = 2; i < 12; i++) s[i] = 0.0;
            s[8] = yaw;
            st[ST_RESTING] = 1.0;
        }
    }
    if (!(-M_PI <= s[8] && s[8] < M_PI)) {
        s[8] = wrap_pi(s[8]);
        st[ST_RESTING] = 0.0;
    }
    st[ST_TIME] += dt;
}

/* -- controller: sitl/control/ ---------------------------------------------------------- */

typedef struct {
    int has_position, has_velocity, has_yaw, has_yaw_rate;
    double position[3], velocity[3], yaw, yaw_rate;
} Target;

static double sqrt_controller(double error, double gain, double accel_max)
{
    double linear_zone = accel_max / (gain * gain);
    if (fabs(error) <= linear_zone) return gain * error;
    return copysign(sqrt(2.0 * accel_max * (fabs(error) - 0.5 * linear_zone)), error);
}

/* KinematicShaper.update; shaper i's settings at sp[SP_SHAPER + 4 i], its state at
 * st[ST_SHAPER + 3 i]. */
static void shaper_update(const double *sp, double *st, int i, int wrap, double dt,
                          int has_target, double target, double speed_ff)
{
    const double *c = sp + SP_SHAPER + 4 * i;
    double *x = st + ST_SHAPER + 3 * i;
    double wanted = speed_ff;
    if (has_target) {
        double error = target - x[0];
        if (wrap) error = wrap_pi(error);
        wanted += sqrt_controller(error, c[3], c[2]);
    }
    if (wanted > c[0]) wanted = c[0];
    else if (wanted < -c[1]) wanted = -c[1];
    double accel = 4.0 * c[3] * (wanted - x[1]);
    if (accel > c[2]) accel = c[2];
    else if (accel < -c[2]) accel = -c[2];
    x[2] = accel;
    x[1] += accel * dt;
    x[0] += x[1] * dt;
    if (wrap) x[0] = wrap_pi(x[0]);
}

/* SynergeticChannel.acceleration for channel i, tracking shaper i. */
static double channel_accel(const double *sp, double *st, int i, int wrap, double y,
                            double y_dot, double dt, int integrate)
{
    const double *ref = st + ST_SHAPER + 3 * i;
    double k = sp[SP_K + i], eta = sp[SP_ETA + i], lam = sp[SP_LAMBDA + i];
    double e = y - ref[0];
    if (wrap) e = wrap_pi(e);
    double e_dot = y_dot - ref[1];
    double psi = e_dot + k * e + st[ST_GAMMA + i];
    st[ST_PSI + i] = psi;
    double accel = ref[2] - k * e_dot - eta * e - lam * psi;
    if (integrate) st[ST_GAMMA + i] += eta * e * dt;
    return accel;
}

/* FlightController._horizontal_accel; returns -1 with an exception set on failure. */
static int horizontal_accel(const double *sp, double *st, const Target *t, double n, double e,
                            double vn, double ve, double dt, int integrate, double *a)
{
    double kp = sp[SP_KP], kd = sp[SP_KD], ki = sp[SP_KI];
    double vn_ff = t->has_velocity ? t->velocity[0] : 0.0;
    double ve_ff = t->has_velocity ? t->velocity[1] : 0.0;
    double *integral = st + ST_INTEGRAL;
    if (!t->has_position) {
        integral[0] = integral[1] = 0.0;
        a[0] = kd * (vn_ff - vn);
        a[1] = kd * (ve_ff - ve);
        return 0;
    }
    double err[2] = {t->position[0] - n, t->position[1] - e};
    double leash = sp[SP_SPEED_XY_MAX] * kd / kp;
    double dist = hypot_n(err, 2);
    if (dist == -1.0 && PyErr_Occurred()) return -1;
    if (dist > leash) {
        err[0] = err[0] * leash / dist;
        err[1] = err[1] * leash / dist;
    }
    a[0] = kp * err[0] + kd * (vn_ff - vn);
    a[1] = kp * err[1] + kd * (ve_ff - ve);
    if (ki > 0.0) {
        if (integrate) {
            integral[0] += err[0] * dt;
            integral[1] += err[1] * dt;
        }
        double limit = sp[SP_I_ACCEL_MAX] / ki;
        for (int i = 0; i < 2; i++) integral[i] = py_min(py_max(integral[i], -limit), limit);
        a[0] += ki * integral[0];
        a[1] += ki * integral[1];
    }
    return 0;
}

/* sitl.mixer.mix into st's ST_OUT_ROTORS, ST_OUT_INPUTS, ST_OUT_SATURATED; -1 on failure. */
static int mix(const double *sp, double *st, double u1, double u2, double u3, double u4)
{
    double *speeds = st + ST_OUT_ROTORS, *inputs = st + ST_OUT_INPUTS;
    double w_min = sp[SP_W_MIN_ARMED], w_max = sp[SP_W_MAX];
    double lo = w_min * w_min, hi = w_max * w_max;
    double b4 = 4.0 * sp[SP_THRUST_FACTOR];
    double bl2 = 2.0 * sp[SP_THRUST_FACTOR] * sp[SP_ARM];
    double d4 = 4.0 * sp[SP_DRAG_FACTOR];
    if (!(isfinite(u1) && isfinite(u2) && isfinite(u3) && isfinite(u4))) {
        PyObject *u = Py_BuildValue("(dddd)", u1, u2, u3, u4);
        if (u != NULL) {
            PyErr_Format(PyExc_ValueError, "mixer input is not finite: %R", u);
            Py_DECREF(u);
        }
        return -1;
    }
    double collective = u1 / b4, roll = u2 / bl2, pitch = u3 / bl2, yaw = u4 / d4;
    double x[4] = {collective - pitch - yaw, collective - roll + yaw, collective + pitch - yaw,
                   collective + roll + yaw};
    double lowest = py_min(py_min(py_min(x[0], x[1]), x[2]), x[3]);
    double highest = py_max(py_max(py_max(x[0], x[1]), x[2]), x[3]);
    if (lo <= lowest && highest <= hi) {
        for (int i = 0; i < 4; i++) speeds[i] = sqrt(x[i]);
        inputs[0] = u1, inputs[1] = u2, inputs[2] = u3, inputs[3] = u4;
        st[ST_OUT_SATURATED] = 0.0;
        return 0;
    }
    double tilt = py_max(fabs(roll), fabs(pitch));
    double top = hi - (collective + tilt);
    double bottom = (collective - tilt) - lo;
    if ((top < 0.0 && 0.0 < bottom) || (bottom < 0.0 && 0.0 < top))
        collective += top < 0.0 ? py_max(top, -bottom) : py_min(-bottom, top);
    double base[4] = {collective - pitch, collective - roll, collective + pitch, collective + roll};
    double room;
    if (yaw > 0.0)
        room = py_min(hi - py_max(base[1], base[3]), py_min(base[0], base[2]) - lo);
    else
        room = py_min(py_min(base[1], base[3]) - lo, hi - py_max(base[0], base[2]));
    if (fabs(yaw) > room) yaw = copysign(py_max(room, 0.0), yaw);
    double squares[4] = {base[0] - yaw, base[1] + yaw, base[2] - yaw, base[3] + yaw};
    for (int i = 0; i < 4; i++) speeds[i] = sqrt(py_min(py_max(squares[i], lo), hi));
    inputs_from_rotor_speeds(sp, speeds, inputs);
    st[ST_OUT_SATURATED] = 1.0;
    return 0;
}

static double unit_clamp(double x) { return x > 1.0 ? 1.0 : x < -1.0 ? -1.0 : x; }

/* FlightController.reset from the plant's state. */
static void controller_reset(double *st)
{
    const double *s = st + ST_X;
    double start[4][2] = {{s[2], s[5]}, {s[6], 0.0}, {s[7], 0.0}, {s[8], 0.0}};
    for (int i = 0; i < 4; i++) {
        st[ST_SHAPER + 3 * i] = start[i][0];
        st[ST_SHAPER + 3 * i + 1] = start[i][1];
        st[ST_SHAPER + 3 * i + 2] = 0.0;
        st[ST_GAMMA + i] = 0.0;
        st[ST_PSI + i] = 0.0;
    }
    st[ST_INTEGRAL] = st[ST_INTEGRAL + 1] = 0.0;
    st[ST_SATURATED] = 0.0;
    st[ST_INITIALISED] = 1.0;
}

/* FlightController.update; -1 with an exception set on failure. */
static int controller_update(const double *sp, double *st, const Target *t, int landed)
{
    if (st[ST_INITIALISED] == 0.0) controller_reset(st);
    double dt = sp[SP_CTRL_DT];
    const double *s = st + ST_X;
    double n = s[0], e = s[1], d = s[2], vn = s[3], ve = s[4], vd = s[5];
    double phi = s[6], theta = s[7], psi = s[8], p = s[9], q = s[10], r = s[11];
    double sphi = sin(phi), cphi = cos(phi), cth = cos(theta);
    double qs_rc = q * sphi + r * cphi;
    double phi_dot = p + qs_rc * tan(theta), theta_dot = q * cphi - r * sphi;
    double psi_dot = qs_rc / cth;
    int integrate = !(st[ST_SATURATED] != 0.0 || landed);

    shaper_update(sp, st, 0, 0, dt, t->has_position, t->position[2],
                  t->has_velocity ? t->velocity[2] : 0.0);
    double a_down = channel_accel(sp, st, 0, 0, d, vd, dt, integrate);
    double lift_per_mass = py_max(sp[SP_GRAVITY] - a_down, 0.0);

    double a[2];
    if (horizontal_accel(sp, st, t, n, e, vn, ve, dt, integrate, a) < 0) return -1;
    double a_h_max = lift_per_mass * sp[SP_TAN_TILT_MAX];
    double a_h = hypot_n(a, 2);
    if (a_h == -1.0 && PyErr_Occurred()) return -1;
    if (a_h > a_h_max) {
        double scale = a_h_max / a_h;
        a[0] = a[0] * scale;
        a[1] = a[1] * scale;
    }
    double spsi = sin(psi), cpsi = cos(psi);
    double body[3] = {cpsi * a[0] + spsi * a[1], -spsi * a[0] + cpsi * a[1], lift_per_mass};
    double thrust_per_mass = hypot_n(body, 3);
    if (thrust_per_mass == -1.0 && PyErr_Occurred()) return -1;
    if (thrust_per_mass == 0.0) thrust_per_mass = 1e-9;
    double phi_des = asin(unit_clamp(body[1] / thrust_per_mass));
    double theta_des = asin(unit_clamp(-body[0] / (thrust_per_mass * cos(phi_des))));

    shaper_update(sp, st, 1, 0, dt, 1, phi_des, 0.0);
    shaper_update(sp, st, 2, 0, dt, 1, theta_des, 0.0);
    if (t->has_yaw)
        shaper_update(sp, st, 3, 1, dt, 1, t->yaw,
                      t->has_yaw_rate && t->yaw_rate != 0.0 ? t->yaw_rate : 0.0);
    else if (t->has_yaw_rate)
        shaper_update(sp, st, 3, 1, dt, 0, 0.0, t->yaw_rate);
    else
        shaper_update(sp, st, 3, 1, dt, 1, st[ST_SHAPER + 9], 0.0);
    double a_phi = channel_accel(sp, st, 1, 0, phi, phi_dot, dt, integrate);
    double a_theta = channel_accel(sp, st, 2, 0, theta, theta_dot, dt, integrate);
    double a_psi = channel_accel(sp, st, 3, 1, psi, psi_dot, dt, integrate);

    double ix = sp[SP_IXX], iy = sp[SP_IYY], iz = sp[SP_IZZ];
    double tilt_cos = py_max(cos(phi) * cos(theta), sp[SP_TILT_COS_FLOOR]);
    double u1 = sp[SP_MASS] * lift_per_mass / tilt_cos;
    double u2 = ix * a_phi - (iy - iz) * theta_dot * psi_dot;
    double u3 = iy * a_theta - (iz - ix) * phi_dot * psi_dot;
    double u4 = iz * a_psi - (ix - iy) * phi_dot * theta_dot;
    if (mix(sp, st, u1, u2, u3, u4) < 0) return -1;
    st[ST_SATURATED] = st[ST_OUT_SATURATED];
    for (int i = 0; i < 3; i++) st[ST_OUT_ATTITUDE + i] = st[ST_SHAPER + 3 * (i + 1)];
    st[ST_OUT_POSITION] = t->has_position ? t->position[0] : n;
    st[ST_OUT_POSITION + 1] = t->has_position ? t->position[1] : e;
    st[ST_OUT_POSITION + 2] = st[ST_SHAPER];
    for (int i = 0; i < 4; i++) st[ST_OUT_MACRO + i] = st[ST_PSI + i];
    st[ST_HAVE_OUTPUT] = 1.0;
    return 0;
}

/* -- the Python interface ---------------------------------------------------------------- */

/* A 3-vector of the set point (None: absent) into out; -1 with an exception on failure. */
static int read_vector(PyObject *obj, int *present, double *out, const char *what)
{
    *present = obj != Py_None;
    if (!*present) return 0;
    if (!PyTuple_Check(obj) || PyTuple_GET_SIZE(obj) != 3) {
        PyErr_Format(PyExc_TypeError, "%s must be a tuple of three numbers or None", what);
        return -1;
    }
    for (int i = 0; i < 3; i++) {
        out[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(obj, i));
        if (out[i] == -1.0 && PyErr_Occurred()) return -1;
    }
    return 0;
}

static int read_scalar(PyObject *obj, int *present, double *out)
{
    *present = obj != Py_None;
    if (!*present) return 0;
    *out = PyFloat_AsDouble(obj);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static int get_buffer(PyObject *obj, Py_buffer *view, Py_ssize_t length, int writable,
                      const char *what)
{
    if (PyObject_GetBuffer(obj, view, PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0)) < 0)
        return -1;
    if (view->format == NULL || strcmp(view->format, "d") != 0 ||
        view->len != length * (Py_ssize_t)sizeof(double)) {
        PyBuffer_Release(view);
        PyErr_Format(PyExc_ValueError, "%s must be an array('d') of %zd values", what, length);
        return -1;
    }
    return 0;
}

PyDoc_STRVAR(fly_doc,
"fly(constants, state, position, velocity, yaw, yaw_rate, max_steps, until_s) -> int\n\n"
"Up to max_steps physics steps with the set point held, stopping before the first step that\n"
"would start at or after until_s of plant time; the state array is updated in place.\n"
"Returns the number of steps run.");

static PyObject *fly(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "fly() takes exactly 8 arguments");
        return NULL;
    }
    Target t = {0};
    if (read_vector(args[2], &t.has_position, t.position, "position") < 0 ||
        read_vector(args[3], &t.has_velocity, t.velocity, "velocity") < 0 ||
        read_scalar(args[4], &t.has_yaw, &t.yaw) < 0 ||
        read_scalar(args[5], &t.has_yaw_rate, &t.yaw_rate) < 0)
        return NULL;
    Py_ssize_t max_steps = PyLong_AsSsize_t(args[6]);
    if (max_steps == -1 && PyErr_Occurred()) return NULL;
    double until_s = PyFloat_AsDouble(args[7]);
    if (until_s == -1.0 && PyErr_Occurred()) return NULL;
    Py_buffer spec_view, state_view;
    if (get_buffer(args[0], &spec_view, SP_LEN, 0, "constants") < 0) return NULL;
    if (get_buffer(args[1], &state_view, ST_LEN, 1, "state") < 0) {
        PyBuffer_Release(&spec_view);
        return NULL;
    }
    const double *sp = spec_view.buf;
    double *st = state_view.buf;
    double steps_per_control = sp[SP_STEPS_PER_CONTROL];
    PlantInputs inputs = {.valid = 0};
    Py_ssize_t done = 0;
    int failed = 0;
    for (; done < max_steps && st[ST_TIME] < until_s; done++) {
        if (fmod(st[ST_STEP_COUNT], steps_per_control) == 0.0 || st[ST_HAVE_OUTPUT] == 0.0) {
            const double *s = st + ST_X;
            int landed = sp[SP_GROUND] != 0.0 && s[2] >= 0.0 && s[5] == 0.0;
            if (controller_update(sp, st, &t, landed) < 0) {
                failed = 1;
                break;
            }
        }
        plant_step(sp, st, st + ST_OUT_ROTORS, &inputs);
        st[ST_STEP_COUNT] += 1.0;
    }
    PyBuffer_Release(&state_view);
    PyBuffer_Release(&spec_view);
    if (failed) return NULL;
    return PyLong_FromSsize_t(done);
}

static PyMethodDef methods[] = {
    {"fly", (PyCFunction)(void (*)(void))fly, METH_FASTCALL, fly_doc},
    {NULL, NULL, 0, NULL},
};

static int exec_module(PyObject *module)
{
    (void)module;
    PyObject *math = PyImport_ImportModule("math");
    if (math == NULL) return -1;
    math_hypot = PyObject_GetAttrString(math, "hypot");
    Py_DECREF(math);
    if (math_hypot == NULL) return -1;
    if (PyModule_AddIntConstant(module, "STATE_LENGTH", ST_LEN) < 0) return -1;
    return PyModule_AddIntConstant(module, "CONSTANTS_LENGTH", SP_LEN);
}

static PyModuleDef_Slot slots[] = {{Py_mod_exec, exec_module}, {0, NULL}};

static struct PyModuleDef module_def = {
    PyModuleDef_HEAD_INIT, "sitl._flight",
    "The compiled batch of physics steps and controller updates (see sitl/simulation.py).",
    0, methods, slots, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__flight(void) { return PyModuleDef_Init(&module_def); }
